"""A `visnav.toml` section reaches what it configures: the mission, the front end's slots, the back end."""

from __future__ import annotations

import argparse

import pytest

from factors.estimator import EstimatorConfig
from frontend.geometry.relpose import RelPoseConfig
from frontend.homing import HomingConfig
from frontend.target_match import TargetThresholds
from service.cli import load_layers
from service.config import ServiceConfig
from service.dataclass_toml import ConfigError
from service.nodes.runner import _estimator_factory, _mission_config
from service.visnav_config import VisnavConfig, mission_config


def test_defaults_leave_every_slot_empty_so_the_shipped_behaviour_holds():
    m = mission_config(VisnavConfig(), seed=3)
    assert m.seed == 3 and m.relpose is None and m.homing is None and m.target_thresholds is None


def test_file_sections_reach_the_mission_and_the_estimator(tmp_path):
    p = tmp_path / "visnav.toml"
    p.write_text("[mission]\nmax_stops = 7\n[mission.reloc]\nmin_agree = 3\n"
                 "[frontend.relpose]\nthreshold_px = 2.0\n[frontend.target_match]\nyes_min_inliers = 40\n"
                 "[estimator]\nrelinearize_skip = 2\n")
    layers = load_layers(argparse.Namespace(config=str(p)))
    m = _mission_config(ServiceConfig(), layers)
    assert m.max_stops == 7 and m.reloc.min_agree == 3
    assert m.relpose == RelPoseConfig(threshold_px=2.0)
    assert isinstance(m.homing, HomingConfig) and m.homing.relpose_config == RelPoseConfig(threshold_px=2.0)
    assert m.target_thresholds == TargetThresholds(yes_min_inliers=40)
    est = _estimator_factory(layers)()
    assert est.config == EstimatorConfig(relinearize_skip=2)


def test_a_service_only_file_has_no_layers(tmp_path):
    p = tmp_path / "service.toml"
    p.write_text("robot_id = \"r7\"\n")
    assert load_layers(argparse.Namespace(config=str(p))) is None


def test_a_mission_seed_in_the_file_must_be_the_run_seed():
    layers = VisnavConfig(mission=mission_config(VisnavConfig(), seed=0).__class__(seed=5))
    with pytest.raises(ConfigError, match=r"^mission.seed \(5\) is the run's seed"):
        mission_config(layers, seed=1)


def test_edges_come_from_the_file_and_the_command_line_wins(tmp_path):
    from service.cli import build_parser
    from service.cli_commands import with_edge_policy
    from service.mission.edge_selection import EdgePolicy

    p = tmp_path / "visnav.toml"
    p.write_text('[mission]\nedges = "all"\nedge_neighbours = 3\n')
    layers = load_layers(argparse.Namespace(config=str(p)))
    assert _mission_config(ServiceConfig(), layers).edges is EdgePolicy.ALL
    args = build_parser().parse_args(["run", "--config", str(p), "--edges", "sparse"])
    m = _mission_config(ServiceConfig(), with_edge_policy(load_layers(args), args.edges))
    assert m.edges is EdgePolicy.SPARSE and m.edge_neighbours == 3
    assert _mission_config(ServiceConfig(), with_edge_policy(None, None)).edges is EdgePolicy.AUTO
    p.write_text('[mission]\nedges = "some"\n')
    with pytest.raises(ConfigError, match="edges"):
        load_layers(argparse.Namespace(config=str(p)))


def test_a_bad_edges_flag_is_one_line_and_exit_code_2(capsys):
    from service.cli import build_parser

    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["run", "--edges", "most"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--edges: invalid choice: 'most'" in err

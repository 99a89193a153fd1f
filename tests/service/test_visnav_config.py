"""visnav.toml: the defaults file round-trips, keys and types are checked with their dotted path,
sections reach the classes they name, and the old service-only layout still loads."""

from __future__ import annotations

import dataclasses
import enum
import tomllib

import pytest

from factors.factor_builder import RobustKind
from frontend.geometry.relpose import Solver
from service import cli
from service.config import ServiceConfig
from service.config import load_config as load_service_config
from service.dataclass_toml import ConfigError, field_docs, from_table, render
from service.visnav_config import VisnavConfig, config_from_tables, load_config, to_toml


def test_defaults_file_round_trips():
    text = to_toml()
    assert config_from_tables(tomllib.loads(text)) == VisnavConfig()
    for section in ("[frontend.relpose]", "[frontend.homing]", "[frontend.homing.triplet]", "[frontend.target_match]",
                    "[mission]", "[mission.room]", "[mission.reloc]", "[mission.visual_odometry]", "[estimator]",
                    "[estimator.factors.odometry_model]", "[service]", "[service.bus]", "[service.planner]"):
        assert f"\n{section}\n" in text, section


def test_every_default_value_is_written():
    data = tomllib.loads(to_toml())
    assert data["mission"]["max_stops"] == VisnavConfig().mission.max_stops
    assert data["frontend"]["relpose"]["threshold_px"] == VisnavConfig().frontend.relpose.threshold_px
    assert data["frontend"]["relpose"]["solver"] == Solver.TWO_POINT.value
    assert data["estimator"]["factors"]["robust_k"] == list(VisnavConfig().estimator.factors.robust_k)
    assert "sic_path" not in data["mission"]  # None: written as a comment, TOML has no null


def test_a_changed_config_round_trips_too():
    cfg = config_from_tables({"frontend": {"relpose": {"final_threshold_px": "none", "solver": "3pt"},
                                           "homing": {"tilt_sigma_rad": "none", "triplet": {"search_steps": 7}}},
                              "mission": {"sic_path": "sic.json", "measured_drives": ["nav"]},
                              "estimator": {"factors": {"robust": "cauchy"}}})
    assert cfg.frontend.relpose.final_threshold_px is None and cfg.frontend.relpose.solver is Solver.THREE_POINT
    assert cfg.frontend.homing.tilt_sigma_rad is None and cfg.frontend.homing.triplet.search_steps == 7
    assert cfg.mission.sic_path == "sic.json" and cfg.mission.measured_drives == ("nav",)
    assert cfg.estimator.factors.robust is RobustKind.CAUCHY
    assert config_from_tables(tomllib.loads(to_toml(cfg))) == cfg


def test_section_overrides_apply_and_leave_the_rest_default(tmp_path):
    p = tmp_path / "visnav.toml"
    p.write_text("[mission]\nmax_stops = 12\n[mission.reloc]\nmin_inliers = 50\n"
                 "[estimator]\nrelinearize_skip = 2\n[service.sim]\nseed = 3\n")
    cfg = load_config(p)
    d = VisnavConfig()
    assert cfg.mission == dataclasses.replace(d.mission, max_stops=12,
                                              reloc=dataclasses.replace(d.mission.reloc, min_inliers=50))
    assert cfg.estimator == dataclasses.replace(d.estimator, relinearize_skip=2)
    assert cfg.service.sim.seed == 3 and cfg.frontend == d.frontend
    assert load_service_config(p) == cfg.service  # `--config FILE` of every command reads [service]


def test_old_service_only_layout_still_loads(tmp_path):
    p = tmp_path / "old.toml"
    p.write_text('robot_id = "r7"\n[sim]\nseed = 4\n')
    assert load_service_config(p) == ServiceConfig(robot_id="r7").with_overrides(**{"sim.seed": 4})


@pytest.mark.parametrize("table, message", [
    ({"mission": {"serch_unknown": True}}, "unknown key mission.serch_unknown (did you mean search_unknown?)"),
    ({"mision": {}}, "unknown key mision (did you mean mission?)"),
    ({"frontend": {"homing": {"triplet": {"steps": 3}}}},
     "unknown key frontend.homing.triplet.steps (did you mean search_steps?)"),
    ({"mission": {"max_stops": "many"}}, "mission.max_stops: expected int, got str 'many'"),
    ({"estimator": {"relinearize_skip": True}}, "estimator.relinearize_skip: expected int, got bool True"),
    ({"mission": {"max_stops": 2.5}}, "mission.max_stops: expected int, got float 2.5"),
    ({"frontend": {"relpose": {"threshold_px": "1"}}}, "frontend.relpose.threshold_px: expected float, got str '1'"),
    ({"frontend": {"relpose": {"solver": "4pt"}}},
     "frontend.relpose.solver: expected one of \"2pt\", \"3pt\", got str '4pt'"),
    ({"frontend": {"relpose": {"final_threshold_px": "off"}}},
     "frontend.relpose.final_threshold_px: expected float or \"none\", got str 'off'"),
    ({"estimator": {"factors": {"robust_k": [1.0, 2.0]}}},
     "estimator.factors.robust_k: expected array of 3 float, got 2 items"),
    ({"mission": {"measured_drives": ["nav", 3]}},
     'mission.measured_drives[1]: expected one of "search", "graph", "nav", got int 3'),
    ({"mission": {"reloc": 3}}, "mission.reloc: expected a table [mission.reloc], got int 3"),
    ({"mission": {"seed": {"a": 1}}}, "mission.seed: expected int, got a table"),
    ({"frontend": {"homing": {"relpose_config": 1}}},
     "frontend.homing.relpose_config: expected table or \"none\", got int 1"),
])
def test_refusals_name_the_key(table, message):
    with pytest.raises(ConfigError) as e:
        config_from_tables(table)
    assert str(e.value) == message


def test_the_classes_own_checks_are_reported_with_the_section():
    with pytest.raises(ConfigError, match=r"^frontend\.target_match: need 0 < maybe \(30\) <= yes"):
        config_from_tables({"frontend": {"target_match": {"maybe_min_inliers": 30, "yes_min_inliers": 20}}})
    with pytest.raises(ConfigError, match=r'^mission\.planner: expected one of "ours", "lawnmower", "random", got str'):
        config_from_tables({"mission": {"planner": "spiral"}})


class _Mode(enum.Enum):
    FAST = "fast"
    SLOW = "slow"


@dataclasses.dataclass(frozen=True)
class _Inner:
    gain: float = 2.0  # how hard it pulls


@dataclasses.dataclass(frozen=True)
class _Probe:
    """A settings class the loader has never seen.

    count: how many, counted
        over two lines. Not this.
    """

    count: int = 3
    mode: _Mode = _Mode.FAST
    """which mode runs."""
    limit_m: float | None = None
    pair: tuple[float, float] = (1.0, 2.0)
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def test_any_dataclass_is_read_and_written_from_its_fields():
    assert field_docs(_Probe) == {"count": "how many, counted over two lines.", "mode": "which mode runs."}
    assert field_docs(_Inner) == {"gain": "how hard it pulls"}
    text = "\n".join(render(_Probe(), "probe"))
    assert "# int. how many, counted over two lines.\ncount = 3" in text
    assert '# one of "fast", "slow". which mode runs.\nmode = "fast"' in text
    assert "# limit_m is unset by default" in text and "\n[probe.inner]\n# float. how hard it pulls\ngain = 2.0" in text
    assert from_table(_Probe, tomllib.loads(text)["probe"]) == _Probe()
    changed = from_table(_Probe, {"mode": "slow", "limit_m": 1, "pair": [3, 4], "inner": {"gain": 5}})
    assert changed == _Probe(mode=_Mode.SLOW, limit_m=1.0, pair=(3.0, 4.0), inner=_Inner(gain=5.0))
    assert from_table(_Probe, tomllib.loads("\n".join(render(changed, "p")))["p"]) == changed


def test_cli_config_prints_defaults_and_refuses_a_bad_file(tmp_path, capsys):
    assert cli.main(["config", "--defaults"]) == 0
    assert config_from_tables(tomllib.loads(capsys.readouterr().out)) == VisnavConfig()
    p = tmp_path / "bad.toml"
    p.write_text("[mission]\nmax_stop = 3\n")
    assert cli.main(["config", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert err == "visnav config: unknown key mission.max_stop (did you mean max_stops?)\n"
    p.write_text("[mission]\nmax_stops = 3\n")
    assert cli.main(["config", "--config", str(p)]) == 0
    assert tomllib.loads(capsys.readouterr().out)["mission"]["max_stops"] == 3

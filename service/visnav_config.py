"""The one configuration file, `visnav.toml`: a section per layer, every tunable field settable.

    [frontend.relpose]        frontend.geometry.relpose.RelPoseConfig
    [frontend.homing]         frontend.homing.HomingConfig  ([frontend.homing.triplet]: TripletConfig)
    [frontend.target_match]   frontend.target_match.TargetThresholds
    [mission]                 service.mission.mission.MissionConfig
    [mission.room]            service.mission.room_estimation.RoomEstimationConfig
    [mission.reloc]           service.mission.mission.RelocConfig
    [mission.visual_odometry] service.mission.visual_odometry.VisualOdometryConfig
    [estimator]               factors.estimator.EstimatorConfig  ([estimator.factors]: FactorConfig, ...)
    [service]                 service.config.ServiceConfig  ([service.bus], [service.sim], ...)

The sections are read generically from the dataclasses' fields, types and defaults
(`service.dataclass_toml`), so a field added to one of those classes is settable here with no
change. `visnav config --defaults` prints the whole file with every default.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from factors.estimator import EstimatorConfig
from frontend.geometry.relpose import RelPoseConfig
from frontend.homing import HomingConfig
from frontend.target_match import TargetThresholds
from service.config import ServiceConfig
from service.dataclass_toml import ConfigError, from_table, render
from service.mission.mission import MissionConfig


@dataclass(frozen=True)
class FrontendConfig:
    """The front end's settings: two-view relative pose, homing, target recognition."""

    relpose: RelPoseConfig = field(default_factory=RelPoseConfig)
    homing: HomingConfig = field(default_factory=HomingConfig)
    target_match: TargetThresholds = field(default_factory=TargetThresholds)


@dataclass(frozen=True)
class VisnavConfig:
    """Every section of `visnav.toml`; `VisnavConfig()` is the shipped behaviour."""

    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)


SECTIONS = tuple(f.name for f in dataclasses.fields(VisnavConfig))


def config_from_tables(data: Mapping[str, Any]) -> VisnavConfig:
    """A parsed `visnav.toml` over the defaults; unknown keys and wrong types raise `ConfigError`."""
    return from_table(VisnavConfig, data)


def read_toml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {p} is not valid TOML: {e}") from None


def load_config(path: str | Path | None = None) -> VisnavConfig:
    """Read `path` (a `visnav.toml`) over the defaults; None or "" gives the defaults."""
    if path is None or str(path) == "":
        return VisnavConfig()
    return config_from_tables(read_toml(path))


def mission_config(layers: VisnavConfig, seed: int) -> MissionConfig:
    """The mission's settings from the file: `[mission]` with the run's seed, and the front end's
    sections (`[frontend.relpose]`, `[frontend.homing]`, `[frontend.target_match]`) in the mission's
    slots. A section left at its defaults stays None there, so the shipped behaviour is unchanged
    (e.g. the relative pose then takes each camera's own focal length)."""
    if layers.mission.seed not in (0, seed):
        raise ConfigError(f"mission.seed ({layers.mission.seed}) is the run's seed: set it with --seed or "
                          "service.sim.seed")
    fe = layers.frontend
    relpose = None if fe.relpose == RelPoseConfig() else fe.relpose
    homing = fe.homing
    if relpose is not None and homing.relpose_config is None:
        homing = dataclasses.replace(homing, relpose_config=relpose)
    return dataclasses.replace(layers.mission, seed=seed, relpose=relpose,
                               homing=None if homing == HomingConfig() else homing,
                               target_thresholds=None if fe.target_match == TargetThresholds() else fe.target_match)


def to_toml(config: VisnavConfig | None = None) -> str:
    """`config` (default: the defaults) as a complete `visnav.toml`, a comment above every field."""
    lines = ["# visnav.toml: every key is optional; a missing key keeps the default shown here.",
             '# An optional number is switched off with the string "none".']
    lines += render(config if config is not None else VisnavConfig(), "")
    return "\n".join(lines) + "\n"

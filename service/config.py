"""Service configuration: the `[service]` section of `visnav.toml`, every default documented here.

Configuration comes in through constructors, from one loader of one file; no module reads the
environment by itself. `load_config(path)` reads the service settings of an optional
`visnav.toml` (`service.visnav_config` describes the whole file; `visnav config --defaults`
prints it); command-line flags override single fields through `with_overrides`. An unknown key
is an error that names the key, so a typo does not silently fall back to a default.

A file may also hold only the service settings at its top level (the layout before the other
sections existed)::

    robot_id = "r1"
    log_dir = "logs"

    [bus]
    listen = ["tcp/127.0.0.1:7447"]
    connect = []
    zenoh_config = ""          # a Zenoh JSON5 config file: routers, TLS, access control

    [sim]
    world = "room"
    seed = 0
    camera = "ideal"

    [recorder]
    flush_period_s = 0.5

    [planner]
    reply_timeout_s = 10.0
    image_format = "png"
    calibrate_tilt = false     # true: calibrate the mount tilt before the mission
    camera_calibration = ""    # or level the camera with a stored calibration (visnav calibrate-camera --out)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.dataclass_toml import ConfigError

DEFAULT_HUB_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where `visnav run` listens and where clients (`visnav graph`, `visnav goto`, `visnav node`) connect by default."""


@dataclass(frozen=True)
class BusSettings:
    """Zenoh session settings (see `service.bus.build_zenoh_config`).

    listen: endpoints this process listens on (default: none; the CLI picks per command).
    connect: endpoints to connect to (default: none).
    zenoh_config: path of a Zenoh JSON5 config file passed through unchanged (routers, TLS, ACL);
        listen/connect above are applied on top of it when given. Empty: the embedded default
        (peer mode, multicast scouting off, loopback only).
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: str = ""


@dataclass(frozen=True)
class SimSettings:
    """The simulated robot behind the driver node.

    world: shipped world name or path of a world TOML (default "room"; "small" is the CI world).
    seed: simulator and odometry noise seed (default 0).
    camera: camera profile, "ideal" or "realistic" (default "ideal").
    """

    world: str = "room"
    seed: int = 0
    camera: str = "ideal"


@dataclass(frozen=True)
class RecorderSettings:
    """flush_period_s: close and write the open MCAP chunk at least this often (default 0.5 s), so a killed
    recorder loses at most that much. chunk_size_bytes: also close a chunk when it reaches this size."""

    flush_period_s: float = 0.5
    chunk_size_bytes: int = 1 << 20


@dataclass(frozen=True)
class PlannerSettings:
    """reply_timeout_s: how long the planner waits for the driver's reply to a command (default 10 s).
    image_format: "png" (lossless; default, so bus runs equal in-process runs) or "jpeg" for captures.
    jpeg_quality: JPEG quality when image_format is "jpeg" (default 90).
    calibrate_tilt: before the mission, estimate the camera mount tilt from in-place turns
        (`frontend.calibration.calibrate_tilt`) and use the levelled camera (default false).
    camera_calibration: path of a stored tilt calibration (`visnav calibrate-camera --out FILE`,
        `service.calibration_store`) to level the camera with instead of calibrating (default "": none)."""

    reply_timeout_s: float = 10.0
    image_format: str = "png"
    jpeg_quality: int = 90
    calibrate_tilt: bool = False
    camera_calibration: str = ""


@dataclass(frozen=True)
class ServiceConfig:
    """Everything a node needs; one instance per process, passed into constructors.

    robot_id: the `<robot_id>` of every key expression `visnav/<robot_id>/...` (default "r1").
    log_dir: where runs write `<log_dir>/<run>/run.mcap` (default "logs").
    """

    robot_id: str = "r1"
    log_dir: str = "logs"
    bus: BusSettings = field(default_factory=BusSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    recorder: RecorderSettings = field(default_factory=RecorderSettings)
    planner: PlannerSettings = field(default_factory=PlannerSettings)

    def with_overrides(self, **changes: Any) -> ServiceConfig:
        """Replace fields; dotted names reach into sections: `with_overrides(**{"sim.seed": 3})`.
        A value of None leaves the field unchanged (so argparse defaults of None pass through)."""
        cfg = self
        for name, value in changes.items():
            if value is None:
                continue
            section, _, key = name.rpartition(".")
            if section:
                sub = getattr(cfg, section, None)
                if sub is None or not dataclasses.is_dataclass(sub):
                    raise ConfigError(f"unknown config section {section!r} in override {name!r}")
                cfg = dataclasses.replace(cfg, **{section: _replace_checked(sub, key, value, name)})
            else:
                cfg = _replace_checked(cfg, key, value, name)
        return cfg


def _replace_checked(obj: Any, key: str, value: Any, full_name: str) -> Any:
    names = {f.name: f for f in dataclasses.fields(obj)}
    if key not in names:
        raise ConfigError(f"unknown config key {full_name!r}; known: {sorted(names)}")
    current = getattr(obj, key)
    if isinstance(current, tuple):
        value = tuple(value) if isinstance(value, (list, tuple)) else (value,)
        if not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{full_name} must be a list of strings, got {value!r}")
    elif dataclasses.is_dataclass(current):
        raise ConfigError(f"{full_name} is a section, not a value")
    elif isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{full_name} must be true/false, got {value!r}")
    elif isinstance(current, (int, float)) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{full_name} must be a number, got {value!r}")
        value = type(current)(value) if isinstance(current, float) or float(value).is_integer() else value
    elif isinstance(current, str) and not isinstance(value, str):
        raise ConfigError(f"{full_name} must be a string, got {value!r}")
    return dataclasses.replace(obj, **{key: value})


def config_from_dict(data: dict[str, Any]) -> ServiceConfig:
    """Build a config from a parsed TOML table; unknown keys raise `ConfigError` naming them."""
    cfg = ServiceConfig()
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            for sub_key, sub_value in value.items():
                flat[f"{key}.{sub_key}"] = sub_value
        else:
            flat[key] = value
    return cfg.with_overrides(**flat)


VISNAV_SECTIONS = ("frontend", "mission", "estimator", "service")
"""Top-level tables of a full `visnav.toml` (`service.visnav_config.VisnavConfig`)."""


def load_config(path: str | Path | None = None) -> ServiceConfig:
    """The service settings of `path` (TOML) over the documented defaults; None gives the defaults.

    A full `visnav.toml` (top-level tables named in `VISNAV_SECTIONS`) is validated whole and its
    `[service]` section returned; otherwise the file holds the service settings at its top level, read
    as `config_from_dict` reads them."""
    if path is None or str(path) == "":
        return ServiceConfig()
    from service.visnav_config import config_from_tables, read_toml  # the full file imports every layer

    data = read_toml(path)
    if any(k in VISNAV_SECTIONS for k in data):
        return config_from_tables(data).service
    return config_from_dict(data)

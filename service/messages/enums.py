"""The enumerations carried on the wire (by their string values)."""

from __future__ import annotations

import enum


class ImageFormat(enum.Enum):
    JPEG = "jpeg"
    PNG = "png"


class CommandKind(enum.Enum):
    """What the driver is asked to do; `MOVE` is the thesis' rotate-then-travel step (slide 32)."""

    ROTATE = "rotate"
    TRAVEL = "travel"
    MOVE = "move"
    CAPTURE = "capture"
    STOP = "stop"
    RELOCATE = "relocate"
    """Simulator only (evaluation: navigation from an unknown pose): put the robot at (x_m, y_m, theta_rad)."""


class NodeState(enum.Enum):
    STARTING = "starting"
    RUNNING = "running"
    IDLE = "idle"
    STOPPING = "stopping"
    ERROR = "error"

"""The mission's error."""

from __future__ import annotations

from visnav.errors import VisnavError


class MissionError(VisnavError, RuntimeError):
    """The mission cannot go on (with the stage and the reason)."""

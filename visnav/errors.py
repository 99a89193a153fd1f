"""The root of every error visnav raises on purpose.

Catch ``VisnavError`` at a process boundary (the CLI, a node's message loop) to turn a
rejected input into one clear line; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class VisnavError(Exception):
    """Base class of visnav's own errors (bad input, failed estimate, bus trouble)."""


class InputError(VisnavError, ValueError):
    """An input (argument, file, message field) that does not satisfy its contract."""

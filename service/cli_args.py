"""Command-line argument checks: every bad input becomes one line on stderr and exit code 2.

`OneLineParser` replaces argparse's usage dump with one line; the `type=` helpers
(`count`, `positive_float`, `endpoint`) refuse bad values while parsing;
`check_world` loads a world name or file before any node starts; `report_errors`
is the process boundary that turns visnav's own errors (and the ValueErrors of
user input) into that line.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

from visnav.errors import InputError, VisnavError

EXIT_USAGE = 2
"""Exit code of every refused input (argparse's convention)."""
EXIT_NO_PATH = 1
"""`visnav graph --from A --to B` when there is no path, `visnav goto` when navigation failed."""

ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+):(\d{1,5})$")


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad argument in one line (`visnav run: --nav-trials: must be >= 0, got -3`)."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: {message}", file=sys.stderr)
        sys.exit(EXIT_USAGE)


def count(text: str) -> int:
    """An integer >= 0 (trial counts, seeds)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def positive_float(text: str) -> float:
    """A finite number > 0 (timeouts)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (replay speed: 0 is as fast as possible)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (v >= 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def endpoint(text: str) -> str:
    """A Zenoh endpoint `<protocol>/<address>[?params][#config]`, e.g. `tcp/127.0.0.1:7447`."""
    proto, sep, rest = text.partition("/")
    if not sep or not rest:
        raise argparse.ArgumentTypeError(f"{text!r} is not a Zenoh endpoint (want e.g. tcp/127.0.0.1:7447)")
    if proto not in ENDPOINT_PROTOCOLS:
        raise argparse.ArgumentTypeError(
            f"{text!r}: unknown protocol {proto!r} (known: {', '.join(ENDPOINT_PROTOCOLS)})")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if proto in ("tcp", "udp", "tls", "quic"):
        m = _HOST_PORT.match(address)
        if not m or int(m.group(2)) > 65535:
            raise argparse.ArgumentTypeError(f"{text!r}: the address must be host:port with a port 0-65535")
    return text


LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")


def check_loopback_only(endpoints: list[str]) -> None:
    """Without credentials a listener beyond loopback lets anyone on the network command the robot: refuse."""
    for ep in endpoints:
        address = re.split(r"[?#]", ep.partition("/")[2], maxsplit=1)[0]
        host = address.rsplit(":", 1)[0]
        if host not in LOOPBACK_HOSTS:
            raise InputError(f"refusing to listen on {ep} without credentials: use --secure-dir DIR "
                             "(visnav secure init) or --insecure")


def check_world(world: str) -> None:
    """Load `world` (a shipped name or a world TOML path) now, so a bad one is refused before any node starts."""
    from service.sim.world import SHIPPED_WORLDS, load_world, shipped_world_path

    looks_like_file = world.endswith(".toml") or "/" in world or Path(world).exists()
    if not looks_like_file:
        if world not in SHIPPED_WORLDS:
            raise InputError(f"unknown world {world!r}: give one of {', '.join(SHIPPED_WORLDS)} or a world TOML file")
        path = shipped_world_path(world)
    else:
        path = Path(world)
    try:
        load_world(path)
    except UnicodeDecodeError:
        raise InputError(f"world file {path} is not a text TOML file") from None
    except IsADirectoryError:
        raise InputError(f"world {path} is a directory, not a world TOML file") from None
    except PermissionError:
        raise InputError(f"world file {path} cannot be read (permission denied)") from None


def report_errors(prog: str, fn: Callable[[], int], verbose: bool = False) -> int:
    """Run `fn`; visnav's own errors and the ValueErrors of user input become one line on stderr and
    exit code 2 (`-v` keeps the traceback for debugging)."""
    try:
        return fn()
    except (VisnavError, ValueError, FileNotFoundError, IsADirectoryError) as e:
        if verbose:
            raise
        text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"{prog}: {text}", file=sys.stderr)
        return EXIT_USAGE

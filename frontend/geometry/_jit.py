"""numba's `njit` for the geometry kernels, and one INFO line when they compile.

The kernels use `cache=True`: compiled code is kept in numba's cache (`__pycache__`), so only the
first use after a kernel file changes compiles (20-65 s on a small machine); later processes load
it in about 1 s. `njit` here logs that first compilation once, so a long first call is explained.
"""

from __future__ import annotations

import logging

log = logging.getLogger("frontend.geometry.kernels")

COMPILING_MESSAGE = "compiling the geometry kernels (first use, cached afterwards)"

def _import_njit():
    """`numba.njit`, imported so that a script folder holding a `coverage.py` (bench/ does) does not break it.

    numba imports the optional `coverage` package when present; `python bench/X.py` puts bench/ first
    on sys.path, where bench/coverage.py (not the package) would be imported and fail inside numba.
    """
    import importlib.util
    import sys

    mod = sys.modules.get("coverage")
    if mod is not None:
        shadow = not hasattr(mod, "Coverage")
    else:
        try:
            spec = importlib.util.find_spec("coverage")
        except (ImportError, ValueError):
            spec = None
        shadow = spec is not None and not str(spec.origin or "").endswith("__init__.py")
    if not shadow:
        from numba import njit
        return njit
    sys.modules["coverage"] = None  # import coverage -> ImportError: numba runs without coverage support
    try:
        from numba import njit
    finally:
        if mod is None:
            del sys.modules["coverage"]
        else:
            sys.modules["coverage"] = mod
    return njit




njit = _import_njit()

_announced = False


def _install_compile_log() -> None:
    """Log `COMPILING_MESSAGE` once, at the first compilation (a cache miss) of a kernel of this package."""
    from numba.core import event

    class _FirstCompile(event.Listener):
        def on_start(self, ev) -> None:
            global _announced
            disp = (ev.data or {}).get("dispatcher")
            module = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
            if not _announced and module.startswith("frontend.geometry."):
                _announced = True
                log.info(COMPILING_MESSAGE)

        def on_end(self, ev) -> None:
            pass

    event.register("numba:compile", _FirstCompile())


_install_compile_log()

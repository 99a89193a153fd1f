"""numba's `njit` for the geometry kernels, and one INFO line when they compile.

The kernels use `cache=True`: compiled code is kept in numba's cache (`__pycache__`), so only the
first use after a kernel file changes compiles (20-65 s on a small machine); later processes load
it in about 1 s. `njit` here logs that first compilation once, so a long first call is explained.
"""

from __future__ import annotations

import logging

from numba import njit  # noqa: F401  (re-exported: the kernels decorate with this njit)

log = logging.getLogger("frontend.geometry.kernels")

COMPILING_MESSAGE = "compiling the geometry kernels (first use, cached afterwards)"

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

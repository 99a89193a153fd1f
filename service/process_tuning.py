"""Process-wide CPU settings every `visnav` command starts with (docs/decisions/0036-process-cpu.md).

- OpenCV runs single-threaded unless `VISNAV_OPENCV_THREADS` says otherwise. The nodes are threads of
  their own, and OpenCV's worker pool spends CPU waiting: with two workers one SIFT pass of a 640x480
  image cost 225 ms of CPU against 170 ms with one, for a few ms less wall time.
- OpenBLAS (numpy's and scipy's) runs single-threaded unless `OPENBLAS_NUM_THREADS` is set. Its
  threads spin while the machine is busy: one SVD of a 2542x7 Jacobian in the triplet refinement
  took 18 ms with the default pool next to a running mission, and 0.27 ms with one thread.
- glibc keeps freed large blocks instead of returning them to the kernel at once. SIFT allocates about
  50 MB of scale space per image; handing those pages back and faulting them in again cost 35 ms of
  system time per image, a quarter of the pass.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys

log = logging.getLogger(__name__)

OPENCV_THREADS_ENV = "VISNAV_OPENCV_THREADS"
OPENCV_OWN_THREADS_ENV = "OPENCV_FOR_THREADS_NUM"
"""OpenCV's own setting, read when it is imported: commands that never use OpenCV do not import it."""
DEFAULT_OPENCV_THREADS = 1
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"
"""OpenBLAS's own setting, read when numpy or scipy load it; a value the user set is kept."""
DEFAULT_BLAS_THREADS = 1
# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 64 * 1024 * 1024
TRIM_THRESHOLD_BYTES = 512 * 1024 * 1024


class ProcessTuningError(ValueError):
    """A bad `VISNAV_OPENCV_THREADS` value."""


def opencv_threads_from_env(environ: dict[str, str] | None = None) -> int:
    """The OpenCV thread count: `VISNAV_OPENCV_THREADS` (an integer >= 1), else 1."""
    raw = (os.environ if environ is None else environ).get(OPENCV_THREADS_ENV, "").strip()
    if not raw:
        return DEFAULT_OPENCV_THREADS
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ProcessTuningError(f"{OPENCV_THREADS_ENV} must be an integer >= 1, got {raw!r}")
    return n


def keep_freed_memory() -> bool:
    """Ask glibc to serve large blocks from the heap and keep freed ones; False off glibc."""
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def tune_process() -> int:
    """Apply the settings; returns the OpenCV thread count set. OpenCV is not imported here (0.14 s, which
    `config`, `graph` and `goto` do not need): the count goes to OpenCV's own variable, or to OpenCV itself
    when it is already loaded. The BLAS count only takes effect when numpy is not loaded yet (as in every
    `visnav` command)."""
    if "numpy" in sys.modules:
        log.debug("numpy is already loaded: OpenBLAS keeps its thread count")
    os.environ.setdefault(BLAS_THREADS_ENV, str(DEFAULT_BLAS_THREADS))
    threads = opencv_threads_from_env()
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(threads)
    else:
        os.environ[OPENCV_OWN_THREADS_ENV] = str(threads)
    if not keep_freed_memory():
        log.debug("mallopt not available: freed memory goes back to the kernel")
    return threads

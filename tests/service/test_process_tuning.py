"""Process-wide CPU settings: the OpenCV thread count from the environment, glibc's freed-memory policy."""

import os
import subprocess
import sys

import cv2
import pytest

from service.process_tuning import (
    DEFAULT_OPENCV_THREADS,
    OPENCV_THREADS_ENV,
    ProcessTuningError,
    opencv_threads_from_env,
    tune_process,
)


def test_thread_count_defaults_to_one_and_reads_the_environment():
    assert opencv_threads_from_env({}) == DEFAULT_OPENCV_THREADS == 1
    assert opencv_threads_from_env({OPENCV_THREADS_ENV: " 3 "}) == 3


@pytest.mark.parametrize("raw", ["0", "-2", "two", "1.5"])
def test_a_bad_thread_count_is_refused_in_one_line(raw):
    with pytest.raises(ProcessTuningError) as e:
        opencv_threads_from_env({OPENCV_THREADS_ENV: raw})
    assert str(e.value) == f"VISNAV_OPENCV_THREADS must be an integer >= 1, got '{raw}'"


def test_tune_process_sets_opencv_threads(monkeypatch):
    before = cv2.getNumThreads()
    try:
        monkeypatch.setenv(OPENCV_THREADS_ENV, "2")
        assert tune_process() == 2 and cv2.getNumThreads() == 2
        monkeypatch.delenv(OPENCV_THREADS_ENV)
        assert tune_process() == 1 and cv2.getNumThreads() == 1
    finally:
        cv2.setNumThreads(before)


def test_a_command_that_never_uses_opencv_does_not_load_it_and_opencv_loaded_later_has_the_count():
    code = ("import sys, os\n"
            "os.environ['VISNAV_OPENCV_THREADS'] = '3'\n"
            "from service.process_tuning import tune_process\n"
            "tune_process()\n"
            "print('cv2' in sys.modules)\n"
            "import cv2\n"
            "print(cv2.getNumThreads())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "3"]  # OpenCV's own default is the core count


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
def test_freed_scale_space_is_kept_instead_of_faulted_in_again():
    # a fresh process: after the settings, repeated 50 MB allocations touch no new pages
    code = (
        "import resource, numpy as np\n"
        "from service.process_tuning import keep_freed_memory\n"
        "assert keep_freed_memory()\n"
        "np.ones(50_000_000 // 8)\n"
        "r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
        "for _ in range(5):\n"
        "    np.ones(50_000_000 // 8)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)\n")
    faults = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
    # measured: 0 with the settings, about 4800 without (glibc returns the block and faults it in again)
    assert faults < 100


def _openblas_threads_code(env_line: str) -> str:
    return ("import os, ctypes\n"
            f"{env_line}\n"
            "from service.process_tuning import tune_process\n"
            "tune_process()\n"
            "import numpy, scipy.linalg\n"
            "libs = sorted({l.split()[-1] for l in open('/proc/self/maps') if 'openblas' in l and '.so' in l})\n"
            "for path in libs:\n"
            "    lib = ctypes.CDLL(path)\n"
            "    name = next(n for n in ('scipy_openblas_get_num_threads64_', 'scipy_openblas_get_num_threads',\n"
            "                            'openblas_get_num_threads') if hasattr(lib, n))\n"
            "    print(getattr(lib, name)())\n")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/maps")
def test_numpy_and_scipy_blas_run_one_thread_unless_the_user_set_a_count():
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    run = lambda code: subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,  # noqa: E731
                                      check=True, env=env).stdout.split()
    default = run(_openblas_threads_code("pass"))
    assert len(default) >= 2 and set(default) == {"1"}  # numpy's and scipy's own OpenBLAS
    assert set(run(_openblas_threads_code("os.environ['OPENBLAS_NUM_THREADS'] = '2'"))) == {"2"}

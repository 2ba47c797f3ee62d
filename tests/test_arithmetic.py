"""What the service's processes are started with (service/planning/arithmetic.py): one thread
each, and on x86-64 with AVX2 the same numpy and OpenBLAS kernels whatever the CPU."""

import os
import subprocess
import sys

import pytest

from service.planning import arithmetic

PROBE = ("import numpy, numpy._core._multiarray_umath as umath\n"
         "a = numpy.ones((64, 64)); a @ a\n"
         "print(umath.__cpu_features__['X86_V4'])")


@pytest.fixture
def clean(monkeypatch):
    for name in (*arithmetic.SINGLE_THREADED, *arithmetic.SAME_KERNELS):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def test_a_started_process_runs_numpy_without_avx512_and_openblas_on_its_haswell_kernels(clean):
    values = arithmetic.child_environment()
    assert values.items() >= arithmetic.SINGLE_THREADED.items()
    if not set(arithmetic.SAME_KERNELS) <= set(values):
        pytest.skip("not x86-64 with AVX2 and FMA: the kernels are not pinned here")
    probe = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                           env={**os.environ, **values, "OPENBLAS_VERBOSE": "2"}, check=True)
    assert probe.stdout.strip() == "False"  # the names are numpy's: it starts, AVX-512 off
    assert "Core: Haswell" in probe.stderr


def test_what_the_operator_set_is_kept(clean):
    clean.setenv("OPENBLAS_CORETYPE", "Zen")
    clean.setenv("OMP_NUM_THREADS", "2")
    values = arithmetic.child_environment()
    assert "OPENBLAS_CORETYPE" not in values and "OMP_NUM_THREADS" not in values
    assert values["OPENBLAS_NUM_THREADS"] == "1"

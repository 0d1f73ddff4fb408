"""Shared fixtures: every kernel test runs on each available device (CPU always, CUDA when present).

``WARPFIT_TEST_DEVICES=cpu`` (or ``cuda``) restricts the set.
"""

import os

import numpy as np
import pytest


def _devices():
    import warpfit.runtime as rt

    wp = rt.warp()
    names = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])
    wanted = os.environ.get("WARPFIT_TEST_DEVICES")
    if wanted:
        names = [n for n in names if n.split(":")[0] in wanted.split(",")]
    return names


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", _devices())


@pytest.fixture(scope="session")
def synth_device():
    """Where tests synthesise captures: the CPU, unless this Warp build has no CPU compiler (the GPU machine's
    stripped pack), then the first CUDA device."""
    import warpfit.runtime as rt

    return "cpu" if rt.warp().is_cpu_available() else "cuda:0"


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

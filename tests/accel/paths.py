"""``kernel_path``: an autouse fixture that runs each test of the module (or directory) that
imports it twice, with the compiled kernels of lapctl.accel (where numba is installed) and on
the numpy path, so both meet the oracles (finite differences, scikit-learn, build_qp)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from lapctl import accel


@pytest.fixture(autouse=True, params=["compiled", "numpy"])
def kernel_path(request: pytest.FixtureRequest) -> Iterator[str]:
    if request.param == "compiled" and not accel.AVAILABLE:
        pytest.skip("numba is not installed")
    old = accel.set_enabled(request.param == "compiled")
    try:
        yield str(request.param)
    finally:
        accel.set_enabled(old)

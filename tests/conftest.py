"""Shared fixtures and the tolerance table of the test suite."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

#: Named tolerances (see the test that uses each).
TOL = {
    "symbolic_vs_hand": 1e-12,  # CasADi derivation vs hand derivation, relative
    "fd_rel": 1e-6,  # central finite differences, relative
    "error_dynamics": 1e-7,  # closed loop of the controller model vs linear error ODE, abs
    "rk4_vs_cvodes_varpi": 1e-3,  # rad/s, Gait 1, 20 s, dt = 0.01
    "rk4_vs_cvodes_rot": 1e-5,  # rotation-matrix entries
    "rk4_vs_cvodes_z": 1e-5,  # m
}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture
def tol() -> dict[str, float]:
    """The named tolerance table, as a fixture (test modules do not import each other)."""
    return TOL

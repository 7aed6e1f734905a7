"""The exported C controller, flown: a closed loop whose control comes from the C library.

``tiltcas codegen`` writes the gait FL law (Eqs. (13)-(15)) as C99. Point checks against
the SX Function exist in ``tests/test_codegen.py``; here the generated source is compiled
into a shared library, loaded with ``casadi.external`` and called at every RK4 stage of a
20 s Gait 1 flight on the plant (Eqs. (1)-(7)).

- ``--measurement rotation`` exports the formulation :class:`tiltcas.flight.simulator.Simulator`
  flies (plant state with W_R in, sin/cos read off W_R): the C flight matches the
  simulator to 1e-9 over all 20 s (measured: bit for bit).
- The default Euler-angle export matches the same loop with its SX Function to 1e-12, and
  the simulator to 1e-9 over the first 0.1 s and to 2e-7 over 20 s (the two laws are
  written differently; see the test).
"""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from tiltcas import codegen
from tiltcas.flight.simulator import Simulator
from tiltcas.model.dynamics import N_PLANT
from tiltcas.model.params import GAIT_1, Gains, SimulationConfig

pytestmark = [
    pytest.mark.compiler,
    pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"),
]


def _load_exported_controller(tmp_path, measurement: str = "euler") -> ca.Function:
    res = codegen.export_controller(tmp_path / "ctl", n_tests=100, measurement=measurement)
    src = res.directory / f"{codegen.CONTROLLER_NAME}.c"
    lib = tmp_path / "libtiltcas_fl.so"
    cc = shutil.which("cc") or shutil.which("gcc")
    subprocess.run([cc, "-O2", "-fPIC", "-shared", "-ffp-contract=off", str(src), "-o", str(lib)], check=True)
    return ca.external(codegen.CONTROLLER_NAME, str(lib))


def _fly(
    controller: ca.Function, sim: Simulator, gains: Gains, x0: np.ndarray, n: int, dt: float
) -> np.ndarray:
    """RK4 on the plant (Eqs. (1)-(7)) with ``controller`` called at every stage, as the simulator does."""
    xp = ca.MX.sym("xp", N_PLANT)
    t = ca.MX.sym("t")
    alpha = np.asarray(GAIT_1, dtype=float)
    F, tau = sim.model.F(alpha), sim.model.tau(alpha)
    state = xp if controller.name_in(0) == "xp" else sim.model.measure(xp)
    u = controller(state, sim.reference.function(t, np.zeros(4)), alpha, gains.as_vector())[0]
    f = ca.Function("f", [t, xp], [sim.model.plant_ft(xp, u, F, tau)])
    k1 = f(t, xp)
    k2 = f(t + dt / 2, xp + dt / 2 * k1)
    k3 = f(t + dt / 2, xp + dt / 2 * k2)
    k4 = f(t + dt, xp + dt * k3)
    step = ca.Function("step", [t, xp], [xp + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    x = np.empty((n, N_PLANT))
    x[0] = x0
    for k in range(n - 1):
        x[k + 1] = np.asarray(step(k * dt, x[k])).ravel()
    return x


@pytest.mark.parametrize(
    "gains",
    [Gains(), Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)],
    ids=["paper-gains", "hurwitz-gains"],
)
def test_a_flight_with_the_exported_c_controller_matches_the_simulator(tmp_path, gains):
    ctl = _load_exported_controller(tmp_path)
    assert ctl.name_in() == ["x", "ref", "alpha", "gains"]
    sim = Simulator(backend="sx")
    dt = 0.01
    result = sim.run(GAIT_1, gains, config=SimulationConfig(duration=20.0, dt=dt))
    n = result.x.shape[0]
    x_c = _fly(ctl, sim, gains, result.x[0], n, dt)
    x_sx = _fly(codegen.controller_function(), sim, gains, result.x[0], n, dt)
    scale = np.maximum(np.abs(result.x).max(axis=0), 1.0)
    # 1. The compiled C and the SX Function it was generated from, in the same loop: the
    #    same flight to round-off over all 2001 samples.
    assert (np.abs(x_c - x_sx) / scale).max() < 1e-12
    # 2. Against the simulator, to 1e-9 where the formulations agree to round-off, that is
    #    the first 0.1 s. The simulator's law reads sin/cos of the attitude off W_R
    #    (``control_trig``) where the exported law takes the Euler angles; the two give
    #    U to about 1e-8 rad/s^2 (of about 700 rad/s^2) after one step, and the
    #    closed loop carries that difference on, so over 20 s it grows to a few 1e-8
    #    of each state's range (a regression bound, measured: 6e-8 with the paper's
    #    marginal gains, 3e-9 with Hurwitz gains).
    err = (np.abs(x_c - result.x) / scale).max(axis=1)
    assert err[:11].max() < 1e-9, f"{err[:11].max():.2e}"
    assert err.max() < 2e-7, f"largest scaled difference {err.max():.2e} at sample {err.argmax()}"
    # The measured yaw never reaches +-pi here, so the simulator's branch tracking of psi
    # is the plain atan2 that ``measure`` uses.
    assert np.abs(result.attitude[:, 2]).max() < 3.0
    # A real flight, not a trivial one: the speeds move by tens of rad/s.
    assert np.ptp(result.varpi, axis=0).min() > 10.0


@pytest.mark.parametrize(
    "gains",
    [Gains(), Gains((3.0,) * 3, (3.0,) * 3, (1.0,) * 3)],
    ids=["paper-gains", "hurwitz-gains"],
)
def test_the_exported_rotation_controller_flies_the_simulators_flight_to_1e9(tmp_path, gains):
    """``--measurement rotation`` exports the simulator's own formulation (W_R in, sin/cos
    read off W_R): flown in C, the whole 20 s flight matches ``Simulator`` to 1e-9."""
    ctl = _load_exported_controller(tmp_path, "rotation")
    assert ctl.name_in() == ["xp", "ref", "alpha", "gains"]
    sim = Simulator(backend="sx")
    dt = 0.01
    result = sim.run(GAIT_1, gains, config=SimulationConfig(duration=20.0, dt=dt))
    n = result.x.shape[0]
    x_c = _fly(ctl, sim, gains, result.x[0], n, dt)
    scale = np.maximum(np.abs(result.x).max(axis=0), 1.0)
    err = (np.abs(x_c - result.x) / scale).max(axis=1)
    assert err.max() < 1e-9, f"largest scaled difference {err.max():.2e} at sample {err.argmax()}"
    print(f"rotation export vs Simulator over 20 s: {err.max():.2e}")
    assert np.abs(result.attitude[:, 2]).max() < 3.0  # psi never near +-pi: plain atan2 branch
    assert np.ptp(result.varpi, axis=0).min() > 10.0  # a real flight

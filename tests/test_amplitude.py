"""The marginal Section 3.2 loops: an undamped oscillation of amplitude |y''(0)| / sqrt 2.

With K_P1 = K_P2 = K_P3 = I each attitude error loop is y''' + y'' + y' + y = 0, that is
(s + 1)(s^2 + 1). From the start of Section 5.3 (y = y' = 0, y'' = c != 0 for a tilted
gait) the closed form is y(t) = (c / 2) (e^-t - cos t + sin t): a 1 rad/s oscillation of
amplitude |c| / sqrt 2 once e^-t has decayed. The README and the reproduction report state
0.97 and 1.83 rad in theta and psi for Gait 1 on the design model (Eq. (8)).

The reference value c = y''(0) is computed here by hand from the paper's Eqs. (4)-(5) and
(8) with NumPy, not from :mod:`tiltcas.model.dynamics`.
"""

from __future__ import annotations

import numpy as np
import pytest

from tiltcas.experiments.flight_history import initial_output_acceleration
from tiltcas.flight.simulator import simulate_controller_model
from tiltcas.model.params import GAIT_1, GAIT_2, Vehicle


def _yddot0_by_hand(gait) -> np.ndarray:
    """Angular acceleration I_B^-1 tau(alpha) w at |varpi| = 300, Eqs. (4), (5) and (8)."""
    v = Vehicle()
    s, c = np.sin(gait), np.cos(gait)
    L, Kf, Km = v.L, v.Kf, v.Km
    tau = np.array(
        [
            [0.0, L * Kf * c[1] - Km * s[1], 0.0, -L * Kf * c[3] + Km * s[3]],
            [L * Kf * c[0] + Km * s[0], 0.0, -L * Kf * c[2] - Km * s[2], 0.0],
            [
                L * Kf * s[0] - Km * c[0],
                -L * Kf * s[1] - Km * c[1],
                L * Kf * s[2] - Km * c[2],
                -L * Kf * s[3] - Km * c[3],
            ],
        ]
    )
    varpi = np.array([-300.0, 300.0, -300.0, 300.0])
    return (tau @ (varpi * np.abs(varpi))) / np.array(v.inertia)


@pytest.mark.parametrize("gait", [GAIT_1, GAIT_2], ids=["gait1", "gait2"])
def test_initial_attitude_acceleration_matches_the_hand_derivation(gait):
    np.testing.assert_allclose(initial_output_acceleration(gait)[:3], _yddot0_by_hand(gait), rtol=1e-12)


def test_design_model_follows_the_closed_form_and_its_amplitude():
    c = _yddot0_by_hand(GAIT_1)
    t, x = simulate_controller_model(GAIT_1, duration=40.0, dt=0.01)
    closed = (c[None, :] / 2) * (np.exp(-t)[:, None] - np.cos(t)[:, None] + np.sin(t)[:, None])
    # The whole history, not only the amplitude (CVODES at 1e-12; the loop is marginal,
    # so the error grows slowly with time: 1e-6 rad over 40 s is ample).
    np.testing.assert_allclose(x[:, 0:3], closed, atol=1e-6)
    late = t >= 30.0  # e^-30 ~ 1e-13: only the undamped part is left
    amplitude = np.abs(x[late, 0:3]).max(axis=0)
    np.testing.assert_allclose(amplitude, np.abs(c) / np.sqrt(2), rtol=1e-4, atol=1e-9)  # phi: c = 0
    # The numbers the README and the report print for Gait 1 (theta, psi), to their 2 digits.
    assert round(float(np.abs(c[1]) / np.sqrt(2)), 2) == 0.97
    assert round(float(np.abs(c[2]) / np.sqrt(2)), 2) == 1.83

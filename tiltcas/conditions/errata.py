"""Where the printed Eqs. (10)-(15) differ from what CasADi derives: the errata, by code.

Each printed form that differs is built here *as printed*, evaluated beside the
derivation of :mod:`tiltcas.model.feedback` at a reproducible set of states, and reported
as an :class:`Erratum` with the numbers that show the difference. The errata of the
invertibility conditions (Eqs. (16)-(19)) live with those conditions.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import casadi as ca
import numpy as np

from tiltcas.model.dynamics import build_model, hat, rotation_zyx, signed_square
from tiltcas.model.feedback import build_feedback
from tiltcas.model.params import REQUIRED_SIGNS, Gains, Vehicle

__all__ = ["Erratum", "model_errata", "printed_y2_altitude", "printed_ma"]


@dataclass(frozen=True)
class Erratum:
    """One difference between the print and the derivation.

    Attributes
    ----------
    equation : str
        Where (e.g. ``"Eq. (10)"``).
    printed : str
        The printed form.
    derived : str
        What the derivation gives (and tiltcas implements).
    kind : str
        ``"typo"``, ``"inconsistent model"``, ``"notation"`` or ``"unnecessary condition"``.
    evidence : str
        Numbers from evaluating both forms.
    """

    equation: str
    printed: str
    derived: str
    kind: str
    evidence: str

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return asdict(self)


def _sample_states(n: int = 64, seed: int = 2024) -> tuple[np.ndarray, np.ndarray]:
    """Reproducible controller-model states (16) and gaits (4) for the comparisons."""
    rng = np.random.default_rng(seed)
    x = rng.normal(scale=0.5, size=(n, 16))
    x[:, 0:3] = rng.uniform(-0.8, 0.8, size=(n, 3))
    x[:, 12:16] = np.asarray(REQUIRED_SIGNS) * rng.uniform(200.0, 500.0, size=(n, 4))
    return x, rng.uniform(-1.0, 1.0, size=(n, 4))


def printed_y2_altitude(vehicle: Vehicle = Vehicle()) -> ca.Function:
    """Z'' as printed in Eq. (10): -g + [0 0 1] (Kf/m) W_R F(alpha) w (F already holds Kf)."""
    x, alpha = ca.SX.sym("x", 16), ca.SX.sym("alpha", 4)
    m = build_model(vehicle)
    R = rotation_zyx(x[0], x[1], x[2])
    w = signed_square(x[12:16])
    z2 = -vehicle.g + (vehicle.Kf / vehicle.m) * (R @ m.F(alpha) @ w)[2]
    return ca.Function("printed_z2", [x, alpha], [z2], ["x", "alpha"], ["z2"])


def printed_ma(vehicle: Vehicle = Vehicle(), with_kf: bool = True) -> ca.Function:
    """Ma_4 as printed in Eq. (12): [0 0 1] (Kf/m) W_R hat(omega_B) F(alpha) w.

    Parameters
    ----------
    vehicle : Vehicle
    with_kf : bool
        Keep the printed extra Kf (True) or drop it to isolate the kinematic difference.
    """
    x, alpha = ca.SX.sym("x", 16), ca.SX.sym("alpha", 4)
    m = build_model(vehicle)
    R = rotation_zyx(x[0], x[1], x[2])
    w = signed_square(x[12:16])
    k = vehicle.Kf if with_kf else 1.0
    ma4 = (k / vehicle.m) * (R @ hat(x[9:12]) @ m.F(alpha) @ w)[2]
    return ca.Function("printed_ma4", [x, alpha], [ma4], ["x", "alpha"], ["ma4"])


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def model_errata(vehicle: Vehicle = Vehicle()) -> list[Erratum]:
    """Compare Eqs. (10)-(15) as printed with the derivation.

    Parameters
    ----------
    vehicle : Vehicle

    Returns
    -------
    list of Erratum
    """
    fb = build_feedback(vehicle)
    xs, gaits = _sample_states()
    z2_der = np.array([float(fb.outputs(x, a)[2][3]) for x, a in zip(xs, gaits, strict=True)])
    z2_fn = printed_y2_altitude(vehicle)
    z2_pr = np.array([float(z2_fn(x, a)) for x, a in zip(xs, gaits, strict=True)])
    ma_der = np.array([float(fb.decoupling(x, a)[1][3]) for x, a in zip(xs, gaits, strict=True)])
    ma_fn = printed_ma(vehicle, with_kf=False)
    ma_pr = np.array([float(ma_fn(x, a)) for x, a in zip(xs, gaits, strict=True)])
    level = xs.copy()
    level[:, 0:2] = 0.0  # phi = theta = 0
    ma_der0 = np.array([float(fb.decoupling(x, a)[1][3]) for x, a in zip(level, gaits, strict=True)])
    ma_pr0 = np.array([float(ma_fn(x, a)) for x, a in zip(level, gaits, strict=True)])
    thrust = z2_der + vehicle.g
    printed_thrust = z2_pr + vehicle.g
    ratio = np.median(printed_thrust / thrust)

    vp = ca.SX.sym("varpi")
    dw = ca.Function("dw", [vp], [ca.jacobian(signed_square(vp), vp)])
    slopes = {v: float(dw(v)) for v in (-300.0, -1e-3, 0.0, 1e-3, 300.0)}

    # Eq. (15) as printed: y4'' = ... with the K_PZ1 term on (y4r' - y4'): a second-order law.
    g = Gains()
    k1, k2, k3 = g.kpz1, g.kpz2, g.kpz3
    printed_poles = np.roots([1.0, k1 + k2, k3])
    intended_poles = np.roots([1.0, k1, k2, k3])
    return [
        Erratum(
            "Eq. (10) (and the fourth row of Eq. (12))",
            "[0 0 1] (K_f/m) W_R F(alpha) w",
            "[0 0 1] (1/m) W_R F(alpha) w: F(alpha) of Eq. (3) already carries K_f (Eq. (1) has 1/m)",
            "typo",
            f"over {len(xs)} random states the printed vertical thrust acceleration is "
            f"{ratio:.4e} times the derived one (= K_f = {vehicle.Kf:.4e}).",
        ),
        Erratum(
            "Eq. (11)",
            "(varpi_i |varpi_i|)' = 2 varpi_i' |varpi_i| *if* varpi_1,3 < 0, varpi_2,4 > 0",
            "the identity holds for every varpi_i (d(x|x|)/dx = 2|x|, continuous at 0); the sign "
            "pattern is needed for the thrust direction, not for Eq. (11)",
            "unnecessary condition",
            "CasADi's derivative of varpi |varpi| at varpi = "
            + ", ".join(f"{v:g}: {d:g}" for v, d in slopes.items())
            + " (= 2 |varpi| on both signs and at 0).",
        ),
        Erratum(
            "Eq. (12), drift Ma",
            "[0 0 1] (K_f/m) W_R hat(omega_B) F(alpha) w [0 0 0 1]^T",
            "Ma_4 = (1/m) d/dt(e3^T W_R(phi, theta, psi)) F w along Eq. (8) (eta' = omega_B), i.e. "
            "(1/m) (-c_theta q, c_phi c_theta p - s_phi s_theta q, -s_phi c_theta p - c_phi s_theta q) F w; "
            "the print differentiates W_R with Eq. (7) (W_R' = W_R hat(omega)), the plant's kinematics, "
            "while the rest of the design uses the controller model of Eq. (8). It also repeats the "
            "extra K_f and writes the scalar before the unit vector e4",
            "inconsistent model",
            f"without the extra K_f, the printed Ma_4 differs from the derived one by up to "
            f"{_rel(ma_pr, ma_der):.1%} (relative to the largest |Ma_4|) at random attitudes "
            f"(|phi|, |theta| < 0.8 rad) and by {_rel(ma_pr0, ma_der0):.1e} at phi = theta = 0, where "
            "the two coincide. With the derived Ma the closed controller model has exactly y''' = v.",
        ),
        Erratum(
            "Eq. (15)",
            "y4d'' = y4r'' + K_PZ1 (y4r' - y4') + K_PZ2 (y4r' - y4') + K_PZ3 (y4r - y4)",
            "y4d''' = y4r''' + K_PZ1 (y4r'' - y4'') + K_PZ2 (y4r' - y4') + K_PZ3 (y4r - y4), the "
            "third-order law that Eq. (13) needs (Z has relative degree three like phi, theta, psi)",
            "typo",
            "as printed the left side is a second derivative (Eq. (13) cannot use it) and the first "
            f"two terms are one (gain K_PZ1 + K_PZ2 = {k1 + k2:g}); read as a second-order loop its "
            f"poles would be {', '.join(f'{p:.3f}' for p in printed_poles)}; the intended third-order "
            f"loop has poles {', '.join(f'{p:.3f}' for p in intended_poles)}.",
        ),
        Erratum(
            "Section 5.3, input",
            "the input vector is [varpi1'', varpi2'', varpi3'', varpi4'']",
            "U = [varpi1', ..., varpi4'] (Eq. (12) defines U as the first derivative)",
            "typo",
            "the initial condition assigns varpi (not its rate), consistent with U = varpi'.",
        ),
        Erratum(
            "Section 5.3, initial attitude",
            "phi_i = 0, theta_i = 0, and phi_i = 0",
            "phi_i = theta_i = psi_i = 0",
            "typo",
            "the third angle is the yaw psi.",
        ),
        Erratum(
            "Eq. (2), text",
            "W_R is the rotational matrix from the inertial frame to the body-fixed frame",
            "W_R maps body-frame vectors to the inertial frame",
            "notation",
            "Eq. (1) applies W_R to the body-frame force F(alpha) w to get an inertial acceleration, and "
            "Eq. (7) W_R' = W_R hat(omega_B) with omega_B in the body frame; both need body-to-inertial.",
        ),
    ]

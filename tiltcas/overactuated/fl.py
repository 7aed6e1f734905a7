"""Over-actuated feedback linearization: all eight inputs (Section 6.3).

Derived by CasADi from :mod:`tiltcas.overactuated.model`, in the pattern of
:mod:`tiltcas.model.feedback`: Lie derivatives with ``casadi.jtimes``, the decoupling
matrix with ``casadi.jacobian``. Two output choices:

``position_attitude`` (the authors' reference configuration, 6 outputs)
    y = (p, a) with p the position and ``a = -e_R = 1/2 vee(R - R^T)`` for R_d = I,
    where e_R = 1/2 vee(R^T R_d - R_d^T R) is the authors' rotation-matrix error
    (so e_R ~ reference minus attitude, like the error convention of Eq. (14)).
    Position derivatives are exact: p''' = (1/m) R hat(omega) F w
    + (1/m) R [F, d(F w)/d alpha] u, i.e. the drift (1/m) dR/dt F w and the position
    rows of J_R [[F; tau], d([F; tau] w)/d alpha].
    For the attitude the authors take omega and omega' as the first two derivatives
    of ``a`` (exact at R = I, the small-angle analogue of Eq. (8)); then
    a''' := omega'' = I_B^-1 [tau, d(tau w)/d alpha] u has no drift. This is the
    ``chain="authors"`` default; ``chain="exact"`` differentiates ``a`` itself.
``attitude_altitude`` (the outputs of the gait experiments, 4 outputs)
    y = (phi, theta, psi, Z) of Eq. (9) on the Euler model (Eq. (8)), eight inputs.

Both are derived on the design model of :func:`~.model.build_oa_model`: the paper's
Eq. (4) by default, or (``design="rigid"``) Euler's equation with omega x (I_B omega) and
the rotors' gyroscopic torque omega x h, so that the law cancels what a rigid plant has
(the rate h' of the spin momentum stays out: it is linear in u and would lower the
relative degree of the attitude outputs, see :mod:`~tiltcas.overactuated.model`).

For both, y''' = Delta(x) u + b(x) and the law is the weighted minimum-norm inverse

    u = W^-1 Delta^T (Delta W^-1 Delta^T)^-1 (v - b),
    v = y_r''' + K1 (y_r'' - y'') + K2 (y_r' - y') + K3 (y_r - y),

which for W = I is the Moore-Penrose pseudo-inverse the authors use (Delta has full
row rank). The reference is the vector [y_r, y_r', y_r'', y_r'''] (4 n_y entries).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from tiltcas.model.feedback import condition_number_1
from tiltcas.model.params import Vehicle
from tiltcas.overactuated.model import N_U, N_X, N_XE, OMEGA, POS, ROT, build_oa_model

__all__ = ["OUTPUT_CHOICES", "OUTPUT_NAMES", "OAFeedback", "build_oa_feedback", "vee", "attitude_error"]

#: The two output choices.
OUTPUT_CHOICES: tuple[str, ...] = ("position_attitude", "attitude_altitude")
#: Names of the outputs of each choice.
OUTPUT_NAMES: dict[str, tuple[str, ...]] = {
    "position_attitude": ("X", "Y", "Z", "a1", "a2", "a3"),
    "attitude_altitude": ("phi", "theta", "psi", "Z"),
}


def vee(S: ca.SX) -> ca.SX:
    """Inverse of the hat operation: the 3-vector of a skew-symmetric 3x3 matrix."""
    return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])


def attitude_error(R: ca.SX, R_d: ca.SX | None = None) -> ca.SX:
    """The authors' rotation-matrix error e_R = 1/2 vee(R^T R_d - R_d^T R).

    Parameters
    ----------
    R : casadi.SX
        Attitude W_R (3x3).
    R_d : casadi.SX, optional
        Desired attitude (default identity).

    Returns
    -------
    casadi.SX
        3-vector; for R = exp(hat(theta)) and R_d = I, e_R = -theta + O(|theta|^3).
    """
    R_d = ca.SX.eye(3) if R_d is None else R_d
    return 0.5 * vee(R.T @ R_d - R_d.T @ R)


@dataclass(frozen=True)
class OAFeedback:
    """CasADi functions of one over-actuated FL law.

    Attributes
    ----------
    name : str
        Output choice (one of :data:`OUTPUT_CHOICES`).
    chain : str
        ``"authors"`` or ``"exact"`` (attitude derivatives of ``position_attitude``).
    n_y : int
        Number of outputs.
    design : str
        Design model the law is derived on (``"paper"`` or ``"rigid"``).
    rotor_inertia : float
        J_r of the rigid design model, kg m^2 (0 for the paper's).
    outputs : casadi.Function
        ``(x) -> (y, y1, y2)`` on the 26-state plant layout.
    decoupling : casadi.Function
        ``(x) -> (Delta, b)``: y''' = Delta u + b, Delta n_y x 8.
    ydddot : casadi.Function
        ``(x, u) -> y3`` along the model the law is derived on.
    control : casadi.Function
        ``(x, ref, gains, weights) -> (u, det_gram, cond_gram, v)`` on the plant layout:
        ``gains`` the 6-vector of :meth:`OAGains.as_vector`, ``weights`` the 8
        diagonal entries of W; ``det_gram`` and ``cond_gram`` the determinant and
        1-norm condition number of the Gram matrix (Delta D)(Delta D)^T of the
        unit-balanced Delta D, D = diag(w_hover I_4, I_4) (they feed the
        ``delta_ill_conditioned`` event of the stability criterion).
    """

    name: str
    chain: str
    n_y: int
    design: str
    rotor_inertia: float
    outputs: ca.Function
    decoupling: ca.Function
    ydddot: ca.Function
    control: ca.Function


def _lie(expr: ca.SX, x: ca.SX, xdot: ca.SX) -> ca.SX:
    return ca.jtimes(expr, x, xdot)


def _no_input(exprs: list[ca.SX], u: ca.SX) -> None:
    for order, e in enumerate(exprs, start=1):
        if ca.depends_on(e, u):
            raise RuntimeError(f"output derivative of order {order} depends on u: relative degree < 3")


@lru_cache(maxsize=16)
def build_oa_feedback(
    vehicle: Vehicle = Vehicle(),
    outputs: str = "position_attitude",
    chain: str = "authors",
    design: str = "paper",
    rotor_inertia: float = 0.0,
) -> OAFeedback:
    """Derive an over-actuated FL law.

    Parameters
    ----------
    vehicle : Vehicle
    outputs : str
        ``"position_attitude"`` (authors) or ``"attitude_altitude"`` (Eq. (9)).
    chain : str
        Attitude derivative chain of ``position_attitude``: ``"authors"`` (omega,
        omega' as the derivatives of a) or ``"exact"`` (Lie derivatives of a).
        Ignored for ``attitude_altitude``.
    design : str
        Design model (:func:`~.model.build_oa_model`): ``"paper"`` (Eq. (4)) or
        ``"rigid"`` (Euler's equation and the rotors' gyroscopic torque).
    rotor_inertia : float
        J_r of each rotor in the rigid design model, kg m^2.

    Returns
    -------
    OAFeedback

    Raises
    ------
    tiltcas.errors.ParameterError
        For an unknown output choice, chain or design, or a bad rotor inertia.
    RuntimeError
        If the relative degree is not three in every output (a modelling error).
    """
    from tiltcas.errors import ParameterError

    if outputs not in OUTPUT_CHOICES:
        raise ParameterError("outputs", outputs, "one of " + ", ".join(OUTPUT_CHOICES))
    if chain not in ("authors", "exact"):
        raise ParameterError("chain", chain, "'authors' or 'exact'")
    model = build_oa_model(vehicle, design, rotor_inertia)
    u = ca.SX.sym("u", N_U)
    x = ca.SX.sym("x", N_X)
    if outputs == "position_attitude":
        xdot = model.plant(x, u)
        R = ca.reshape(x[ROT], 3, 3)
        p = x[POS]
        p1 = _lie(p, x, xdot)
        p2 = _lie(p1, x, xdot)
        a = -attitude_error(R)
        if chain == "authors":
            a1 = x[OMEGA]
        else:
            a1 = _lie(a, x, xdot)
        a2 = _lie(a1, x, xdot)
        y, y1, y2 = ca.vertcat(p, a), ca.vertcat(p1, a1), ca.vertcat(p2, a2)
        _no_input([y1, y2], u)
        y3 = _lie(y2, x, xdot)
        k_index = (0, 0, 0, 1, 1, 1)  # position gains, then attitude gains
        x_ctrl, xc = x, x
    else:
        xc = ca.SX.sym("x", N_XE)
        xdot = model.euler_model(xc, u)
        y = ca.vertcat(xc[0], xc[1], xc[2], xc[5])
        y1 = _lie(y, xc, xdot)
        y2 = _lie(y1, xc, xdot)
        _no_input([y1, y2], u)
        y3 = _lie(y2, xc, xdot)
        k_index = (1, 1, 1, 0)
        x_ctrl = model.to_euler(x)
    n_y = y.numel()
    delta = ca.jacobian(y3, u)
    b = ca.substitute(y3, u, ca.DM.zeros(N_U))
    if ca.depends_on(delta, u):
        raise RuntimeError("the third output derivative is not affine in u")

    ref = ca.SX.sym("ref", 4 * n_y)
    gains = ca.SX.sym("gains", 6)
    weights = ca.SX.sym("weights", N_U)
    r0, r1, r2, r3 = (ref[i * n_y : (i + 1) * n_y] for i in range(4))
    k1 = ca.vertcat(*[gains[3 * j + 0] for j in k_index])
    k2 = ca.vertcat(*[gains[3 * j + 1] for j in k_index])
    k3 = ca.vertcat(*[gains[3 * j + 2] for j in k_index])
    v = r3 + k1 * (r2 - y2) + k2 * (r1 - y1) + k3 * (r0 - y)
    # Weighted minimum norm through a QR of (Delta W^-1/2)^T = Q Rq: u = W^-1/2 Q Rq^-T (v - b).
    # It equals W^-1 Delta^T (Delta W^-1 Delta^T)^-1 (v - b) without squaring cond(Delta)
    # (about 1e6 in raw units for W = I, whose Gram matrix would lose 12 digits).
    w_isqrt = 1.0 / ca.sqrt(weights)
    q_mat, r_mat = ca.qr((delta * ca.repmat(w_isqrt.T, n_y, 1)).T)
    u_cmd = w_isqrt * (q_mat @ ca.solve(r_mat.T, v - b))
    # Verdict quantities on the unit-balanced Delta D, D = diag(w_hover (4), 1 (4)):
    # columns d w/dt / w_hover (1/s) and d alpha/dt (rad/s) have comparable size.
    d_scale = ca.DM([vehicle.m * vehicle.g / (4.0 * vehicle.Kf)] * 4 + [1.0] * 4)
    delta_s = delta * ca.repmat(d_scale.T, n_y, 1)
    gram = delta_s @ delta_s.T
    cond = condition_number_1(gram, ca.solve(gram, ca.SX.eye(n_y)))

    def on_plant(expr: ca.SX) -> ca.SX:
        if x_ctrl is x:
            return expr
        return ca.substitute([expr], [xc], [x_ctrl])[0]

    prefix = f"oa_{outputs}" + ("_rigid" if design == "rigid" else "")  # the paper's names unchanged
    f_out = ca.Function(
        f"{prefix}_outputs", [x], [on_plant(y), on_plant(y1), on_plant(y2)], ["x"], ["y", "y1", "y2"]
    )
    f_dec = ca.Function(f"{prefix}_decoupling", [x], [on_plant(delta), on_plant(b)], ["x"], ["Delta", "b"])
    f_y3 = ca.Function(f"{prefix}_ydddot", [xc, u], [y3], ["x", "u"], ["y3"])
    f_ctl = ca.Function(
        f"{prefix}_control",
        [x, ref, gains, weights],
        [on_plant(u_cmd), on_plant(ca.det(gram)), on_plant(cond), on_plant(v)],
        ["x", "ref", "gains", "weights"],
        ["u", "det_gram", "cond_gram", "v"],
    )
    return OAFeedback(outputs, chain, n_y, model.design, model.rotor_inertia, f_out, f_dec, f_y3, f_ctl)

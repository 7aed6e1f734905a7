"""Round-off sensitivity of a comparison flight and the fixed-step stability of RK4 along it.

Two questions about one flight of :mod:`tiltcas.overactuated.compare`:

1. **Does the last digit of the start change the result?** The flight is repeated from
   the start perturbed at the round-off level: every state entry is moved by
   ``rel * z_i * max(|x_i|, 1)`` with ``z`` standard normal from a seeded generator
   (:func:`perturb_start`; the floor of 1 perturbs the entries that are zero, such as the
   position and the tilt angles, by ``rel`` in their unit). :func:`metric_shift` gives,
   per metric, how far the perturbed result moved (absolute difference; a verdict or
   cause that changes is flagged).
2. **Is the fixed step inside RK4's stability region?** For an explicit RK4 step h on a
   mode lambda the error is amplified by R(h lambda), R(z) = 1 + z + z^2/2 + z^3/6 +
   z^4/24; the step is stable on the mode iff |R(h lambda)| <= 1. The boundary crosses
   the negative real axis at :data:`RK4_REAL_BOUND` (about 2.785) and the imaginary axis
   at 2 sqrt(2); for a complex lambda :func:`rk4_boundary_radius` gives the distance to
   the boundary along its direction. :func:`stiffness_along` evaluates the closed-loop
   Jacobian at the flown states (the whole run, not only t = 0) and reports the largest
   |h lambda|, the bound in its direction and the largest amplification |R(h lambda)|
   over the decaying and marginal modes (Re lambda <= 0: a growing mode is physics, not
   the integrator; a real part within round-off of zero, 1e3 eps ||J||, counts as zero,
   since its sign is rounding that differs between CPUs). ``fixed_step_trusted`` is True
   iff that amplification never exceeds 1.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tiltcas.errors import ParameterError

__all__ = [
    "RK4_REAL_BOUND",
    "PERTURBATION",
    "rk4_amplification",
    "rk4_boundary_radius",
    "perturb_start",
    "StiffnessReport",
    "stiffness_along",
    "metric_shift",
    "sample_indices",
    "SHIFT_METRICS",
]

#: Relative size of the round-off perturbation of the start.
PERTURBATION: float = 1e-12
#: Largest amplification counted as stable (round-off in evaluating |R|).
_AMPLIFICATION_TOL: float = 1e-9


def rk4_amplification(z: np.ndarray | complex) -> np.ndarray:
    """|R(z)| of the classical RK4 step, R(z) = sum_{k<=4} z^k / k!."""
    z = np.asarray(z, complex)
    return np.abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))))


def rk4_boundary_radius(theta: float) -> float:
    """Distance from 0 to RK4's stability boundary along the direction exp(i theta).

    The smallest s > 0 with |R(s e^{i theta})| = 1: a root of the degree-8 polynomial
    |R(s e^{i theta})|^2 - 1 in s (numpy.roots). 0 when the direction leaves the region
    at once (Re e^{i theta} > 0 near the origin).

    Parameters
    ----------
    theta : float
        Direction, rad (pi: the negative real axis).

    Returns
    -------
    float
    """
    e = np.exp(1j * theta)
    # R(s e) = sum_k c_k s^k with c_k = e^k / k!; |R|^2 = sum_{j,k} c_j conj(c_k) s^(j+k).
    c = np.array([e**k / f for k, f in enumerate((1, 1, 2, 6, 24))])
    p = np.zeros(9)
    for j in range(5):
        for k in range(5):
            p[j + k] += (c[j] * np.conj(c[k])).real
    p[0] -= 1.0
    # Coefficients that are zero but for the rounding of e (p_1..p_5 on the imaginary axis,
    # where |R(i s)|^2 - 1 = s^8/576 - s^6/72): left in, they give spurious roots near 0.
    p[np.abs(p) < 1e-14] = 0.0
    roots = np.roots(p[::-1])
    pos = [r.real for r in roots if abs(r.imag) < 1e-9 * max(1.0, abs(r)) and r.real > 1e-9]
    if not pos:
        return 0.0
    s = min(pos)
    # a tangency at the origin (Re e > 0) gives |R| > 1 for every small s
    return 0.0 if rk4_amplification(0.5 * s * e) > 1.0 + 1e-12 else float(s)


#: Where RK4's stability boundary crosses the negative real axis (about 2.7853).
RK4_REAL_BOUND: float = rk4_boundary_radius(np.pi)


def perturb_start(x0: np.ndarray, seed: int, rel: float = PERTURBATION) -> np.ndarray:
    """The start moved at the round-off level: x_i + rel * z_i * max(|x_i|, 1), z ~ N(0, 1).

    Parameters
    ----------
    x0 : ndarray
    seed : int
        Seed of :func:`numpy.random.default_rng` (deterministic).
    rel : float

    Returns
    -------
    ndarray
    """
    x0 = np.asarray(x0, float)
    if not (np.isfinite(rel) and rel > 0):
        raise ParameterError("rel", rel, "a finite positive relative perturbation")
    z = np.random.default_rng(seed).standard_normal(x0.shape)
    return x0 + rel * z * np.maximum(np.abs(x0), 1.0)


@dataclass(frozen=True)
class StiffnessReport:
    """Fixed-step stability of one flight (see the module docstring).

    Attributes
    ----------
    h : float
        The fixed step, s.
    max_abs_h_lambda : float
        Largest |h lambda| over the evaluated samples and the decaying and marginal
        modes (Re lambda <= 0 after round-off; 0 if there is none).
    t_max_abs_h_lambda : float
        When, s.
    lambda_max : tuple of 2 float
        That eigenvalue (real, imaginary part >= 0: of a conjugate pair the upper one), 1/s.
    rk4_bound : float
        RK4's boundary radius in that eigenvalue's direction (2.785 on the negative
        real axis, 2 sqrt(2) on the imaginary axis).
    max_abs_h_lambda_growing : float
        Largest |h lambda| of the growing modes, Re lambda > 1e3 eps ||J|| (physical
        growth, which no stable integrator damps; for information).
    max_amplification : float
        Largest |R(h lambda)| over the decaying and marginal modes (Re lambda <= 0).
    t_max_amplification : float
        When, s: the first sample whose largest |R| is within 1e-9 of it (so that a tie
        along marginal modes does not depend on how the CPU rounds).
    n_samples : int
        Samples at which the Jacobian was evaluated.
    fixed_step_trusted : bool
        ``max_amplification <= 1`` (to 1e-9): no decaying or marginal mode is amplified
        by the step.
    """

    h: float
    max_abs_h_lambda: float
    t_max_abs_h_lambda: float
    lambda_max: tuple[float, float]
    rk4_bound: float
    max_abs_h_lambda_growing: float
    max_amplification: float
    t_max_amplification: float
    n_samples: int
    fixed_step_trusted: bool

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return asdict(self)


def sample_indices(n: int, max_samples: int = 600, dense_first: int = 200) -> np.ndarray:
    """Indices of the samples to evaluate: the first ``dense_first``, then evenly spread.

    The start is where the pseudo-inverse loops are stiffest, so every early sample is
    taken; ``max_samples`` more cover the rest of the run.
    """
    idx = np.r_[np.arange(min(n, dense_first)), np.linspace(0, n - 1, min(n, max_samples)).round()]
    return np.unique(idx.astype(int))


def stiffness_along(jacobians: np.ndarray, t: np.ndarray, h: float) -> StiffnessReport:
    """Eigenvalues of closed-loop Jacobians along a run against RK4's stability region.

    Parameters
    ----------
    jacobians : ndarray (n, nx, nx)
        d xdot / d x at the evaluated samples.
    t : ndarray (n,)
        Their times, s.
    h : float
        Fixed step, s.

    Returns
    -------
    StiffnessReport
    """
    if not (np.isfinite(h) and h > 0):
        raise ParameterError("h", h, "a finite positive step")
    jac = np.asarray(jacobians, float)
    ok = np.all(np.isfinite(jac.reshape(len(jac), -1)), axis=1)
    jac, t = jac[ok], np.asarray(t, float)[ok]
    if len(jac) == 0:
        nan = float("nan")
        return StiffnessReport(h, nan, nan, (nan, nan), nan, nan, nan, nan, 0, False)
    lam = np.linalg.eigvals(jac)  # (n, nx)
    # A real part within round-off of zero is zero: the sign LAPACK gives a marginal mode
    # (an oscillation, a free integrator) is rounding and differs between CPUs. The floor,
    # 1e3 eps ||J||_inf, covers the rounding of an eigenvalue whose condition number is up
    # to about 1e3 (not the eps^(1/k) error of a defective one, a Jordan block of size k:
    # such a mode may still be reported growing on one CPU and decaying on another). A
    # larger floor would hide a stiff mode of a Jacobian with a large norm (||J|| 1e13 in
    # the authors' FL loop) from the check.
    floor = 1e3 * np.finfo(float).eps * np.maximum(1.0, np.abs(jac).sum(axis=2).max(axis=1))
    lam = np.where(np.abs(lam.real) <= floor[:, None], 1j * lam.imag, lam)
    hl = h * lam
    decaying = lam.real <= 0  # decaying or marginal: RK4 must not amplify these
    grow = np.where(decaying, 0.0, np.abs(hl))
    k, j = np.unravel_index(int(np.argmax(np.where(decaying, np.abs(hl), -1.0))), hl.shape)
    lmax = complex(lam[k, j].real, abs(lam[k, j].imag))  # of a conjugate pair, the upper one
    amp = np.where(decaying, rk4_amplification(hl), 0.0)
    max_amp = float(amp.max())
    # When: the first sample within round-off of the largest. Along a run whose modes are all
    # marginal (|R| = 1 - O(1e-17) for an eigenvalue that is zero but for rounding) the exact
    # argmax is a tie that another CPU's eigenvalue rounding breaks differently.
    ka = int(np.flatnonzero(amp.max(axis=1) >= max_amp - _AMPLIFICATION_TOL)[0])
    return StiffnessReport(
        h=float(h),
        max_abs_h_lambda=float(np.abs(hl[k, j])) if decaying[k, j] else 0.0,
        t_max_abs_h_lambda=float(t[k]),
        lambda_max=(float(lmax.real), float(lmax.imag)),
        rk4_bound=rk4_boundary_radius(float(np.angle(lmax))),
        max_abs_h_lambda_growing=float(grow.max()),
        max_amplification=max_amp,
        t_max_amplification=float(t[ka]),
        n_samples=int(len(jac)),
        fixed_step_trusted=bool(max_amp <= 1.0 + _AMPLIFICATION_TOL),
    )


def _shift(a, b):
    if isinstance(a, dict):
        return {k: _shift(a[k], b.get(k)) for k in a}
    if a is None or b is None:
        return None if (a is None and b is None) else float("inf")
    return float(abs(float(b) - float(a)))


#: Metrics of :class:`~.metrics.FlightMetrics` compared by :func:`metric_shift`.
SHIFT_METRICS: tuple[str, ...] = (
    "settling_time",
    "settling_time_abs",
    "overshoot",
    "peak_error",
    "excursion",
    "max_abs_alpha",
    "max_abs_alpha_dot",
    "tilt_travel",
    "control_effort",
    "t_fail",
    "t_end",
)


def metric_shift(base, perturbed) -> dict:
    """How far each metric moved between a flight and its perturbed rerun.

    Parameters
    ----------
    base, perturbed : FlightMetrics

    Returns
    -------
    dict
        Per metric of :data:`SHIFT_METRICS` the absolute difference (nested per output
        where the metric is per output; inf when one side is None and the other not,
        None when both are), and ``verdict_changed`` / ``cause_changed`` (bool).
    """
    out = {name: _shift(getattr(base, name), getattr(perturbed, name)) for name in SHIFT_METRICS}
    out["verdict_changed"] = base.verdict != perturbed.verdict
    out["cause_changed"] = base.cause != perturbed.cause
    return out

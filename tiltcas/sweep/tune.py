"""Robust gains: the gains of a gait law that maximise the worst case over plant variants.

Criterion (stated, derived with CasADi): the **worst-case decay rate** of the closed loop's
linearisation at each variant's equilibrium,

    J(theta) = min_i ( -max Re lambda(A_i(theta)) ),   A_i = d f_i / d xi at xi_i*,

where f_i is the continuous closed loop (plant variant i, the law with parameters theta,
its own states) in minimal coordinates xi = (phi, theta, psi, Z, vZ, p, q, r, varpi_1..4,
law states), X, Y, vX, vY left out (they feed nothing back), and xi_i* its equilibrium at
the zero reference, found by Newton's method (``casadi.rootfinder``) from the variant's
level hover trim. The Jacobian is CasADi's, exact. A variant whose gait has no level
hover trim is counted apart, not judged. J > 0 means every variant's equilibrium is
locally exponentially stable with at least that rate.

The tuned parameters are the pole-placement poles of :func:`tiltcas.model.laws.default_gains`
(the multiple pole p of the attitude loops and p_z of the altitude loop, inside a stated box,
default [0.25, 4] rad/s, because the commanded motor acceleration grows like p^3) and, for
``indi``, the filter cut-off (inside [1, 20] Hz). They are searched by Nelder-Mead in
log-space (:func:`scipy.optimize.minimize`, deterministic from the defaults).

On the continuous loop the decay rate of ``integral`` rises with the pole (a relative
error of Delta scales out of the characteristic polynomial; only the drift's mismatch
remains, and faster loops dominate it), so its optimum sits on the box's upper bound;
``indi`` trades the loops against its filter's lag. The result says which parameter
ended on a bound. Beside the linear criterion, every variant is flown before and after
(the unchanged stability criterion, from the configured start): the fraction stable is
reported, not optimised.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from tiltcas.errors import ParameterError, SingularGaitError
from tiltcas.flight.plant import plant_parameters
from tiltcas.flight.samples import N_CL
from tiltcas.flight.simulator import Simulator, initial_state
from tiltcas.flight.vehicles import ParameterErrors, Spread, VehicleSpec, perturbed_vehicle
from tiltcas.model.dynamics import euler_rates, rotation_zyx
from tiltcas.model.laws import ControlLaw, default_gains
from tiltcas.model.params import Gains, SimulationConfig, StabilityCriteria, as_gait
from tiltcas.sweep.robust import draw_variants

__all__ = ["POLE_BOX", "CUTOFF_BOX", "TuneResult", "decay_rates", "tune"]

#: Box of the tuned poles, rad/s.
POLE_BOX: tuple[float, float] = (0.25, 4.0)
#: Box of the tuned INDI cut-off, Hz.
CUTOFF_BOX: tuple[float, float] = (1.0, 20.0)


@dataclass(frozen=True)
class TuneResult:
    """What ``tiltcas tune`` found.

    Attributes
    ----------
    gait : tuple of 4 float
    law : ControlLaw
        The tuned law (ki or cut-off included).
    gains : Gains
        The tuned PD gains.
    params : dict
        The tuned parameters (``pole``, ``pole_z``, and ``cutoff_hz`` for indi) and which
        ended on a bound of its box (``at_bound``).
    before, after : dict
        ``worst_decay`` (1/s; negative: some variant unstable), ``decay`` per variant
        (None: no trim), ``flown_stable`` (fraction of variants flown stable),
        ``flown_causes`` (failure causes counted).
    variants : list of dict
        The parameter errors of each variant.
    evaluations : int
    seconds : float
    """

    gait: tuple[float, float, float, float]
    law: ControlLaw
    gains: Gains
    params: dict
    before: dict
    after: dict
    variants: list = field(default_factory=list)
    evaluations: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict:
        """JSON-ready form (``tiltcas tune --json``)."""
        from dataclasses import asdict

        return {
            "gait": list(self.gait),
            "law": self.law.to_dict(),
            "gains": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.gains).items()},
            "criterion": "worst-case decay rate of the linearisations at the variants' equilibria, 1/s",
            "params": dict(self.params),
            "before": dict(self.before),
            "after": dict(self.after),
            "variants": list(self.variants),
            "evaluations": self.evaluations,
            "seconds": self.seconds,
        }


class _Linearisation:
    """The closed loop in minimal coordinates, its Jacobian and its equilibrium solver.

    Continuous law: f(xi) = xi' and the decay rate -max Re lambda(df/dxi). Sampled
    controller: the map of one control period F(xi_k) = xi_{k+1} (the delay line's commands
    are states too), its fixed point, and the decay rate -ln(rho(dF/dxi)) / T.
    """

    def __init__(self, sim: Simulator, config: SimulationConfig) -> None:
        loop = sim.extended_loop
        self.loop = loop
        nl, nd = loop.n_law, loop.n_delay
        self.discrete = loop.timing.discrete
        n = 12 + nl + (nd if self.discrete else 0)
        xi = ca.SX.sym("xi", n)
        alloc = ca.SX.sym("alloc", loop.n_alloc)
        gains = ca.SX.sym("gains", 12)
        eta, z, vz, omega, varpi, s = xi[0:3], xi[3], xi[4], xi[5:8], xi[8:12], xi[12 : 12 + nl]
        R = rotation_zyx(eta[0], eta[1], eta[2])
        x = ca.vertcat(0, 0, z, 0, 0, vz, ca.reshape(R, 9, 1), omega, varpi, eta[2], s)
        if not self.discrete:
            xdot = loop.closed_loop_ft(0.0, x, alloc, gains, ca.DM.zeros(4))[0]
            trig = ca.vertcat(*[f(eta[k]) for k in range(3) for f in (ca.sin, ca.cos)])
            f = ca.vertcat(euler_rates(trig, omega), xdot[2], xdot[5], xdot[15:18], xdot[18:22], xdot[N_CL:])
            residual = f
            self.period = None
        else:
            from tiltcas.model.dynamics import euler_zyx

            self.period = 1.0 / float(loop.timing.rate)
            step = loop.discrete_step(loop.substeps(config))
            zz = ca.vertcat(0.0, x, xi[12 + nl :])
            zn = step(zz, alloc, gains, ca.DM.zeros(4), self.period)[0][1:]
            Rn = ca.reshape(zn[6:15], 3, 3)
            f = ca.vertcat(euler_zyx(Rn), zn[2], zn[5], zn[15:18], zn[18:22], zn[N_CL:])
            residual = f - xi
        p = ca.vertcat(alloc, gains)
        self.f = ca.Function("f_reduced", [xi, p], [residual])
        self.jac = ca.Function("jac_reduced", [xi, p], [ca.jacobian(f, xi)])
        self.root = ca.rootfinder("equilibrium", "newton", self.f, {"error_on_fail": False, "abstol": 1e-10})
        self.n = n

    def decay(self, alloc: np.ndarray, gains: Gains, varpi_trim: np.ndarray) -> float | None:
        """The decay rate at the equilibrium near the hover trim, 1/s (None: Newton failed)."""
        p = np.concatenate([alloc, gains.as_vector()])
        guess = np.zeros(self.n)
        guess[8:12] = varpi_trim
        xi = np.asarray(self.root(guess, p)).ravel()
        if not np.all(np.isfinite(xi)) or np.abs(np.asarray(self.f(xi, p))).max() > 1e-6:
            return None
        lam = np.linalg.eigvals(np.asarray(self.jac(xi, p)))
        if not self.discrete:
            return float(-lam.real.max())
        rho = float(np.abs(lam).max())
        return float(-np.log(rho) / self.period) if rho > 0 else float("inf")


def _theta_to_law(name: str, theta: np.ndarray) -> tuple[ControlLaw, Gains]:
    gains, ki = default_gains(name, float(theta[0]), float(theta[1]))
    if name == "integral":
        return ControlLaw("integral", ki=ki), gains
    return ControlLaw("indi", cutoff=float(theta[2])), gains


def decay_rates(
    gait: Sequence[float],
    law: ControlLaw,
    gains: Gains,
    variants: Sequence[ParameterErrors],
    spec: VehicleSpec = VehicleSpec(),
) -> list[float | None]:
    """The decay rate (1/s) of each variant's linearised closed loop; None where no trim."""
    g = as_gait(gait)
    lin = _Linearisation(_linear_simulator(spec, law), SimulationConfig())
    return _rates(lin, g, law, gains, variants, spec)


def _linear_simulator(spec: VehicleSpec, law: ControlLaw) -> Simulator:
    """The simulator whose loop is linearised: the spec without measurement noise."""
    if spec.timing.noise:
        spec = replace(spec, timing=replace(spec.timing, noise=0.0))
    return Simulator(spec, law=law)


def _rates(lin, g, law, gains, variants, spec, trims=None) -> list[float | None]:
    """Decay rate of the linearised loop on each variant (None: no level hover trim there).

    ``trims``: :func:`_variant_trims` of these variants, when the caller evaluates many gains
    on the same variants (the trims depend on neither the law nor its gains).
    """
    ctrl = _ctrl_alloc(g, spec)
    out: list[float | None] = []
    for errors, varpi in zip(variants, trims or _variant_trims(g, variants, spec), strict=True):
        if varpi is None:
            out.append(None)
            continue
        plant = replace(spec.plant, errors=errors)
        alloc = np.concatenate([ctrl, plant_parameters(spec.vehicle, plant, [g])[:, 0], law.params()])
        out.append(lin.decay(alloc, gains, varpi))
    return out


def _variant_trims(g, variants, spec) -> list[np.ndarray | None]:
    """The level hover trim's propeller speeds on each variant (None: singular or infeasible)."""
    from tiltcas.conditions.trim import hover_trim

    out: list[np.ndarray | None] = []
    for errors in variants:
        try:
            trim = hover_trim(g, (0.0, 0.0), perturbed_vehicle(spec.vehicle, errors))
        except (SingularGaitError, ParameterError):
            out.append(None)
            continue
        out.append(np.asarray(trim.varpi) if trim.feasible else None)
    return out


def _ctrl_alloc(g, spec: VehicleSpec) -> np.ndarray:
    from tiltcas.model.dynamics import build_model

    m = build_model(spec.vehicle)
    return np.concatenate([np.asarray(m.F(g).nz[:]).ravel(), np.asarray(m.tau(g).nz[:]).ravel()])


def _flown(g, law, gains, variants, spec, criteria, start, config) -> dict:
    from collections import Counter

    stable, causes = 0, Counter()
    for errors in variants:
        s = replace(spec, plant=replace(spec.plant, errors=errors))
        sim = Simulator(s, criteria=criteria, law=law)
        try:
            x0 = initial_state(start, g, spec.vehicle)
        except ParameterError:
            causes["start_failed"] += 1
            continue
        r = sim.run(g, gains, x0, config)
        stable += bool(r.stable)
        if not r.stable:
            causes[r.verdict.cause] += 1
    return {"flown_stable": stable / len(variants), "flown_causes": dict(sorted(causes.items()))}


def tune(
    gait: Sequence[float],
    law: str,
    spread: Spread,
    n: int = 16,
    seed: int = 0,
    spec: VehicleSpec = VehicleSpec(),
    criteria: StabilityCriteria = StabilityCriteria(),
    start: str = "trim",
    config: SimulationConfig = SimulationConfig(),
    pole_box: tuple[float, float] = POLE_BOX,
    cutoff_box: tuple[float, float] = CUTOFF_BOX,
    max_evaluations: int = 120,
) -> TuneResult:
    """Choose the gains of ``law`` that maximise the worst-case decay rate over N variants.

    Parameters
    ----------
    gait : sequence of 4 float
    law : str
        ``"integral"`` or ``"indi"``.
    spread : Spread
        Relative spread of the plant parameters (as the robust atlas's ``--spread``).
    n, seed : int
        Number of variants and their seed (:func:`tiltcas.sweep.robust.draw_variants`).
    spec : VehicleSpec
        The vehicle (its plant's own errors are the variants' centre). With a sampled
        controller the criterion is the control-period map's (delay line included,
        noise left out of the linearisation, kept in the flown check).
    criteria, start, config
        The flown check before and after (the unchanged stability criterion).
    pole_box, cutoff_box : (float, float)
        The boxes of the poles (rad/s) and of the INDI cut-off (Hz).
    max_evaluations : int
        Bound of the Nelder-Mead search.

    Returns
    -------
    TuneResult
    """
    from scipy.optimize import minimize

    t0 = time.perf_counter()
    g = as_gait(gait)
    if law not in ("integral", "indi"):
        raise ParameterError("law", law, "'integral' or 'indi' (the paper law has fixed gains)")
    for name, box in (("pole_box", pole_box), ("cutoff_box", cutoff_box)):
        lo, hi = (float(v) for v in box)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
            raise ParameterError(name, list(box), "0 < lower < upper, finite")
    variants = draw_variants(spread, n, seed, spec.plant.errors)
    for i, e in enumerate(variants):
        try:
            perturbed_vehicle(spec.vehicle, e)
        except ParameterError as exc:
            raise ParameterError(
                "spread", dict(spread.values), f"variants that can exist (variant {i}: {exc})"
            ) from None
    base_law = ControlLaw(law)
    if law == "indi":
        base_law.check_rate(spec.timing.rate)
        if spec.timing.discrete:  # the filter must stay below half the control rate
            cutoff_box = (cutoff_box[0], min(cutoff_box[1], 0.45 * float(spec.timing.rate)))
    lin = _Linearisation(_linear_simulator(spec, base_law), config)
    theta0 = np.array([1.0, 1.0] + ([base_law.cutoff] if law == "indi" else []))
    lo = np.array([pole_box[0], pole_box[0]] + ([cutoff_box[0]] if law == "indi" else []))
    hi = np.array([pole_box[1], pole_box[1]] + ([cutoff_box[1]] if law == "indi" else []))
    evaluations = 0

    trims = _variant_trims(g, variants, spec)  # once: every evaluation flies the same variants

    def worst(theta: np.ndarray) -> tuple[float, list]:
        lw, gains = _theta_to_law(law, theta)
        rates = _rates(lin, g, lw, gains, variants, spec, trims)
        judged = [r for r in rates if r is not None]
        return (min(judged) if judged else float("nan")), rates

    def objective(u: np.ndarray) -> float:
        nonlocal evaluations
        evaluations += 1
        theta = np.clip(np.exp(u), lo, hi)
        w, _ = worst(theta)
        return -w if np.isfinite(w) else 1e6

    w0, rates0 = worst(theta0)
    if not np.isfinite(w0):
        raise ParameterError("gait", list(g), "a gait with a level hover trim on some variant")
    u0 = np.log(theta0)
    # The first simplex spans a factor 2 in each parameter: scipy's default (5 % of each
    # entry, 0.00025 for a zero entry, i.e. log 1) starts so small that it stops at once.
    simplex = np.vstack([u0, u0 + np.log(2.0) * np.eye(len(u0))])
    res = minimize(
        objective,
        u0,
        method="Nelder-Mead",
        bounds=list(zip(np.log(lo), np.log(hi), strict=True)),
        options={"maxfev": int(max_evaluations), "xatol": 1e-3, "fatol": 1e-4, "initial_simplex": simplex},
    )
    theta = np.clip(np.exp(res.x), lo, hi)
    w1, rates1 = worst(theta)
    if w1 < w0:  # never worse than the start
        theta, w1, rates1 = theta0, w0, rates0
    law0, gains0 = _theta_to_law(law, theta0)
    law1, gains1 = _theta_to_law(law, theta)
    names = ["pole", "pole_z"] + (["cutoff_hz"] if law == "indi" else [])
    at_bound = [
        nm for nm, v, a, b in zip(names, theta, lo, hi, strict=True) if v <= a * 1.001 or v >= b * 0.999
    ]
    params = {nm: float(v) for nm, v in zip(names, theta, strict=True)}
    params["at_bound"] = at_bound
    params["boxes"] = {"pole": list(pole_box), **({"cutoff_hz": list(cutoff_box)} if law == "indi" else {})}
    before = {
        "worst_decay": w0,
        "decay": rates0,
        **_flown(g, law0, gains0, variants, spec, criteria, start, config),
    }
    after = {
        "worst_decay": w1,
        "decay": rates1,
        **_flown(g, law1, gains1, variants, spec, criteria, start, config),
    }
    return TuneResult(
        gait=g,
        law=law1,
        gains=gains1,
        params=params,
        before=before,
        after=after,
        variants=[dict(e.values) for e in variants],
        evaluations=evaluations,
        seconds=time.perf_counter() - t0,
    )

"""The robust gait atlas: each grid gait flown on N seeded plant variants.

A variant is the plant of the sweep's configuration with its parameter errors drawn
quasi-randomly (scrambled Halton sequence of :mod:`scipy.stats.qmc`, seeded) within a
:class:`~tiltcas.flight.vehicles.Spread`: key k gets the relative error uniform in
[-rel_k, rel_k] (added to the configuration's own error of k). Each variant is an
ordinary sweep configuration, so its flights go through any executor and the results
store under their own key: a robust atlas is resumable and gives identical results for
the same seed, serial or parallel. Per gait, the atlas keeps the fraction of variants
that is stable and the most frequent failure cause.

Given the ``nominal`` configuration (the one the variants are drawn around: its own
parameter errors, without the spread's), the atlas also flies it and judges each gait
as the robust-control target does: of the gaits stable on the nominal vehicle
(``ideal_stable``), those whose level hover trim every variant can hold (``judged``,
:func:`trim_on_every_variant`), and of those, the ones stable on every variant
(``robust_judged``). Gaits with no level hover trim at all on the nominal plant (singular,
or a reversed or stopped propeller) are counted apart (``no_trim``).

Every variant is validated (e.g. the perturbed inertia must satisfy the triangle
inequality) before the first flight.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from tiltcas.conditions.families import Case
from tiltcas.errors import ParameterError
from tiltcas.flight.stability import CAUSES
from tiltcas.flight.vehicles import ParameterErrors, Spread, perturbed_vehicle
from tiltcas.sweep.atlas import atlas, atlas_points
from tiltcas.sweep.explore import Evaluate, Outcome, SweepConfig

__all__ = [
    "MAX_VARIANTS",
    "draw_variants",
    "variant_configs",
    "trim_feasible_on",
    "trim_on_every_variant",
    "RobustCase",
    "judged_counts",
    "robust_atlas",
]

#: Largest number of plant variants of a robust atlas.
MAX_VARIANTS = 4096


def draw_variants(
    spread: Spread, n: int, seed: int = 0, base: ParameterErrors | None = None
) -> list[ParameterErrors]:
    """N parameter-error sets, quasi-random within the spread (scrambled Halton, seeded).

    Parameters
    ----------
    spread : Spread
        Keys and their relative half-widths.
    n : int
        Number of variants (>= 1).
    seed : int
        Seed of the scrambling: same seed, same variants.
    base : ParameterErrors, optional
        Errors every variant starts from (the configuration's own).

    Returns
    -------
    list of ParameterErrors
    """
    from scipy.stats import qmc

    if isinstance(n, bool) or int(n) != n or not 1 <= n <= MAX_VARIANTS:
        raise ParameterError("robust", n, f"a number of variants in [1, {MAX_VARIANTS}]")
    if not spread.values:
        raise ParameterError("spread", (), "at least one KEY=REL for --robust")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ParameterError("robust_seed", seed, "an integer >= 0")
    keys = spread.keys
    half = np.array([r for _, r in spread.values])
    u = qmc.Halton(len(keys), scramble=True, seed=int(seed)).random(int(n))
    rel = (2.0 * u - 1.0) * half
    start = dict((base or ParameterErrors()).values)
    out = []
    for row in rel:
        e = dict(start)
        for k, r in zip(keys, row, strict=True):
            e[k] = e.get(k, 0.0) + float(r)
        out.append(ParameterErrors(tuple(e.items())))
    return out


def variant_configs(base: SweepConfig, spread: Spread, n: int, seed: int = 0) -> list[SweepConfig]:
    """The sweep configuration of each variant, every one validated before any flight.

    Raises
    ------
    ParameterError
        If a variant's plant cannot exist (its message names the variant).
    """
    configs = []
    for i, errors in enumerate(draw_variants(spread, n, seed, base.plant.errors)):
        try:
            perturbed_vehicle(base.vehicle, errors)
        except ParameterError as exc:
            raise ParameterError(
                "spread", dict(spread.values), f"variants that can exist (variant {i}: {exc})"
            ) from None
        configs.append(base.with_spec(plant=replace(base.plant, errors=errors)))
    return configs


def trim_feasible_on(gaits: object, config: SweepConfig, limits: bool = True) -> np.ndarray:
    """(P,) bool: whether the plant of ``config`` has a feasible level hover trim at each gait.

    The plant's parameters (:func:`~tiltcas.flight.vehicles.perturbed_vehicle` of the
    configuration's vehicle and errors), zero attitude, the required propeller sign pattern,
    and (``limits``) every |varpi_i| strictly inside the motor speed limits where the plant
    has them (:func:`tiltcas.conditions.trim.hover_trim_feasible`). A singular trim is not
    feasible.
    """
    from tiltcas.conditions.trim import hover_trim_feasible

    vehicle = perturbed_vehicle(config.vehicle, config.plant.errors)
    speed = config.plant.limits.speed if limits else None
    return hover_trim_feasible(gaits, (0.0, 0.0), vehicle, speed)


def _trim_every(gaits: np.ndarray, configs: Sequence[SweepConfig]) -> np.ndarray:
    out = np.ones(len(gaits), dtype=bool)
    for config in configs:
        if not out.any():
            break
        out[out] = trim_feasible_on(gaits[out], config)
    return out


def _grid_gaits(case: Case, points: np.ndarray) -> np.ndarray:
    return np.array([case.gait(a2, a4) for a2, a4 in points], dtype=float).reshape(-1, 4)


def trim_on_every_variant(case: Case, points: np.ndarray, configs: Sequence[SweepConfig]) -> np.ndarray:
    """Whether each grid gait has a feasible level hover trim on every variant (P,).

    Feasible: the required propeller sign pattern, and inside the motor speed limits where
    the variant has them (:func:`trim_feasible_on`). A vehicle whose hover needs a reversed
    (or stopped) propeller cannot be held level by any gait law: such a gait is counted
    apart, not judged. No variants: every gait.

    Parameters
    ----------
    case : Case
    points : array (P, 2)
        (alpha2, alpha4), rad.
    configs : sequence of SweepConfig
        The variants.
    """
    return _trim_every(_grid_gaits(case, np.asarray(points, dtype=float).reshape(-1, 2)), configs)


def _top_cause(outcomes: Sequence[Outcome]) -> str | None:
    causes = Counter(o.cause for o in outcomes if not o.stable)
    if not causes:
        return None
    order = {c: i for i, c in enumerate(CAUSES)}
    return min(causes, key=lambda c: (-causes[c], order.get(str(c), len(order)), str(c)))


@dataclass(frozen=True)
class RobustCase:
    """The robust atlas of one case.

    Attributes
    ----------
    case : Case
    points : ndarray (P, 2)
        (alpha2, alpha4) of the grid, rad.
    fraction : ndarray (P,)
        Fraction of the variants that is stable at each point.
    top_cause : tuple of (str or None)
        Most frequent failure cause at each point (ties: the first in
        :data:`tiltcas.flight.stability.CAUSES`), None where every variant is stable.
    n_variants : int
    resolution : float
    trim_every : ndarray (P,) of bool
        A feasible level hover trim on every variant (:func:`trim_on_every_variant`).
    nominal_stable : ndarray (P,) of bool or None
        Stable on the nominal configuration (None: not flown).
    nominal_trim : ndarray (P,) of bool or None
        A level hover trim with the required signs on the nominal plant, motor speed limits
        not applied (None: no nominal given); ``no_trim`` counts where it is False.
    """

    case: Case
    points: np.ndarray
    fraction: np.ndarray
    top_cause: tuple[str | None, ...]
    n_variants: int
    resolution: float
    trim_every: np.ndarray | None = None
    nominal_stable: np.ndarray | None = None
    nominal_trim: np.ndarray | None = None

    @property
    def judged(self) -> np.ndarray | None:
        """(P,) bool: stable on the nominal configuration and a trim on every variant."""
        if self.nominal_stable is None or self.trim_every is None:
            return None
        return self.nominal_stable & self.trim_every

    def counts(self) -> dict:
        """``ideal_stable``, ``judged``, ``robust_judged``, ``fraction_judged``, ``no_trim``, ``n_grid``.

        ``fraction_judged`` = robust_judged / judged (None if no gait is judged); every
        count None where the nominal configuration was not flown.
        """
        judged = self.judged
        if judged is None or self.nominal_trim is None:
            return _counts(len(self.points), None, None, None, None)
        return _counts(
            len(self.points),
            int(np.sum(self.nominal_stable)),
            int(np.sum(judged)),
            int(np.sum(judged & (self.fraction == 1.0))),
            int(np.sum(~self.nominal_trim)),
        )

    def to_dict(self) -> dict:
        """JSON-ready summary: the counts of :meth:`counts` and the points.

        Per point: alpha2, alpha4, fraction, top_cause, nominal_stable,
        trim_on_every_variant, nominal_trim (None where not computed).
        """

        def flag(a: np.ndarray | None, i: int) -> bool | None:
            return None if a is None else bool(a[i])

        return {
            "family": self.case.family,
            "alpha1": self.case.alpha1,
            "alpha3": self.case.alpha3,
            "label": self.case.label,
            "n_variants": self.n_variants,
            "n_grid": len(self.points),
            "n_all_stable": int(np.sum(self.fraction == 1.0)),
            "mean_fraction": float(self.fraction.mean()),
            **{k: v for k, v in self.counts().items() if k != "n_grid"},
            "points": [
                {
                    "alpha2": float(a2),
                    "alpha4": float(a4),
                    "fraction": float(f),
                    "top_cause": c,
                    "nominal_stable": flag(self.nominal_stable, i),
                    "trim_on_every_variant": flag(self.trim_every, i),
                    "nominal_trim": flag(self.nominal_trim, i),
                }
                for i, ((a2, a4), f, c) in enumerate(
                    zip(self.points, self.fraction, self.top_cause, strict=True)
                )
            ],
        }


def _counts(
    n_grid: int, ideal: int | None, judged: int | None, robust: int | None, no_trim: int | None
) -> dict:
    return {
        "n_grid": n_grid,
        "ideal_stable": ideal,
        "judged": judged,
        "robust_judged": robust,
        "fraction_judged": None if not judged else robust / judged,
        "no_trim": no_trim,
    }


def judged_counts(cases: Sequence[RobustCase]) -> dict:
    """The counts of :meth:`RobustCase.counts` summed over cases (fraction_judged of the sums)."""
    per = [c.counts() for c in cases]
    n_grid = sum(p["n_grid"] for p in per)
    if not per or any(p["ideal_stable"] is None for p in per):
        return _counts(n_grid, None, None, None, None)
    total = {k: sum(p[k] for p in per) for k in ("ideal_stable", "judged", "robust_judged", "no_trim")}
    return _counts(n_grid, total["ideal_stable"], total["judged"], total["robust_judged"], total["no_trim"])


def robust_atlas(
    cases: Sequence[Case],
    evaluate_for: Callable[[SweepConfig], Evaluate],
    configs: Sequence[SweepConfig],
    resolution: float = 0.05,
    margin: float = 0.1,
    nominal: SweepConfig | None = None,
) -> list[RobustCase]:
    """Fly every grid gait of every case on every variant and summarise per gait.

    Parameters
    ----------
    cases : sequence of Case
    evaluate_for : callable
        ``evaluate_for(config)`` returns the ``evaluate`` of that configuration (e.g. a
        :class:`tiltcas.sweep.executors.Runner`); it is called once for ``nominal`` (if
        given) and then once per variant, in order.
    configs : sequence of SweepConfig
        The variants (:func:`variant_configs`).
    resolution, margin : float
        See :func:`tiltcas.sweep.atlas.atlas_points`.
    nominal : SweepConfig, optional
        The configuration the variants are drawn around (``base`` of
        :func:`variant_configs`): flown first, giving each gait's ``nominal_stable``, and its
        plant's trim gives ``nominal_trim``. None: neither (the counts are None).

    Returns
    -------
    list of RobustCase

    Raises
    ------
    FlightError
        If a flight of a variant raised instead of giving a verdict (the variants after
        it are not flown; the verdicts before it are stored by their runners).
    """
    if not configs:
        raise ParameterError("robust", 0, "at least one variant")
    pts = atlas_points(resolution, margin)
    nom = None if nominal is None else atlas(cases, evaluate_for(nominal), resolution, margin)
    per_variant = [atlas(cases, evaluate_for(c), resolution, margin) for c in configs]
    # The trims of every case at once: one trim matrix function per plant.
    gaits = np.concatenate([_grid_gaits(case, pts) for case in cases]) if cases else np.zeros((0, 4))
    every = _trim_every(gaits, configs)
    # "No level hover trim at all": the sign pattern on the nominal plant, not its speed limits.
    nom_trim = None if nominal is None else trim_feasible_on(gaits, nominal, limits=False)
    n = len(pts)
    out = []
    for j, case in enumerate(cases):
        outs = [v[j].outcomes for v in per_variant]  # variants x points
        stable = np.array([[o.stable for o in row] for row in outs], dtype=float)
        tops = tuple(_top_cause([row[i] for row in outs]) for i in range(len(pts)))
        out.append(
            RobustCase(
                case,
                pts,
                stable.mean(axis=0),
                tops,
                len(configs),
                float(resolution),
                every[j * n : (j + 1) * n].copy(),
                None if nom is None else np.array([o.stable for o in nom[j].outcomes], dtype=bool),
                None if nom_trim is None else nom_trim[j * n : (j + 1) * n].copy(),
            )
        )
    return out

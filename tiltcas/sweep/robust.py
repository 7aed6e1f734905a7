"""The robust gait atlas: each grid gait flown on N seeded plant variants.

A variant is the plant of the sweep's configuration with its parameter errors drawn
quasi-randomly (scrambled Halton sequence of :mod:`scipy.stats.qmc`, seeded) within a
:class:`~tiltcas.flight.vehicles.Spread`: key k gets the relative error uniform in
[-rel_k, rel_k] (added to the configuration's own error of k). Each variant is an
ordinary sweep configuration, so its flights go through any executor and the results
store under their own key: a robust atlas is resumable and gives identical results for
the same seed, serial or parallel. Per gait, the atlas keeps the fraction of variants
that is stable and the most frequent failure cause.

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

__all__ = ["MAX_VARIANTS", "draw_variants", "variant_configs", "RobustCase", "robust_atlas"]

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
    """

    case: Case
    points: np.ndarray
    fraction: np.ndarray
    top_cause: tuple[str | None, ...]
    n_variants: int
    resolution: float

    def to_dict(self) -> dict:
        """JSON-ready summary (per point: alpha2, alpha4, fraction, top cause)."""
        return {
            "family": self.case.family,
            "alpha1": self.case.alpha1,
            "alpha3": self.case.alpha3,
            "label": self.case.label,
            "n_variants": self.n_variants,
            "n_grid": len(self.points),
            "n_all_stable": int(np.sum(self.fraction == 1.0)),
            "mean_fraction": float(self.fraction.mean()),
            "points": [
                {"alpha2": float(a2), "alpha4": float(a4), "fraction": float(f), "top_cause": c}
                for (a2, a4), f, c in zip(self.points, self.fraction, self.top_cause, strict=True)
            ],
        }


def robust_atlas(
    cases: Sequence[Case],
    evaluate_for: Callable[[SweepConfig], Evaluate],
    configs: Sequence[SweepConfig],
    resolution: float = 0.05,
    margin: float = 0.1,
) -> list[RobustCase]:
    """Fly every grid gait of every case on every variant and summarise per gait.

    Parameters
    ----------
    cases : sequence of Case
    evaluate_for : callable
        ``evaluate_for(config)`` returns the ``evaluate`` of that configuration (e.g. a
        :class:`tiltcas.sweep.executors.Runner`); it is called once per variant, in order.
    configs : sequence of SweepConfig
        The variants (:func:`variant_configs`).
    resolution, margin : float
        See :func:`tiltcas.sweep.atlas.atlas_points`.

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
    per_variant = [atlas(cases, evaluate_for(c), resolution, margin) for c in configs]
    out = []
    for j, case in enumerate(cases):
        outs = [v[j].outcomes for v in per_variant]  # variants x points
        stable = np.array([[o.stable for o in row] for row in outs], dtype=float)
        tops = tuple(_top_cause([row[i] for row in outs]) for i in range(len(pts)))
        out.append(RobustCase(case, pts, stable.mean(axis=0), tops, len(configs), float(resolution)))
    return out

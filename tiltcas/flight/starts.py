"""Initial conditions of a flight: the start of Section 5.3, or the hover trim of the gait."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import plant_state
from tiltcas.model.params import PAPER_INITIAL_SPEED, REQUIRED_SIGNS, Vehicle

__all__ = ["START_KINDS", "initial_state", "initial_states", "paper_initial_state"]


def paper_initial_state(speed: float = PAPER_INITIAL_SPEED) -> np.ndarray:
    """Initial plant state of Section 5.3.

    Zero attitude, body rates, position and velocity; |varpi_i| = ``speed`` with
    varpi_1,3 < 0 and varpi_2,4 > 0.

    Parameters
    ----------
    speed : float
        Magnitude of each propeller speed, rad/s.

    Returns
    -------
    numpy.ndarray
        The 22-entry plant state.
    """
    return np.array(plant_state(tuple(s * speed for s in REQUIRED_SIGNS)))


#: Names of the initial conditions :func:`initial_state` knows.
START_KINDS: tuple[str, ...] = ("paper", "trim")


def initial_state(kind: str, gait: Sequence[float], vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """Initial plant state by name.

    Parameters
    ----------
    kind : str
        ``"paper"``: Section 5.3 (zero attitude, rates, position, velocity;
        |varpi| = 300 rad/s with the required signs). ``"trim"``: the same with the
        propeller speeds of the level hover trim of the gait (:func:`tiltcas.conditions.trim.trim_state`;
        refused with a clear error where the trim needs a reversed propeller).
    gait : sequence of 4 float
        The gait (used by starts that depend on it).
    vehicle : Vehicle
        Physical parameters.

    Returns
    -------
    numpy.ndarray
        22-entry plant state.

    Raises
    ------
    ParameterError
        If ``kind`` is unknown.
    """
    if kind == "paper":
        return paper_initial_state()
    if kind == "trim":  # level hover trim of the gait (tiltcas.conditions.trim), zero rates
        from tiltcas.conditions.trim import trim_state

        return trim_state(gait, vehicle)
    raise ParameterError("start", kind, "one of " + ", ".join(START_KINDS))


def initial_states(
    kind: str, gaits: Sequence[Sequence[float]], vehicle: Vehicle = Vehicle()
) -> list[np.ndarray | Exception]:
    """:func:`initial_state` of many gaits at once: a state, or the error it would raise, per gait.

    The trim start solves every gait's trim in one batch (:func:`tiltcas.conditions.trim.hover_trims`:
    the same trim matrices, singularity test and LAPACK solve as :func:`~tiltcas.conditions.trim.hover_trim`,
    so the same bits; tests/test_trim.py compares them): 3000 random gaits took 54 ms of CPU
    against 1.04 s one :func:`initial_state` at a time on this 2-core AMD EPYC
    (``benchmarks/bench_starts.py``).
    A gait whose trim breaks the sign pattern gets :func:`~tiltcas.conditions.trim.trim_state`'s
    error from the batch's numbers; a singular one goes through :func:`initial_state` itself;
    either way the error is the one a single start raises, word for word.

    Parameters
    ----------
    kind : str
        A start of :data:`START_KINDS`.
    gaits : sequence of gaits
        Tilt angles (alpha1..alpha4), rad, finite.
    vehicle : Vehicle
        Physical parameters.

    Returns
    -------
    list
        Per gait, in order: its 22-entry plant state (a new array), or the exception
        (:class:`~tiltcas.errors.ParameterError`, :class:`~tiltcas.errors.SingularGaitError`)
        :func:`initial_state` raises for it.

    Raises
    ------
    ParameterError
        If ``kind`` is unknown, or a gait is not 4 finite angles.
    """
    if kind == "paper":
        return [paper_initial_state() for _ in gaits]
    if kind != "trim":
        raise ParameterError("start", kind, "one of " + ", ".join(START_KINDS))
    from tiltcas.conditions.trim import hover_trims, infeasible_trim_error
    from tiltcas.model.params import as_gait

    gaits = [as_gait(g, f"gaits[{i}]") for i, g in enumerate(gaits)]
    if not gaits:
        return []
    batch = hover_trims(np.asarray(gaits, dtype=float), (0.0, 0.0), vehicle)
    out: list[np.ndarray | Exception] = []
    for gait, varpi, margin, ok, sing in zip(
        gaits, batch.varpi, batch.margin, batch.feasible, batch.singular, strict=True
    ):
        if ok:
            out.append(np.array(plant_state(tuple(varpi))))
        elif not sing:  # a trim that breaks the sign pattern: trim_state's error
            out.append(infeasible_trim_error(gait, varpi, float(margin)))
        else:
            try:  # singular: the single start's own error (its Hadamard ratio, in words)
                out.append(initial_state(kind, gait, vehicle))
            except Exception as exc:  # noqa: BLE001 - handed back, as the caller's verdict or error
                out.append(exc)
    return out

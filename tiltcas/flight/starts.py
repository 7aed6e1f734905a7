"""Initial conditions of a flight: the start of Section 5.3, or the hover trim of the gait."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.dynamics import plant_state
from tiltcas.model.params import PAPER_INITIAL_SPEED, REQUIRED_SIGNS, Vehicle

__all__ = ["START_KINDS", "initial_state", "paper_initial_state"]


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

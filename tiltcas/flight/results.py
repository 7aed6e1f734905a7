"""The typed result of one closed-loop flight (:class:`FlightResult`)."""

from __future__ import annotations

import marshal
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tiltcas.flight.stability import Verdict
from tiltcas.model.gains import LoopAnalysis
from tiltcas.model.laws import ControlLaw, analyse_law
from tiltcas.model.params import Gains, SimulationConfig, StabilityCriteria
from tiltcas.text import unsigned_zero

__all__ = ["FlightResult", "FlightSummary", "copy_blocks", "block_copier"]


def copy_blocks(x: object) -> object:
    """A deep copy of nested dicts, lists and tuples of immutable leaves (numbers, strings, None).

    What ``copy.deepcopy`` gives for the JSON-like ``plant``/``design`` blocks of a result,
    at a tenth of its cost (no memo: these trees share no nodes). A simulator builds its
    blocks once and gives each result its own copy.
    """
    if isinstance(x, dict):
        return {k: copy_blocks(v) for k, v in x.items()}
    if isinstance(x, list):
        return [copy_blocks(v) for v in x]
    if isinstance(x, tuple):
        return tuple(copy_blocks(v) for v in x)
    return x


def block_copier(blocks: object) -> Callable[[], object]:
    """A function giving a new deep copy of ``blocks`` at each call (:func:`copy_blocks`'s result).

    When every node is a plain ``dict``, ``list``, ``tuple``, ``str``, ``int``, ``float``,
    ``bool`` or None, the copy is unmarshalled from bytes made once (``marshal`` keeps each
    type, the order of keys and every float's bits), a third of :func:`copy_blocks`' cost;
    any other leaf (a NumPy scalar, say) falls back to :func:`copy_blocks`.
    """
    try:
        blob = marshal.dumps(blocks)
    except ValueError:  # an object marshal does not know (it refuses subclasses too)
        return lambda: copy_blocks(blocks)
    if marshal.loads(blob) != blocks:  # pragma: no cover - marshal round-trips these types
        return lambda: copy_blocks(blocks)
    return lambda: marshal.loads(blob)


@dataclass(frozen=True)
class FlightSummary:
    """The verdict and running summaries of one flight, without its series.

    What :meth:`tiltcas.flight.simulator.Simulator.verdicts` returns: the fields of a
    :class:`FlightResult` that a sweep keeps, with the same values (the same flight).

    Attributes
    ----------
    gait : tuple of 4 float
        Tilt angles, rad.
    verdict : Verdict
    max_abs_attitude : ndarray (3,)
        Largest |phi|, |theta|, |psi| up to the first event, rad.
    min_abs_varpi : ndarray (4,)
        Smallest |varpi_i| up to the first event, rad/s.
    sign_change : bool
        Whether a propeller speed left its required sign.
    bound_time : dict or None
        Seconds each motor bound was active (a plant with motor limits), else None.
    """

    gait: tuple[float, float, float, float]
    verdict: Verdict
    max_abs_attitude: np.ndarray
    min_abs_varpi: np.ndarray
    sign_change: bool
    bound_time: dict | None = None


@dataclass(frozen=True)
class FlightResult:
    """Time series and verdict of one closed-loop flight.

    The series stop at the sample of the first stability event (included).

    Attributes
    ----------
    gait : tuple of 4 float
        Tilt angles, rad.
    t : ndarray (N,)
        Sample times, s.
    x : ndarray (N, 22)
        Plant states (layout of :data:`tiltcas.model.dynamics.PLANT_STATES`).
    attitude : ndarray (N, 3)
        (phi, theta, psi) extracted from W_R, rad.
    z : ndarray (N,)
        Altitude Z, m.
    varpi : ndarray (N, 4)
        Propeller speeds, rad/s.
    u : ndarray (N, 4)
        Command U = d varpi / dt, rad/s^2.
    det_delta, cond_delta : ndarray (N,)
        Determinant and 1-norm condition number of Delta at the samples.
    reference : ndarray (N, 4)
        y_r at the samples.
    verdict : Verdict
        Outcome of the stability criterion (on every integration sample, even when
        the stored series is decimated).
    max_abs_attitude : ndarray (3,)
        Largest |phi|, |theta|, |psi| up to the event, rad.
    min_abs_varpi : ndarray (4,)
        Smallest |varpi_i| up to the event, rad/s.
    sign_change : bool
        Whether some varpi_i left the required sign pattern.
    gains : Gains
    config : SimulationConfig
    criteria : StabilityCriteria
    reference_name : str
    law : ControlLaw
        The gait law that flew (:mod:`tiltcas.model.laws`; default the paper's).
    vehicle_info : dict or None
        The ``plant`` and ``design`` blocks: what flew and what the law was designed on
        (:class:`tiltcas.flight.vehicles.PlantOptions`), with the seconds each motor bound was
        active (``plant.bound_time``, per bound and rotor; None without limits).
    """

    gait: tuple[float, float, float, float]
    t: np.ndarray
    x: np.ndarray
    attitude: np.ndarray
    z: np.ndarray
    varpi: np.ndarray
    u: np.ndarray
    det_delta: np.ndarray
    cond_delta: np.ndarray
    reference: np.ndarray
    verdict: Verdict
    max_abs_attitude: np.ndarray
    min_abs_varpi: np.ndarray
    sign_change: bool
    gains: Gains = field(default_factory=Gains)
    config: SimulationConfig = field(default_factory=SimulationConfig)
    criteria: StabilityCriteria = field(default_factory=StabilityCriteria)
    reference_name: str = "constant"
    vehicle_info: dict | None = None
    law: ControlLaw = field(default_factory=ControlLaw)

    @property
    def stable(self) -> bool:
        """Shortcut for ``verdict.stable``."""
        return self.verdict.stable

    def gain_analysis(self) -> dict[str, LoopAnalysis]:
        """Poles and verdict of each error loop for the gains (and the law) of this flight."""
        return analyse_law(self.law, self.gains)

    def to_dict(self) -> dict:
        """JSON-ready summary (the contract of ``tiltcas simulate --json``).

        Returns
        -------
        dict
            Keys ``gait``, ``verdict``, ``cause``, ``detail``, ``t_fail``, ``final``,
            ``max_abs_attitude``, ``min_abs_varpi``, ``sign_change``, ``gain_analysis``,
            ``integrator``, ``dt``, ``duration``, ``t_end``, ``min_abs_det_delta``,
            ``max_cond_delta``, and ``plant`` and ``design`` when the simulator recorded them.
        """
        final = {  # -0.0 (a level body's exact zero) would print as "-0" in text and JSON
            "phi": unsigned_zero(self.attitude[-1, 0]),
            "theta": unsigned_zero(self.attitude[-1, 1]),
            "psi": unsigned_zero(self.attitude[-1, 2]),
            "Z": unsigned_zero(self.z[-1]),
        }
        with np.errstate(invalid="ignore"):
            finite_det = np.abs(self.det_delta[np.isfinite(self.det_delta)])
            finite_cond = self.cond_delta[np.isfinite(self.cond_delta)]
        return {
            "gait": list(self.gait),
            "verdict": self.verdict.label,
            "cause": self.verdict.cause,
            "detail": self.verdict.detail,
            "t_fail": self.verdict.t_fail,
            "final": final,
            "max_abs_attitude": dict(
                zip(("phi", "theta", "psi"), map(float, self.max_abs_attitude), strict=True)
            ),
            "min_abs_varpi": [float(v) for v in self.min_abs_varpi],
            "sign_change": bool(self.sign_change),
            "gain_analysis": {k: a.to_dict() for k, a in self.gain_analysis().items()},
            "law": self.law.to_dict(),
            "integrator": self.config.integrator,
            "dt": self.config.dt,
            "duration": self.config.duration,
            "t_end": float(self.t[-1]),
            "min_abs_det_delta": float(finite_det.min()) if finite_det.size else None,
            "max_cond_delta": float(finite_cond.max()) if finite_cond.size else None,
            **(self.vehicle_info or {}),
        }

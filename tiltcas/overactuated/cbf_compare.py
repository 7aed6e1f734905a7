"""The Section 6.3 comparison with the ``cbf-qp`` allocation (``tiltcas compare --allocation cbf-qp``).

What the allocation options mean in the comparison of
:mod:`tiltcas.overactuated.compare`, which flies four-input gait-FL runs (``gait1``,
``gait2``) beside eight-input controllers:

* the gait-FL runs fly with the ``cbf-qp`` safety filter of :mod:`tiltcas.allocation.cbf_qp`
  and the given :class:`~tiltcas.allocation.cbf_qp.CbfLimits` (:class:`CbfComparison`), with
  RK4 only (the filter runs in the fixed-step loop): CVODES is refused by name;
* the eight-input QP allocation ``oafl_qp`` (Section 6.3's bounded allocation, OSQP, 1 ms
  sample) gets the same propeller-speed band s_i varpi_i in [varpi_min, varpi_max]
  through its :class:`~tiltcas.overactuated.config.AllocationLimits` (its tilt and rate
  limits stay the defaults; ``U_max`` and ``gamma`` have no counterpart there: its bound
  is on the speed one sample ahead, not a barrier);
* the eight-input controllers without a bounded allocation (the pseudo-inverse FLs
  ``oafl*`` and the NMPCs, whose bounds are their own) are refused by name: the
  options would not apply to them (:data:`CBF_CONTROLLERS` are the ones they do).

:func:`bound_activity` measures, the same way for every controller, how often a flight
sat at a speed bound.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from tiltcas.allocation.cbf_qp import CbfLimits
from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import VehicleSpec
from tiltcas.model.params import REQUIRED_SIGNS, Gains, SimulationConfig
from tiltcas.overactuated.compare import GAIT_DT, Comparison
from tiltcas.overactuated.config import AllocationLimits
from tiltcas.overactuated.controllers import controller as controller_entry
from tiltcas.overactuated.controllers import names
from tiltcas.overactuated.flight import OAFlight

__all__ = [
    "CBF_CONTROLLERS",
    "CbfComparison",
    "bound_activity",
    "check_cbf_plan",
    "oa_limits",
]

#: Controllers of ``compare`` to which the allocation options apply (default with cbf-qp):
#: those of the registry that take the ``cbf-qp`` option.
CBF_CONTROLLERS: tuple[str, ...] = names("compare", "cbf-qp")
#: Distance to a speed bound counted as "at the bound" by :func:`bound_activity`, rad/s.
AT_BOUND_TOL: float = 1.0


def oa_limits(limits: CbfLimits, base: AllocationLimits | None = None) -> AllocationLimits:
    """The eight-input allocation's bounds with the ``cbf-qp`` speed band.

    Parameters
    ----------
    limits : CbfLimits
    base : AllocationLimits, optional
        The other bounds (default :class:`AllocationLimits`).

    Returns
    -------
    AllocationLimits
        ``base`` with ``varpi_min``, ``varpi_max`` of ``limits``.
    """
    base = AllocationLimits() if base is None else base
    return replace(base, varpi_min=limits.varpi_min, varpi_max=limits.varpi_max)


def check_cbf_plan(controllers: Sequence[str], integrators: Sequence[str]) -> None:
    """Refuse, before any flight, a ``cbf-qp`` comparison the options do not apply to.

    Raises
    ------
    ParameterError
        Naming the first controller without a bounded allocation, or CVODES with a
        gait-FL run.
    """
    for c in controllers:
        if c not in CBF_CONTROLLERS:
            raise ParameterError(
                "controllers",
                c,
                "with --allocation cbf-qp one of " + ", ".join(CBF_CONTROLLERS) + f" ({c} has no bounded "
                "allocation the options apply to; see docs/allocation.md)",
            )
    if "cvodes" in integrators and any(controller_entry(c).family == "gait" for c in controllers):
        raise ParameterError(
            "integrators",
            "cvodes",
            "'rk4' with --allocation cbf-qp (the gait-FL safety filter runs in the fixed-step loop)",
        )


class CbfComparison(Comparison):
    """:class:`~tiltcas.overactuated.compare.Comparison` with the gait-FL runs under ``cbf-qp``.

    Parameters
    ----------
    limits : CbfLimits
        Bounds of the safety filter; their speed band is also given to ``oafl_qp``.
    **kwargs
        As :class:`Comparison` (``limits`` there is replaced by :func:`oa_limits`).

    Attributes
    ----------
    reports : dict
        The :class:`~tiltcas.allocation.flight.AllocationReport` of the last gait-FL flight
        of each ``(controller, start)``.
    """

    def __init__(self, limits: CbfLimits = CbfLimits(), **kwargs) -> None:
        if not isinstance(limits, CbfLimits):
            raise ParameterError("limits", limits, "a CbfLimits")
        kwargs["limits"] = oa_limits(limits, kwargs.get("limits"))
        super().__init__(**kwargs)
        self.cbf_limits = limits
        self.reports: dict[tuple[str, str], object] = {}

    def fly(
        self, controller: str, start: str, integrator: str, duration: float, x0: np.ndarray | None = None
    ) -> OAFlight:
        """One flight; ``gait1`` and ``gait2`` with the ``cbf-qp`` filter (RK4 only)."""
        from tiltcas.flight.stability import check_judgeable

        check_judgeable(self.criteria, duration)  # no verdict without a settling window
        entry = controller_entry(controller, "compare")
        if entry.family != "gait":
            return super().fly(controller, start, integrator, duration, x0)
        from tiltcas.allocation.flight import CbfSimulator
        from tiltcas.flight.simulator import Simulator

        x0 = self.start_state(controller, start) if x0 is None else np.asarray(x0, float)
        cs = self._get(
            "gait_cbf", lambda: CbfSimulator(Simulator(VehicleSpec(self.vehicle), None, self.criteria))
        )
        cfg = SimulationConfig(duration=duration, dt=GAIT_DT, integrator=integrator)
        flight = cs.run(entry.gait, self.cbf_limits, Gains(), x0, cfg)
        self.reports[(controller, start)] = flight.allocation
        return OAFlight.from_gait(controller, flight.result)


def bound_activity(flight: OAFlight, varpi_min: float, varpi_max: float, tol: float = AT_BOUND_TOL) -> dict:
    """How often a flight sat at a propeller-speed bound, measured on its samples.

    Parameters
    ----------
    flight : OAFlight
    varpi_min, varpi_max : float
        The band of s_i varpi_i, rad/s.
    tol : float
        A sample is at a bound when some s_i varpi_i is within ``tol`` rad/s of it (or beyond).

    Returns
    -------
    dict
        ``samples``, ``at_min``, ``at_max`` (samples at the lower / upper bound, any
        propeller), ``fraction`` (at either), ``min_s_varpi`` and ``max_s_varpi`` (rad/s).
    """
    w = np.asarray(flight.varpi, float) * np.asarray(REQUIRED_SIGNS)
    w = w[np.all(np.isfinite(w), axis=1)]
    n = len(w)
    lo = np.any(w <= varpi_min + tol, axis=1)
    hi = np.any(w >= varpi_max - tol, axis=1)
    return {
        "samples": int(n),
        "at_min": int(lo.sum()),
        "at_max": int(hi.sum()),
        "fraction": float(np.mean(lo | hi)) if n else float("nan"),
        "min_s_varpi": float(w.min()) if n else float("nan"),
        "max_s_varpi": float(w.max()) if n else float("nan"),
    }

"""The sampled gait laws (integral, INDI) handed to the C export.

:mod:`tiltcas.codegen` sits below :mod:`tiltcas.flight` (the compiled backend of the
simulator is generated there), so it cannot build the sampled law of
:class:`~tiltcas.flight.closed_loop.ExtendedLoop` itself. This module builds it, with
:meth:`~tiltcas.flight.closed_loop.ExtendedLoop.law_step_functions` (the expressions the
simulator's sampled controller flies), and hands the two Functions to
:func:`tiltcas.codegen.export.export_controller`. ``tiltcas codegen --law`` and the
RotorPy runner (:mod:`tiltcas.flight.rotorpy_flight`) export through here. See
``docs/codegen.md`` ("Other laws").
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca

from tiltcas.errors import ParameterError
from tiltcas.model.laws import ControlLaw
from tiltcas.model.params import Vehicle

__all__ = ["sampled_law_functions", "export_law_controller"]


def sampled_law_functions(law: ControlLaw, vehicle: Vehicle = Vehicle()) -> tuple[ca.Function, ca.Function]:
    """``(law_command, law_update)`` of a sampled law on the paper's design model.

    Parameters
    ----------
    law : ControlLaw
        ``integral`` or ``indi`` (its numbers, ki or the filter, stay run-time inputs).
    vehicle : Vehicle
        The nominal parameters the law is designed with.

    Returns
    -------
    (casadi.Function, casadi.Function)
        :meth:`tiltcas.flight.closed_loop.ExtendedLoop.law_step_functions` of that law.
    """
    from tiltcas.flight.closed_loop import ExtendedLoop
    from tiltcas.flight.vehicles import ControlTiming, PlantOptions
    from tiltcas.model.dynamics import build_model
    from tiltcas.model.feedback import build_feedback
    from tiltcas.model.reference import Reference

    if not isinstance(law, ControlLaw) or law.name == "paper":
        raise ParameterError("law", getattr(law, "name", law), "a ControlLaw 'integral' or 'indi'")
    loop = ExtendedLoop(
        vehicle,
        build_model(vehicle),
        build_feedback(vehicle),
        PlantOptions("rigid"),
        ControlTiming(),
        Reference.constant(),
        law,
    )
    return loop.law_step_functions()


def export_law_controller(
    out: Path | str, law: ControlLaw = ControlLaw(), vehicle: Vehicle = Vehicle(), gains=None, **kwargs
):
    """The C export of any law (the paper's unchanged; the others with their state).

    The paper's by :func:`tiltcas.codegen.export.export_controller`, the others by
    :func:`tiltcas.codegen.export.export_law`.

    ``kwargs`` are those of ``export_controller`` (``gait``, ``n_tests``, ``seed``,
    ``force``, ``measurement``, ``target``, ``precision``, ``build``; ``control_rate`` for
    the other laws). ``gains`` (other laws): the example's gains (default the law's).

    Returns
    -------
    tiltcas.codegen.export.ExportResult
    """
    from tiltcas.codegen.export import export_controller, export_law

    if not isinstance(law, ControlLaw):
        raise ParameterError("law", law, "a tiltcas.model.laws.ControlLaw")
    if law.name == "paper":
        return export_controller(out, vehicle, **kwargs)
    return export_law(out, law, sampled_law_functions(law, vehicle), vehicle, gains=gains, **kwargs)

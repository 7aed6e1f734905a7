"""Saturation-aware allocation of the gait FL command: the ``cbf-qp`` safety filter.

* :mod:`tiltcas.allocation.cbf_qp`: exact inversion or the QP filter, and its limits;
* :mod:`tiltcas.allocation.stages`, :mod:`tiltcas.allocation.enumeration`,
  :mod:`tiltcas.allocation.tiered`, :mod:`tiltcas.allocation.pdas`: the box QP's solvers;
* :mod:`tiltcas.allocation.flight`: closed-loop flights with the filter;
* :mod:`tiltcas.allocation.export`: the filter exported as C99.
"""

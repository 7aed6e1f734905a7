"""The eight-input over-actuated comparison of Section 6.3, and the controller registry.

* :mod:`~tiltcas.overactuated.controllers`: every controller by name (factory, description,
  where it flies, which options apply); ``compare``, ``track --compare`` and the stages
  find controllers there;
* :mod:`~tiltcas.overactuated.config`: parameters; :mod:`~tiltcas.overactuated.model`: the
  26-state model with w and alpha as states; :mod:`~tiltcas.overactuated.plant`: the same
  on a real vehicle;
* :mod:`~tiltcas.overactuated.fl` (feedback linearization, two output choices),
  :mod:`~tiltcas.overactuated.allocation` (minimum-norm, weighted and bounded QP
  allocation), :mod:`~tiltcas.overactuated.nmpc` and its real-time iterations
  (:mod:`~tiltcas.overactuated.nmpc_hpipm`, :mod:`~tiltcas.overactuated.nmpc_condensed`);
* :mod:`~tiltcas.overactuated.simulate` (closed loops), :mod:`~tiltcas.overactuated.metrics`,
  :mod:`~tiltcas.overactuated.sensitivity`, :mod:`~tiltcas.overactuated.plots`;
* the comparisons: :mod:`~tiltcas.overactuated.compare` (``tiltcas compare``),
  :mod:`~tiltcas.overactuated.vehicle_compare` (on a real vehicle),
  :mod:`~tiltcas.overactuated.cbf_compare` (with the cbf-qp filter),
  :mod:`~tiltcas.overactuated.track_compare` (``tiltcas track --compare``).
"""

"""The eight-input over-actuated comparison controllers of Section 6.3.

Modules: :mod:`~tiltcas.overactuated.config` (parameters), :mod:`~.model` (26-state
model with w and alpha as states), :mod:`~.fl` (feedback linearization, two output
choices), :mod:`~.allocation` (minimum-norm, weighted and bounded QP allocation),
:mod:`~.nmpc` (multiple-shooting NMPC), :mod:`~.simulate` (closed loops) and
:mod:`~.metrics` (the comparison table).
"""

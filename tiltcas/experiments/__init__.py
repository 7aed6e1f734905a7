"""Experiments that reproduce the paper's figures and claims.

Each module has ``run(out, quick=False, **kwargs) -> tiltcas.report.StageResult``;
``tiltcas reproduce`` calls them in the order of :data:`STAGES`. The scripts in the
repository's ``experiments/`` folder are thin command-line wrappers around them.
"""

#: Stage modules, in the order of the paper.
STAGES: tuple[str, ...] = (
    "derivation",
    "conditions",
    "flight_history",
    "admissible",
    "overactuated",
    "vehicle",  # the same claims on a real vehicle
    "allocation",  # the cbf-qp safety filter (not a claim of the paper)
    "dynamic_gaits",  # moving gaits against the eight-input controllers
    "robust_laws",  # the integral and INDI laws on an uncertain vehicle
    "identification",  # a vehicle recovered from its own flight log
)

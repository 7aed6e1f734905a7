"""Hardening, round 3 (issue 28, item 2): an error inside a flight is an error, not a verdict.

A flight that raises (a bug or the environment: ``TILTCAS_VECTORIZE=bogus``, an overflow,
out of memory) ends the sweep command with exit 1, its count and the first message on
stderr; no store (SQLite, nor the 4-D atlas' Parquet tiles) keeps it as a result; the
verdicts computed beside it are kept; and a rerun computes only what failed. Tiny
settings: one case, resolution 1.3, 1 s flights, the ``sx`` backend, the serial executor.
"""

from __future__ import annotations

from tiltcas.model.params import SimulationConfig, StabilityCriteria
from tiltcas.sweep.explore import SweepConfig, simulate_gaits

BAD = (0.0, 0.0, 0.0, 0.0)  # the gait whose flight raises
ONE_SECOND = SweepConfig(
    simulation=SimulationConfig(duration=1.0), criteria=StabilityCriteria(settle_window=1.0), backend="sx"
)


def test_an_omega_max_of_1e300_is_a_threshold_not_an_overflow():
    config = SweepConfig(
        simulation=SimulationConfig(duration=1.0),
        criteria=StabilityCriteria(settle_window=1.0, omega_max=1e300),
        backend="sx",
    )
    (out,) = simulate_gaits([BAD], config)
    assert out.cause != "simulation_error", out.detail
    (ref,) = simulate_gaits([BAD], ONE_SECOND)
    assert (out.stable, out.cause, out.t_fail) == (ref.stable, ref.cause, ref.t_fail)

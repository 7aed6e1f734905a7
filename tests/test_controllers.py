"""The controller registry (tiltcas.overactuated.controllers) and the one vehicle spec of the engines."""

from __future__ import annotations

import pytest

from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import ControlTiming, PlantOptions, VehicleSpec
from tiltcas.model.params import GAIT_1, GAIT_2, Vehicle
from tiltcas.overactuated.config import NMPC_SOLVERS, QP_SAMPLE_TIME
from tiltcas.overactuated.controllers import (
    COMMANDS,
    CONDENSED_MAX_HORIZON,
    CONTROLLERS,
    FACTORIES,
    FAMILIES,
    FASTEST_RTI,
    OPTIONS,
    BuildContext,
    controller,
    fastest_rti,
    names,
)

#: The names ``tiltcas compare --controllers`` and ``tiltcas track --compare`` accept: a
#: public contract (scripts use them), written out here rather than read from the registry.
COMPARE_NAMES = (
    "gait1",
    "gait2",
    "oafl",
    "oafl_attalt",
    "oafl_attalt_gait_gains",
    "oafl_qp",
    "nmpc",
    "nmpc_rti_osqp",
    "nmpc_sqp",
    "nmpc_ipopt",
    "nmpc_hpipm",
    "nmpc_condensed",
)
TRACK_NAMES = ("gait_position", "oafl", "oafl_qp", "nmpc")


def test_the_registry_names_the_public_controllers():
    assert names("compare") == COMPARE_NAMES
    assert names("track") == TRACK_NAMES
    assert set(CONTROLLERS) == set(COMPARE_NAMES) | set(TRACK_NAMES)
    assert names("compare", "cbf-qp") == ("gait1", "gait2", "oafl_qp")
    assert names("track", "timing") == ("gait_position",)  # the tracking loops of the others are continuous


def test_every_entry_is_consistent():
    for name, c in CONTROLLERS.items():
        assert c.name == name and c.description
        assert c.family in FAMILIES
        assert set(c.commands) <= set(COMMANDS) and c.commands
        for command in c.commands:
            assert command in FACTORIES[c.family], (name, command)
            assert set(c.options[command]) <= set(OPTIONS)
        assert (c.gait is not None) == (c.family == "gait")
        assert (c.solver is not None) == (c.family == "nmpc")
        if c.solver is not None:
            assert c.solver in (*NMPC_SOLVERS, FASTEST_RTI)
            assert c.nmpc_solver(10) in NMPC_SOLVERS
        assert c.eight_input == (c.family in ("fl", "qp", "nmpc"))
    assert controller("gait1").gait == GAIT_1 and controller("gait2").gait == GAIT_2
    assert {controller(n).solver for n in names("compare") if controller(n).family == "nmpc"} == {
        *NMPC_SOLVERS,
        FASTEST_RTI,
    }


def test_nmpc_is_the_fastest_rti_for_the_horizon_and_the_others_keep_their_solver():
    """``nmpc``: the condensed RTI up to the measured crossover, HPIPM beyond; the former
    ``nmpc`` (sqpmethod + OSQP RTI) is ``nmpc_rti_osqp``; no other name changes meaning."""
    from tiltcas.overactuated.controllers import _nmpc_config
    from tiltcas.overactuated.nmpc_condensed import CondensedRTI
    from tiltcas.overactuated.tracking import TrackingCondensedRTI
    from tiltcas.track.reference import hover

    assert 10 <= CONDENSED_MAX_HORIZON < 40  # benchmarks: 2.7x at N = 10, HPIPM 2x faster at 40
    nmpc = controller("nmpc")
    for n, want in ((1, "rti_condensed"), (10, "rti_condensed"), (CONDENSED_MAX_HORIZON, "rti_condensed")):
        assert fastest_rti(n) == nmpc.nmpc_solver(n) == want
    beyond = CONDENSED_MAX_HORIZON + 1
    assert fastest_rti(beyond) == nmpc.nmpc_solver(beyond) == "rti_hpipm"
    for n, solver in (
        ("nmpc_rti_osqp", "rti"),
        ("nmpc_sqp", "sqp"),
        ("nmpc_ipopt", "ipopt"),
        ("nmpc_hpipm", "rti_hpipm"),
        ("nmpc_condensed", "rti_condensed"),
    ):
        assert controller(n).nmpc_solver(10) == controller(n).nmpc_solver(100) == solver
    from tiltcas.overactuated.config import NMPCConfig

    ctx = BuildContext(nmpc_config=NMPCConfig(horizon=CONDENSED_MAX_HORIZON + 1))
    assert _nmpc_config(nmpc, ctx).solver == "rti_hpipm"  # what the factory builds beyond
    small = BuildContext(nmpc_config=NMPCConfig(horizon=4), reference=hover())
    assert isinstance(nmpc.build("compare", small), CondensedRTI)
    assert isinstance(nmpc.build("track", small), TrackingCondensedRTI)
    assert "nmpc_rti_osqp" not in names("track")  # the tracking table keeps its four columns


def test_a_bad_name_is_refused_with_the_names_of_the_command():
    with pytest.raises(ParameterError) as exc:
        controller("pid")
    assert exc.value.field == "controller" and "nmpc_condensed" in str(exc.value)
    with pytest.raises(ParameterError, match="gait_position") as exc:
        controller("gait1", "track")  # flies in compare only
    assert "gait1" not in str(exc.value).split("one of")[1]
    with pytest.raises(ParameterError, match="a controller of track"):
        controller("gait1").build("track", BuildContext())
    with pytest.raises(ParameterError, match="command"):
        names("simulate")


def test_rotor_terms_follow_the_design_model():
    paper = VehicleSpec(plant=PlantOptions("rigid", 2e-5))
    no_rotors = VehicleSpec(plant=PlantOptions("rigid", 0.0), design="rigid")
    rigid = VehicleSpec(plant=PlantOptions("rigid", 2e-5), design="rigid")
    for name, c in CONTROLLERS.items():
        assert c.rotor_terms(paper) == [] and c.rotor_terms(no_rotors) == []
        want = ["gyroscopic", "reaction"] if c.family == "nmpc" else ["gyroscopic"]
        assert c.rotor_terms(rigid) == want, name


def test_the_context_gives_the_design_and_sample_time_of_the_spec():
    rigid = VehicleSpec(plant=PlantOptions("rigid", 3e-6), design="rigid", timing=ControlTiming(500.0))
    ctx = BuildContext(rigid)
    assert ctx.oa_design() == {"design": "rigid", "rotor_inertia": 3e-6}
    assert ctx.sample_time() == pytest.approx(1.0 / 500.0, rel=1e-15)
    assert BuildContext().sample_time() == QP_SAMPLE_TIME
    assert BuildContext().oa_design() == {"design": "paper", "rotor_inertia": 0.0}
    assert BuildContext().oa_plant() is None and ctx.oa_plant() is not None


def test_the_factories_build_what_the_entry_says():
    from tiltcas.flight.simulator import Simulator
    from tiltcas.overactuated.simulate import FLLoop

    spec = VehicleSpec(vehicle=Vehicle(m=0.5))
    sim = controller("gait1").build("compare", BuildContext(spec))
    assert isinstance(sim, Simulator) and sim.spec is spec and sim.vehicle.m == 0.5
    loop = controller("oafl_attalt").build("compare", BuildContext(spec))
    assert isinstance(loop, FLLoop) and loop.law.n_y == 4  # (phi, theta, psi, Z)
    assert controller("oafl").build("compare", BuildContext(spec)).law.n_y == 6  # position-attitude
    assert controller("oafl_attalt").cache_key == controller("oafl_attalt_gait_gains").cache_key
    assert controller("gait1").cache_key == controller("gait2").cache_key
    g = controller("oafl_attalt_gait_gains").oa_gains().as_vector()
    assert not (g == controller("oafl_attalt").oa_gains().as_vector()).all()


def test_the_engines_take_the_spec_whole():
    from tiltcas.flight.simulator import Simulator
    from tiltcas.overactuated.compare import Comparison
    from tiltcas.sweep.explore import SweepConfig
    from tiltcas.track.tracker import Tracker

    spec = VehicleSpec(Vehicle(m=0.45), PlantOptions("rigid"), "rigid", ControlTiming(100.0))
    for engine in (
        Simulator(spec),
        Tracker(spec=spec),
        SweepConfig(backend="sx", spec=spec),
        Comparison(spec),
    ):
        assert engine.spec is spec and engine.vehicle is spec.vehicle
    sim = Simulator(spec)
    assert (sim.plant, sim.design, sim.timing) == (spec.plant, spec.design, spec.timing)
    config = SweepConfig(backend="sx", spec=spec).with_spec(design="paper")
    assert config.design == "paper" and config.plant == spec.plant
    for make in (Simulator, lambda v: Tracker(spec=v), lambda v: SweepConfig(spec=v), Comparison):
        with pytest.raises(ParameterError, match=r"VehicleSpec\(vehicle=\.\.\.\)"):
            make(Vehicle())
    with pytest.raises(ParameterError, match="plant"):
        VehicleSpec(plant="rigid")

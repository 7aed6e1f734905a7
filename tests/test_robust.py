"""The robust atlas: seeded plant variants, fraction stable, resumable (issue 13)."""

import contextlib
import io
import json
import shutil
import sqlite3

import numpy as np
import pytest

from tiltcas.cli import main
from tiltcas.conditions.families import Case
from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, Spread, VehicleSpec
from tiltcas.sweep.explore import Outcome, SweepConfig
from tiltcas.sweep.robust import draw_variants, robust_atlas, variant_configs

SPREAD = Spread((("m", 0.1), ("I", 0.1), ("Kf", 0.05)))


def test_variants_are_seeded_and_within_the_spread():
    a = draw_variants(SPREAD, 16, seed=3)
    assert a == draw_variants(SPREAD, 16, seed=3)
    assert a != draw_variants(SPREAD, 16, seed=4)
    vals = np.array([[v.get(k) for k in ("m", "I", "Kf")] for v in a])
    assert np.all(np.abs(vals) <= [0.1, 0.1, 0.05]) and vals.shape == (16, 3)
    # Quasi-random: every half of each interval holds between 6 and 10 of the 16 draws.
    assert np.all((vals > 0).sum(axis=0) >= 6) and np.all((vals > 0).sum(axis=0) <= 10)
    # The configuration's own error is the centre of the spread.
    b = draw_variants(SPREAD, 16, seed=3, base=ParameterErrors.of(m=0.2, L=0.01))
    np.testing.assert_allclose([v.get("m") - 0.2 for v in b], vals[:, 0], atol=1e-15)
    assert all(v.get("L") == 0.01 for v in b)


def test_impossible_variants_are_refused_before_any_flight():
    base = SweepConfig(backend="sx")
    with pytest.raises(ParameterError, match="variant"):
        variant_configs(base, Spread((("Izz", 0.5),)), 8)  # Izz > Ixx + Iyy on some variant
    with pytest.raises(ParameterError):
        draw_variants(SPREAD, 0)
    with pytest.raises(ParameterError):
        draw_variants(Spread(), 4)


def test_fraction_and_top_cause_per_gait():
    base = SweepConfig(backend="sx", spec=VehicleSpec(plant=PlantOptions("rigid")))
    configs = variant_configs(base, SPREAD, 3)
    assert len({c.key() for c in configs}) == 3 and all(c.plant.model == "rigid" for c in configs)
    causes = [None, "sign_change", "attitude_limit"]  # variant i fails its gaits with causes[i]

    def evaluate_for(config):
        i = configs.index(config)

        def evaluate(gaits):
            out = []
            for g in gaits:
                bad = causes[i] is not None and g[1] > 0  # alpha2 > 0 fails on variants 1, 2
                bad = bad or (i == 2 and g[3] > 0.9)  # and high alpha4 on variant 2 as well
                out.append(Outcome(tuple(g), not bad, causes[i] if bad else None))
            return out

        return evaluate

    case = Case("custom", 0.1, 0.2)
    (res,) = robust_atlas([case], evaluate_for, configs, resolution=0.5, margin=0.0)
    for (a2, a4), f, c in zip(res.points, res.fraction, res.top_cause, strict=True):
        n_bad = (a2 > 0) * 2 if a4 <= 0.9 else (a2 > 0) + 1
        assert f == pytest.approx((3 - n_bad) / 3)
        if n_bad == 0:
            assert c is None
        elif a2 > 0 and a4 <= 0.9:
            assert c == "sign_change"  # a tie (1 each): the first cause in CAUSES
        elif a2 <= 0:
            assert c == "attitude_limit"


ROBUST_ARGS = [
    "atlas",
    "--robust",
    "2",
    "--spread",
    "m=0.05",
    "Kf=0.05",
    "--case",
    "0.1",
    "0.2",
    "--resolution",
    "1.0",
    "--margin",
    "0",
    "--duration",
    "3",
    "--backend",
    "sx",
    "--no-progress",
    "--no-figures",
    "--json",
]


def _atlas_json(args) -> dict:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(args) == 0
    return json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def serial_robust(tmp_path_factory):
    """One serial robust atlas with a store: (its JSON, the store, the output folder)."""
    tmp = tmp_path_factory.mktemp("robust")
    store = tmp / "s.sqlite"
    a = _atlas_json([*ROBUST_ARGS, "--executor", "serial", "--store", str(store), "--out", str(tmp / "a")])
    return a, store, tmp / "a"


def test_cli_robust_atlas_is_resumable_and_executor_independent(serial_robust, tmp_path):
    a, store, out_a = serial_robust
    assert a["computed"] > 0 and a["robust"] == 2 and len(a["variant_keys"]) == 2
    first = [*ROBUST_ARGS, "--executor", "serial", "--store", str(store), "--out", str(tmp_path / "b")]
    b = _atlas_json(first)  # resumed: everything from the store
    assert b["computed"] == 0 and b["from_store"] == a["computed"]
    assert b["cases"] == a["cases"]
    other = [
        *ROBUST_ARGS,
        "--executor",
        "processes",
        "--workers",
        "2",
        "--no-store",
        "--out",
        str(tmp_path / "c"),
    ]
    c = _atlas_json(other)
    assert c["cases"] == a["cases"]
    assert (out_a / "robust.csv").read_text().count("\n") == 1 + a["cases"][0]["n_grid"]


def test_cli_robust_needs_a_spread(capsys):
    assert main(["atlas", "--robust", "4", "--case", "0.1", "0.2"]) == 2
    assert "spread" in capsys.readouterr().err
    assert main(["atlas", "--robust", "4", "--spread", "m=1.5", "--case", "0.1", "0.2"]) == 2


def test_cli_robust_atlas_resumes_on_a_dask_local_cluster_with_the_serial_numbers(serial_robust, tmp_path):
    """Half the serial flights forgotten: a Dask LocalCluster flies them again, the rest from the store."""
    pytest.importorskip("dask.distributed")
    a, store, _ = serial_robust
    part = tmp_path / "part.sqlite"
    shutil.copy(store, part)
    with sqlite3.connect(part) as db:
        n_all = db.execute("SELECT COUNT(*) FROM flights").fetchone()[0]
        db.execute("DELETE FROM flights WHERE rowid % 2 = 0")
        n_kept = db.execute("SELECT COUNT(*) FROM flights").fetchone()[0]
    assert n_all == a["computed"] and 0 < n_kept < n_all
    dask = [
        *ROBUST_ARGS,
        "--executor",
        "dask",
        "--workers",
        "1",
        "--store",
        str(part),
        "--out",
        str(tmp_path / "d"),
    ]
    d = _atlas_json(dask)
    assert d["computed"] == n_all - n_kept and d["from_store"] == n_kept
    assert d["cases"] == a["cases"]  # the same fraction and top cause at every gait


# ------------------------------------------------- the judged fraction (issue 24)


def _trim_reference(gait, config, limits=True) -> bool:
    """hover_trim of one gait on one configuration's plant (the pointwise rule)."""
    from tiltcas.conditions.trim import hover_trim
    from tiltcas.errors import SingularGaitError
    from tiltcas.flight.vehicles import perturbed_vehicle

    try:
        t = hover_trim(gait, (0.0, 0.0), perturbed_vehicle(config.vehicle, config.plant.errors))
    except SingularGaitError:
        return False
    speed = config.plant.limits.speed if limits else None
    mag = np.abs(t.varpi)
    return bool(t.feasible) and (speed is None or bool(np.all((mag > speed[0]) & (mag < speed[1]))))


def test_trim_on_every_variant_equals_pointwise_hover_trim():
    from tiltcas.conditions.families import all_cases
    from tiltcas.experiments import robust_laws
    from tiltcas.flight.vehicles import ActuatorLimits
    from tiltcas.sweep.atlas import atlas_points
    from tiltcas.sweep.robust import trim_on_every_variant

    assert robust_laws.trim_on_every_variant is trim_on_every_variant  # the stage's name still imports
    base = SweepConfig(
        backend="sx", spec=VehicleSpec(plant=PlantOptions(limits=ActuatorLimits((50.0, 510.0))))
    )
    configs = variant_configs(base, Spread((("m", 0.1), ("Kf", 0.1), ("L", 0.05))), 6, seed=2)
    pts = atlas_points(0.25, 0.1)
    n_true = 0
    for case in [all_cases()[i] for i in (0, 8, 15, 19)]:
        got = trim_on_every_variant(case, pts, configs)
        want = [all(_trim_reference(case.gait(a2, a4), c) for c in configs) for a2, a4 in pts]
        np.testing.assert_array_equal(got, want)
        n_true += int(got.sum())
    assert 0 < n_true < 4 * len(pts)
    assert trim_on_every_variant(case, pts, []).all()  # no variant: nothing to hold


def test_judged_counts_with_a_nominal_configuration():
    """Counts from a scripted evaluate and the pointwise trims, against a hand count."""
    from tiltcas.flight.vehicles import ActuatorLimits
    from tiltcas.sweep.robust import judged_counts

    base = SweepConfig(
        backend="sx", spec=VehicleSpec(plant=PlantOptions(limits=ActuatorLimits((50.0, 510.0))))
    )
    configs = variant_configs(base, Spread((("m", 0.1), ("Kf", 0.1))), 3, seed=1)
    calls = []

    def evaluate_for(config):
        calls.append(config)
        i = -1 if config == base else configs.index(config)

        def evaluate(gaits):
            # nominal: stable where alpha4 >= -0.4; variant i fails where alpha2 > 0.6 - 0.3 i.
            return [
                Outcome(tuple(g), bool(g[3] >= -0.4) if i < 0 else bool(g[1] <= 0.6 - 0.3 * i), None)
                for g in gaits
            ]

        return evaluate

    cases = [Case("custom", 0.3, -0.6), Case("custom", 0.1, 0.2)]
    grid = robust_atlas(cases, evaluate_for, configs, resolution=0.5, margin=0.1, nominal=base)
    assert calls == [base, *configs]  # the nominal flies first, through the same evaluate_for
    totals = dict.fromkeys(("ideal_stable", "judged", "robust_judged", "no_trim"), 0)
    for g in grid:
        ideal = judged = robust = no_trim = 0
        for (a2, a4), f in zip(g.points, g.fraction, strict=True):
            gait = g.case.gait(a2, a4)
            every = all(_trim_reference(gait, c) for c in configs)
            nominal_stable = a4 >= -0.4
            ideal += nominal_stable
            judged += nominal_stable and every
            robust += nominal_stable and every and all(a2 <= 0.6 - 0.3 * i for i in range(3))
            no_trim += not _trim_reference(gait, base, limits=False)
            assert f == pytest.approx(sum(a2 <= 0.6 - 0.3 * i for i in range(3)) / 3)
        c = g.counts()
        assert (c["ideal_stable"], c["judged"], c["robust_judged"], c["no_trim"]) == (
            ideal,
            judged,
            robust,
            no_trim,
        )
        assert c["fraction_judged"] == pytest.approx(robust / judged)
        for k, v in zip(totals, (ideal, judged, robust, no_trim), strict=True):
            totals[k] += v
    # Every count is a real subset: 0 < robust < judged < ideal, and some gaits have no trim.
    assert 0 < totals["robust_judged"] < totals["judged"] < totals["ideal_stable"] and totals["no_trim"] > 0
    all_ = judged_counts(grid)
    assert {k: all_[k] for k in totals} == totals and all_["n_grid"] == 2 * len(grid[0].points)
    assert all_["fraction_judged"] == pytest.approx(totals["robust_judged"] / totals["judged"])
    # Without a nominal configuration nothing is judged.
    (plain,) = robust_atlas(cases[:1], evaluate_for, configs, resolution=0.5, margin=0.1)
    assert plain.nominal_stable is None and plain.counts()["judged"] is None
    assert plain.to_dict()["points"][0]["nominal_stable"] is None


JUDGED_ARGS = [
    "atlas",
    "--robust",
    "3",
    "--spread",
    "m=0.1",
    "Kf=0.1",
    "--case",
    "0.3",
    "-0.6",
    "--resolution",
    "0.5",
    "--margin",
    "0.1",
    "--duration",
    "7",
    "--start",
    "trim",
    "--law",
    "indi",
    "--motor-limits",
    "50",
    "510",
    "--backend",
    "sx",
    "--executor",
    "serial",
    "--no-progress",
    "--no-figures",
]


def test_cli_robust_judged_fraction_against_direct_flights(tmp_path, capsys):
    """The nominal verdicts and the judged counts of the command against Simulator.run flights."""
    from tiltcas.cli import build_parser
    from tiltcas.cli.explore import sweep_config_from_args
    from tiltcas.flight.simulator import Simulator, initial_state
    from tiltcas.sweep.explore import START_VERDICTS

    store = tmp_path / "s.sqlite"
    a = _atlas_json([*JUDGED_ARGS, "--json", "--store", str(store), "--out", str(tmp_path / "a")])
    (case,) = a["cases"]
    base = sweep_config_from_args(build_parser().parse_args([*JUDGED_ARGS, "--out", str(tmp_path / "x")]))
    assert a["nominal_key"] == base.key()
    configs = variant_configs(base, Spread((("Kf", 0.1), ("m", 0.1))), 3)
    assert [c.key() for c in configs] == a["variant_keys"]

    def fly(config, gait) -> bool:
        try:
            x0 = initial_state(config.start, gait, config.vehicle)
        except START_VERDICTS:
            return False
        sim = Simulator(config.spec, None, config.criteria, backend="sx", law=config.law)
        return bool(sim.run(gait, config.gains, x0=x0, config=config.simulation).verdict.stable)

    ideal = judged = robust = no_trim = 0
    for p in case["points"]:
        gait = (0.3, p["alpha2"], -0.6, p["alpha4"])
        stable = fly(base, gait)
        every = all(_trim_reference(gait, c) for c in configs)
        assert p["nominal_stable"] is stable and p["trim_on_every_variant"] is every
        assert p["nominal_trim"] is _trim_reference(gait, base, limits=False)
        ideal += stable
        no_trim += not p["nominal_trim"]
        if stable and every:
            judged += 1
            robust += all(fly(c, gait) for c in configs)
    assert (case["ideal_stable"], case["judged"], case["robust_judged"], case["no_trim"]) == (
        ideal,
        judged,
        robust,
        no_trim,
    )
    assert (a["ideal_stable"], a["judged"], a["robust_judged"], a["no_trim"]) == (
        ideal,
        judged,
        robust,
        no_trim,
    )
    assert a["fraction_judged"] == pytest.approx(robust / judged)
    # This grid: 19 gaits, 4 without a trim, 15 stable on the nominal vehicle, 12 judged.
    assert (case["n_grid"], no_trim, ideal, judged) == (19, 4, 15, 12)
    # The CSV: the seven old columns first, then the two new ones, one row per point.
    rows = (tmp_path / "a" / "robust.csv").read_text().splitlines()
    assert rows[0].split(",") == [
        "family",
        "alpha1",
        "alpha3",
        "alpha2",
        "alpha4",
        "fraction_stable",
        "top_cause",
        "nominal_stable",
        "trim_on_every_variant",
    ]
    for row, p in zip(rows[1:], case["points"], strict=True):
        cells = row.split(",")
        assert float(cells[5]) == p["fraction"] and cells[7:] == [
            str(int(p["nominal_stable"])),
            str(int(p["trim_on_every_variant"])),
        ]
    # Resumed from the store, nominal flights included; the text output prints the counts.
    capsys.readouterr()
    assert main([*JUDGED_ARGS, "--store", str(store), "--out", str(tmp_path / "b")]) == 0
    out, err = capsys.readouterr()
    assert f"nominal: {ideal} stable, {judged} of them with a trim on every variant, {robust} of those" in out
    assert "all cases" in out and f"{no_trim} without a nominal trim" in out
    assert "0 flights simulated" in err

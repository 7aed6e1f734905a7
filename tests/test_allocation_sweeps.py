"""The cbf-qp allocation in the sweeps (explore, atlas), the store keys and compare."""

import json

import numpy as np
import pytest

from tiltcas.allocation.cbf_qp import CbfLimits
from tiltcas.errors import ParameterError
from tiltcas.flight.stability import CAUSES
from tiltcas.flight.vehicles import VehicleSpec
from tiltcas.model.params import GAIT_1, GAIT_2, SimulationConfig, StabilityCriteria
from tiltcas.sweep.explore import SWEEP_CAUSES, SweepConfig, simulate_gaits

#: Bounds that make Gait 1's QP infeasible within a few steps (gamma dt = 20 overshoots).
INFEASIBLE = CbfLimits(varpi_min=290.0, varpi_max=310.0, u_max=50.0, gamma=2000.0)
SHORT = SimulationConfig(duration=1.0)


def _cfg(**kw) -> SweepConfig:
    simulation = kw.pop("simulation", SHORT)
    # A flight shorter than the settling window is refused: the short ones are judged over
    # their whole length, as they were before the refusal (longer ones keep the default).
    window = min(StabilityCriteria().settle_window, simulation.duration)
    kw.setdefault("criteria", StabilityCriteria(settle_window=window))
    return SweepConfig(simulation=simulation, backend="sx", **kw)


def test_allocation_failure_is_a_documented_cause():
    assert "allocation_failure" in CAUSES and "allocation_failure" in SWEEP_CAUSES
    from pathlib import Path

    import tiltcas

    docs = Path(tiltcas.__file__).resolve().parents[1] / "docs" / "stability.md"
    if docs.exists():  # the source tree (CI): the criterion's page names it
        assert "`allocation_failure`" in docs.read_text()


def test_keys_separate_allocations_and_keep_the_paper_key():
    exact = _cfg()
    cbf = _cfg(allocation="cbf-qp")
    other = _cfg(allocation="cbf-qp", limits=CbfLimits(varpi_min=40.0))
    assert "allocation" not in exact.to_dict()  # the paper's results keep their keys
    assert cbf.limits == CbfLimits()
    assert cbf.to_dict()["allocation"]["limits"]["varpi_min"] == 30.0
    assert len({exact.key(), cbf.key(), other.key()}) == 3
    assert _cfg(allocation="cbf-qp", limits=CbfLimits()).key() == cbf.key()


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"allocation": "qp"}, "allocation"),
        ({"limits": CbfLimits()}, "limits"),  # limits with the exact allocation
        (
            {"allocation": "cbf-qp", "simulation": SimulationConfig(duration=1.0, integrator="cvodes")},
            "integrator",
        ),
        ({"allocation": "cbf-qp", "limits": CbfLimits(varpi_min=350.0)}, "start varpi1"),  # paper start: 300
        ({"allocation": "cbf-qp", "spec": VehicleSpec(design="rigid")}, "allocation"),
    ],
)
def test_bad_sweep_configurations_are_refused(kw, field):
    with pytest.raises(ParameterError) as exc:
        _cfg(**kw)
    assert exc.value.field == field


def test_sweep_outcomes_are_the_cbf_flights_and_failures_are_verdicts():
    """simulate_gaits under cbf-qp gives the CbfSimulator's verdicts, allocation_failure included."""
    from tiltcas.allocation.flight import CbfSimulator
    from tiltcas.sweep.explore import _simulator

    cfg = _cfg(allocation="cbf-qp", limits=INFEASIBLE, simulation=SimulationConfig(duration=3.0))
    cs = _simulator(cfg)
    assert isinstance(cs, CbfSimulator)
    gaits = [GAIT_1, GAIT_2]
    outs = simulate_gaits(gaits, cfg)
    direct = [f.result for f in cs.run_batch(gaits, INFEASIBLE, config=cfg.simulation)]
    for o, r in zip(outs, direct, strict=True):
        assert (o.stable, o.cause, o.t_fail) == (r.verdict.stable, r.verdict.cause, r.verdict.t_fail)
        np.testing.assert_array_equal(o.min_abs_varpi, r.min_abs_varpi)
    assert outs[0].cause == "allocation_failure"


def test_a_cbf_sweep_never_reuses_exact_flights(tmp_path):
    from tiltcas.sweep.executors import Runner, SerialExecutor
    from tiltcas.sweep.store import ResultStore

    gaits = [GAIT_1, (0.0, 0.1, 0.0, -0.1)]
    store = ResultStore(tmp_path / "s.sqlite")
    ex = SerialExecutor()
    try:
        exact = Runner(_cfg(), ex, store, progress=False)
        exact(gaits)
        exact.close()
        cbf = Runner(_cfg(allocation="cbf-qp"), ex, store, progress=False)
        cbf(gaits)
        assert (cbf.computed, cbf.reused) == (2, 0) and cbf.key != exact.key
        cbf.close()
        again = Runner(_cfg(allocation="cbf-qp"), ex, store, progress=False)
        again(gaits)
        assert (again.computed, again.reused) == (0, 2)
        again.close()
    finally:
        store.close()


def _explore_args(*extra):
    return [
        "explore",
        "--case",
        "0",
        "0",
        "--direction",
        "25",
        "--resolution",
        "0.5",
        "--method",
        "scan",
        "--duration",
        "1",
        "--settle-window",  # judged over the whole 1 s flight (a shorter flight than the window is refused)
        "1",
        "--executor",
        "serial",
        "--backend",
        "sx",
        "--no-store",
        "--no-progress",
        *extra,
    ]


def test_cli_explore_and_atlas_take_the_allocation_options(capsys, tmp_path):
    from tiltcas.cli import main

    lim = ["--allocation", "cbf-qp", "--varpi-bounds", "290", "310", "--u-max", "50", "--cbf-gamma", "2000"]
    assert main(_explore_args(*lim, "--json")) == 0
    out = json.loads(capsys.readouterr().out)
    block = out["allocation"]
    assert out["config"]["allocation"]["limits"] == block["limits"] == INFEASIBLE.to_dict()
    d = out["cases"][0]["directions"][0]
    assert d["cause"] == "allocation_failure" and block["allocation_failures"] == block["flights"] == 1
    assert main(_explore_args("--json")) == 0
    plain = json.loads(capsys.readouterr().out)
    assert "allocation" not in plain and plain["config_key"] != out["config_key"]
    for bad in (["--varpi-bounds", "350", "1000"], ["--integrator", "cvodes"], ["--plant", "rigid"]):
        assert main(_explore_args("--allocation", "cbf-qp", *bad)) == 2
        assert "Traceback" not in capsys.readouterr().err
    args = ["atlas", "--case", "0", "0", "--resolution", "1.2", "--margin", "0", "--duration", "1"]
    args += ["--settle-window", "1"]  # judged over the whole flight, as explore above
    args += ["--executor", "serial", "--backend", "sx", "--no-store", "--no-progress", "--no-figures"]
    assert main([*args, *lim, "--out", str(tmp_path / "a"), "--json"]) == 0
    atlas = json.loads(capsys.readouterr().out)
    n = atlas["cases"][0]["n_grid"]
    assert atlas["allocation"]["flights"] == n and sum(atlas["allocation"]["causes"].values()) == n


def test_cli_compare_with_cbf_qp(capsys):
    """Gait FL under cbf-qp, oafl_qp with the same speed band; others refused by name."""
    from tiltcas.cli import main

    # at least the 2 s settling window: compare judges its flights (and has no --settle-window)
    base = ["compare", "--starts", "paper", "--duration", "2", "--no-progress", "--json"]
    lim = ["--allocation", "cbf-qp", "--varpi-bounds", "40", "900"]
    assert main([*base, *lim, "--controllers", "gait2", "oafl_qp", "--no-sensitivity"]) == 0
    runs = {r["controller"]: r for r in json.loads(capsys.readouterr().out)["runs"]}
    g, q = runs["gait2"]["allocation"], runs["oafl_qp"]["allocation"]
    assert g["allocation"] == "cbf-qp" and g["limits"]["varpi_min"] == 40.0 and g["steps"] == 200
    assert (q["limits"]["varpi_min"], q["limits"]["varpi_max"]) == (40.0, 900.0)
    for r in runs.values():
        ba = r["allocation"]["bound_activity"]
        assert ba["samples"] > 0 and 40.0 <= ba["min_s_varpi"] <= ba["max_s_varpi"] <= 900.0
    for bad in (["--controllers", "oafl"], ["--integrators", "cvodes"], ["--cbf-gamma", "0"]):
        assert main([*base, *lim, *bad]) == 2
        err = capsys.readouterr().err
        assert "is not allowed" in err and "Traceback" not in err


def test_reproduce_allocation_stage_claims_come_from_the_registry(reproduced_quick):
    """The stage's claims are the registry's, and the 6.3 row follows from the stage's own numbers."""
    from tiltcas.experiments.allocation_claims import CLAIMS

    claims = [
        c for c in json.loads((reproduced_quick / "claims.json").read_text()) if c["key"] in CLAIMS.keys
    ]
    assert [c["key"] for c in claims] == list(CLAIMS.keys)
    data = json.loads((reproduced_quick / "allocation.json").read_text())
    runs = data["comparison_63"]["runs"]
    assert {(r["controller"], r["allocation"]) for r in runs} == {
        ("gait1", "exact"),
        ("gait1", "cbf-qp"),
        ("gait2", "exact"),
        ("gait2", "cbf-qp"),
        ("oafl_qp", "qp"),
    }
    row = next(c for c in claims if c["key"] == "cbf_qp_against_eight_input_qp")
    paper = [r for r in runs if r["start"] == "paper"]
    as_good = all(r["verdict"] == "stable" for r in paper if r["allocation"] in ("cbf-qp", "qp"))
    assert row["verdict"] == ("reproduced" if as_good else "differs")
    vmin = data["limits"]["varpi_min"]
    for r in runs:  # every bounded run stayed in the band (sampled: 1 rad/s of slack)
        if r["allocation"] != "exact":
            assert r["bound_activity"]["min_s_varpi"] >= vmin - 1.0
    assert (reproduced_quick / "allocation_compare63.png").stat().st_size > 0


def test_eight_input_comparison_claim_names_the_failing_gait():
    """The 6.3 claim on made-up rows: a cbf-qp failure makes it differ, naming the gait and cause."""
    from tiltcas.experiments.allocation_claims import AllocationContext, cbf_qp_against_eight_input_qp

    def row(c, a, verdict="stable", cause=None, t_fail=None):
        ba = {"fraction": 0.25, "min_s_varpi": 31.0}
        return {
            "controller": c,
            "allocation": a,
            "start": "paper",
            "verdict": verdict,
            "cause": cause,
            "t_fail": t_fail,
            "settling_time": 3.0 if verdict == "stable" else None,
            "peak_attitude_error": 0.1,
            "peak_z_error": 0.01,
            "bound_activity": ba,
        }

    rows = [row("gait1", "exact"), row("gait1", "cbf-qp"), row("gait2", "exact"), row("oafl_qp", "qp")]
    ok = AllocationContext([], [], CbfLimits(), True, [*rows, row("gait2", "cbf-qp")], 6.0)
    assert cbf_qp_against_eight_input_qp(ok).verdict == "reproduced"
    bad = AllocationContext(
        [], [], CbfLimits(), True, [*rows, row("gait2", "cbf-qp", "unstable", "x_y", 4.5)], 6.0
    )
    c = cbf_qp_against_eight_input_qp(bad)
    assert c.verdict == "differs" and "gait2 (x_y at 4.50 s)" in c.reason and "25.0 %" in c.ours
    assert cbf_qp_against_eight_input_qp(AllocationContext([], [], CbfLimits(), True)) is None


def test_auto_backend_is_compiled_c_only_where_a_compiler_is_found(monkeypatch):
    """What the full allocation stage, the sweeps' and simulate's ``auto`` fly: C, or the SX VM."""
    from tiltcas.codegen.backend import auto_backend

    assert auto_backend() == "compiled"  # this machine has gcc (the suite's compiled tests need it)
    monkeypatch.setenv("CC", "no-such-cc-tiltcas")  # a named compiler never falls back
    assert auto_backend() == "sx"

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

"""Figures: units on every axis, legends that hide no data, no overlapping text, notes for
coinciding lines, and the Fig. 27 redesign (no noise drawn at full scale, runaway on a
symlog axis, human controller labels).

The checks read the rendered figure (Agg renderer extents), so they fail on the defects a
reader sees: a label colliding with the next row's title, a legend over a curve.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from unittest.mock import patch

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.text import Text
from mpl_toolkits.mplot3d import Axes3D

from tiltcas.flight.plots import coincident_groups, overlap_note
from tiltcas.flight.stability import Verdict
from tiltcas.overactuated.compare import Run
from tiltcas.overactuated.flight import OAFlight
from tiltcas.overactuated.plots import CONTROLLER_LABELS, fig_altitude, fig_attitude, fig_speeds, fig_tilt

UNIT = re.compile(r"\[[^\]]+\]")


# --------------------------------------------------------------------------- checks
def _data_axes(fig):
    return [ax for ax in fig.axes if ax.get_visible() and ax.axison]


def unit_problems(fig) -> list[str]:
    """Every visible axis of the figure has a label with a unit in brackets (figure drawn)."""
    bad = []
    for ax in _data_axes(fig):
        labels = {"x": ax.get_xlabel(), "y": ax.get_ylabel()}
        if isinstance(ax, Axes3D):
            labels["z"] = ax.get_zlabel()
        for k, lab in labels.items():
            ticks = ax.get_xticklabels() if k == "x" else ax.get_yticklabels() if k == "y" else [1]
            if not lab and not any(t.get_visible() and t.get_text() for t in ticks if isinstance(t, Text)):
                continue  # an inner panel of a shared axis: the label is on the outer one
            if not UNIT.search(lab):
                bad.append(f"{ax.get_title()!r}: {k}-label {lab!r} has no [unit]")
    return bad


def _dense(pts: np.ndarray, k: int = 12) -> np.ndarray:
    if len(pts) < 2:
        return pts
    a = np.linspace(0.0, 1.0, k)[:, None, None]
    return (pts[:-1][None] * (1 - a) + pts[1:][None] * a).reshape(-1, 2)


def legend_problems(fig) -> list[str]:
    """No legend covers a drawn line or an image/mesh of any 2-D axes (figure drawn)."""
    r = fig.canvas.get_renderer()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)
    bad = []
    for leg in legends:
        lb = leg.get_window_extent(r).shrunk(0.98, 0.98)
        for ax in _data_axes(fig):
            if isinstance(ax, Axes3D):
                if lb.overlaps(ax.get_window_extent(r)):
                    bad.append(f"legend over the 3-D axes {ax.get_title()!r}")
                continue
            ab = ax.get_window_extent(r)
            if not lb.overlaps(ab):
                continue
            if ax.collections or ax.images:
                bad.append(f"legend over the mesh of {ax.get_title()!r}")
                continue
            for line in ax.get_lines():
                xy = np.asarray(line.get_xydata(), dtype=float)
                xy = xy[np.all(np.isfinite(xy), axis=1)]
                if not len(xy):
                    continue
                pts = _dense(line.get_transform().transform(xy))
                inside_ax = (
                    (pts[:, 0] >= ab.x0) & (pts[:, 0] <= ab.x1) & (pts[:, 1] >= ab.y0) & (pts[:, 1] <= ab.y1)
                )
                pts = pts[inside_ax]
                hit = (pts[:, 0] > lb.x0) & (pts[:, 0] < lb.x1) & (pts[:, 1] > lb.y0) & (pts[:, 1] < lb.y1)
                if hit.any():
                    bad.append(f"legend covers line {line.get_label()!r} of {ax.get_title()!r}")
                    break
    return bad


def _drawn_texts(fig) -> list[Text]:
    """The Text artists the renderer actually draws (ticks out of view are not)."""
    drawn: list[Text] = []
    original = Text.draw

    def record(self, renderer):
        if self.get_visible() and self.get_text().strip():
            drawn.append(self)
        return original(self, renderer)

    with patch.object(Text, "draw", record):
        fig.canvas.draw()
    return drawn


def text_problems(fig, texts: list[Text], min_overlap_px: float = 2.0) -> list[str]:
    """No two drawn text boxes (titles, labels, tick labels, notes) overlap."""
    r = fig.canvas.get_renderer()
    boxes = [(t, t.get_window_extent(r)) for t in texts]
    bad = []
    for i, (ti, bi) in enumerate(boxes):
        for tj, bj in boxes[i + 1 :]:
            w = min(bi.x1, bj.x1) - max(bi.x0, bj.x0)
            h = min(bi.y1, bj.y1) - max(bi.y0, bj.y0)
            if w > min_overlap_px and h > min_overlap_px:
                bad.append(f"{ti.get_text()!r} overlaps {tj.get_text()!r}")
    return bad


def all_problems(fig) -> list[str]:
    """The defects of a figure, from one draw: units, legends over data, text collisions."""
    texts = _drawn_texts(fig)
    return unit_problems(fig) + legend_problems(fig) + text_problems(fig, texts)


@pytest.fixture
def capture(monkeypatch):
    """Figures passed to ``save_figure`` (by any module), checked instead of written."""
    import tiltcas.experiments.conditions as cond
    import tiltcas.flight.plots as plots

    figs: dict[str, object] = {}

    def fake_save(fig, path, formats=("png",)):
        figs[Path(path).name] = fig
        return [Path(path).with_suffix(".png")]

    monkeypatch.setattr(plots, "save_figure", fake_save)
    monkeypatch.setattr(cond, "save_figure", fake_save)
    return figs


# --------------------------------------------------------------------------- helpers
def test_coincident_groups_against_closed_form():
    t = np.linspace(0.0, 2 * math.pi, 400)
    series = {"a": np.sin(t), "b": np.sin(t) + 1e-3, "c": np.cos(t), "d": -np.sin(t)}
    groups = coincident_groups(series)
    assert len(groups) == 1
    labels, diff = groups[0]
    assert labels == ["a", "b"]
    assert diff == pytest.approx(1e-3, rel=1e-9)
    # 2 % of the range (2.002) apart: no longer a coincidence at the 1 % default
    assert coincident_groups({"a": np.sin(t), "b": np.sin(t) + 0.04}) == []
    assert "a and b overlap (max diff 0.001 rad)" in overlap_note(groups, "rad")


# --------------------------------------------------------------------------- Figs. 14-19
@pytest.fixture(scope="module")
def gait1_flight():
    from tiltcas.flight.simulator import simulate
    from tiltcas.model.params import GAIT_1, SimulationConfig, Vehicle

    return simulate(GAIT_1, config=SimulationConfig(duration=4.0), vehicle=Vehicle())


def test_flight_figures_units_legends_notes(gait1_flight, capture):
    from tiltcas.flight.plots import flight_figures

    flight_figures(gait1_flight, (14, 15, 16), "unused", "Gait 1")
    assert set(capture) == {"fig14_attitude", "fig15_altitude", "fig16_speeds"}
    for name, fig in capture.items():
        assert all_problems(fig) == [], name
    # Fig. 16: the legend names the pairs that coincide, and they do coincide in the data.
    v = gait1_flight.varpi
    span = v.max() - v.min()
    note = capture["fig16_speeds"].axes[0].get_legend().get_title().get_text()
    for i, j in ((1, 3), (2, 4)):
        assert np.abs(v[:, i - 1] - v[:, j - 1]).max() < 0.01 * span
        assert rf"$\varpi_{i}$ and $\varpi_{j}$ overlap" in note
    assert r"$\varpi_1$ and $\varpi_2$" not in note
    # the four lines differ in dash pattern or marker, so coinciding ones stay visible
    lines = [ln for ln in capture["fig16_speeds"].axes[0].get_lines() if ln.get_label().startswith("$")]
    assert len({(str(ln.get_linestyle()), ln.get_marker()) for ln in lines}) == 4


# --------------------------------------------------------------------------- Figs. 24-27
@dataclass
class _Metrics:
    extra: dict = field(default_factory=dict)


def _run(controller, start, alpha_fn, att_fn=None, n=201, t_end=2.0, t_fail=None):
    t = np.linspace(0.0, t_end, n)
    alpha = np.column_stack([alpha_fn(t, k) for k in range(4)])
    att = np.column_stack([(att_fn or (lambda t, i: 0.0 * t))(t, i) for i in range(3)])
    varpi = np.column_stack([s * (300 + 50 * np.sin(t + 0.01 * k)) for k, s in enumerate((-1, 1, -1, 1))])
    pos = np.column_stack([0 * t, 0 * t, -0.1 * t**2])
    verdict = Verdict(t_fail is None, None if t_fail is None else "attitude_limit", t_fail)
    flight = OAFlight(
        controller, "rk4", t, pos, att, 0 * att, varpi, alpha, 0 * varpi, 0 * alpha, verdict, np.ones(n)
    )
    return Run(controller, start, "rk4", flight, _Metrics())


@pytest.fixture
def synthetic_runs():
    gait = (-0.1, 0.1, -0.2, 0.1)
    runs = []
    for s in ("paper", "perturbed"):
        att0 = 0.0 if s == "paper" else 0.2
        runs.append(
            _run("gait1", s, lambda t, k: 0 * t + gait[k], lambda t, i, a=att0: a + 0.3 * (i + 1) * np.sin(t))
        )
        runs.append(_run("oafl", s, lambda t, k: 0.3 * np.sin(t + k), lambda t, i, a=att0: a * np.exp(-t)))
        # the runaway of the attitude-altitude pinv law: thousands of rad in 1.4 s
        runs.append(
            _run(
                "oafl_attalt",
                s,
                (lambda t, k: 0 * t) if s == "paper" else (lambda t, k: (-1) ** k * 5000 * (t / 1.4) ** 6),
                lambda t, i, a=att0: a * np.exp(-t),
                t_end=2.0 if s == "paper" else 1.4,
                t_fail=None if s == "paper" else 1.4,
            )
        )
        # the NMPC from the symmetric paper start: 4e-12 rad of float noise
        runs.append(
            _run(
                "nmpc",
                s,
                (lambda t, k: -4e-12 * np.sin(3 * t) ** 2)
                if s == "paper"
                else (lambda t, k: 0.07 * np.sin(2 * t + k)),
                lambda t, i, a=att0: a * np.exp(-t),
            )
        )
    return runs


def _all_text(fig) -> str:
    return "\n".join(t.get_text() for t in fig.findobj(Text))


def test_fig27_redesign(synthetic_runs):
    fig = fig_tilt(synthetic_runs)
    assert all_problems(fig) == []
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 3 * 2  # gait FL not drawn (fixed tilts): 3 controllers x 2 starts
    by_title = {ax.get_title().split("\n")[0]: ax for ax in axes}
    quiet = by_title[f"{CONTROLLER_LABELS['nmpc']}, paper start"]
    assert not quiet.get_lines()  # the noise is not drawn ...
    texts = " ".join(t.get_text() for t in quiet.texts)
    assert "no motion (max |alpha - alpha0| = 4e-12 rad)" in texts  # ... it is stated
    runaway = by_title[f"{CONTROLLER_LABELS['oafl_attalt']}, perturbed start"]
    assert runaway.get_yscale() == "symlog"
    lo, hi = runaway.get_ylim()
    assert hi >= 5000 and lo <= -5000  # the whole runaway is on the axis, not clipped
    assert "max |alpha| = 5e+03 rad" in runaway.get_title()
    assert by_title[f"{CONTROLLER_LABELS['oafl']}, perturbed start"].get_yscale() == "linear"
    text = _all_text(fig)
    assert "gait FL, Gait 1 (tilt angles fixed by design" in text
    assert not re.search(r"\b(oafl|oafl_attalt|nmpc|gait1)\b", text)  # no code names


def test_figs_24_to_26_labels_legends_notes(synthetic_runs):
    texts = {}
    for fn in (fig_attitude, fig_altitude, fig_speeds):
        fig = fn(synthetic_runs)
        assert all_problems(fig) == [], fn.__name__
        texts[fn.__name__] = _all_text(fig)
        assert not re.search(r"\b(oafl_attalt|oafl|nmpc|gait1)\b", texts[fn.__name__]), fn.__name__
        plt.close(fig)
    # Fig. 24: OA-FL, OA-FL att-alt and NMPC have the same attitude (a exp(-t)): named.
    same = f"{CONTROLLER_LABELS['oafl']} = {CONTROLLER_LABELS['oafl_attalt']} = {CONTROLLER_LABELS['nmpc']}"
    assert f"{same}: 6 panels (max diff" in texts["fig_attitude"]
    assert f"{CONTROLLER_LABELS['gait1']} =" not in texts["fig_attitude"]


# --------------------------------------------------------------------------- Figs. 2-13, 20-23
def test_condition_figures(capture, tmp_path):
    from types import SimpleNamespace

    import tiltcas.experiments.conditions as cond
    from tiltcas.conditions.families import FAMILIES

    cases = FAMILIES["negative"].cases()  # the family with mirror twins (Figs. 6, 7, 12)
    res = SimpleNamespace(figures=[], data=[])
    certs = {c.label: SimpleNamespace(verdict="free") for c in cases}
    cond._family_figures("negative", cases, tmp_path, 21, 61, res, certs)
    cond._attitude_figure(tmp_path, res, 31)
    assert set(capture) == {
        "fig06_surfaces_negative",
        "fig07_zero_curves_negative",
        "fig12_triangle_negative",
        "attitude_singular_set",
    }
    for name, fig in capture.items():
        assert all_problems(fig) == [], name
    surf = capture["fig06_surfaces_negative"]
    panels = [ax for ax in surf.axes if ax.collections and ax.get_label() != "<colorbar>"]
    assert len(panels) == len(cases)  # one map per case: no surface hides another
    assert len({ax.collections[0].get_clim() for ax in panels}) == 1  # on one colour scale
    # the twins of the mirror symmetry alpha1 <-> alpha3 are named, the others are not
    titles = [ax.get_title() for ax in panels]
    assert sum(" = (" in t for t in titles) == 2


def test_atlas_figure(capture):
    from tiltcas.conditions.families import FAMILIES
    from tiltcas.sweep.atlas import AtlasCase
    from tiltcas.sweep.atlas_plots import atlas_figure
    from tiltcas.sweep.explore import Outcome

    results = []
    for case in FAMILIES["equal"].cases()[:4]:  # two rows: the x-labels meet the next titles
        g = np.arange(-1.5, 1.51, 0.25)
        pts = np.array([(a2, a4) for a2 in g for a4 in g if a2 + a4 >= -0.01])
        outs = tuple(
            Outcome(
                (case.alpha1, a2, case.alpha3, a4),
                bool(a2 * a4 > 0),
                None if a2 * a4 > 0 else "attitude_limit",
            )
            for a2, a4 in pts
        )
        results.append(AtlasCase(case, pts, outs, 0.25))
    atlas_figure(results, "fig20_admissible_equal", "Fig. 20: admissible gaits", overlay_points=41)
    fig = capture["fig20_admissible_equal"]
    assert all_problems(fig) == []

"""Figs. 2-13 and the claims of Sections 4, 5.1, 5.2.1 and 7: invertibility conditions.

Derives Conditions (17) and (19) with CasADi, compares them term by term with the print,
draws the surfaces and zero curves of Condition (19) over (alpha2, alpha4) for the 20
cases of Section 5.1 (Figs. 2-9), proves with a certified bound that no zero curve
enters the triangle of region (22) (Figs. 10-13), checks the gait-switching remarks,
maps the attitudes that violate Condition (17) (Remark 2) and the hover-trim feasible
region of each case beside the singular curves.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from tiltcas.conditions.derived import condition_17, identity_check, symmetry_check
from tiltcas.conditions.families import FAMILIES, REGION_22, Case, all_cases
from tiltcas.conditions.printed import report
from tiltcas.conditions.regions import (
    WINDOW,
    attitude_singular_set,
    case_slice_of,
    certify_polygon,
    inside_polygon,
    surface,
    zero_curves,
)
from tiltcas.conditions.switching import switching_path, switching_via
from tiltcas.conditions.trim import hover_trim, trim_region
from tiltcas.experiments.conditions_claims import CLAIMS, TOLERANCES, ConditionsContext, Switching
from tiltcas.flight.plots import SERIES_STYLES, save_figure
from tiltcas.model.params import GAIT_1, GAIT_2, Vehicle
from tiltcas.report import StageResult

__all__ = ["run", "TOLERANCES"]

FORMATS = ("png", "pdf")


#: Gaits of the attitude-dependence figure: the paper's two, a generic one, the untilted one.
ATTITUDE_GAITS = (
    ("Gait 1", GAIT_1),
    ("Gait 2", GAIT_2),
    ("(0.2, 0.5, 0.4, -0.3)", (0.2, 0.5, 0.4, -0.3)),
    ("(0, 0, 0, 0)", (0.0, 0.0, 0.0, 0.0)),
)


def _family_title(name: str) -> str:
    return {
        "equal": r"$\alpha_1 = \alpha_3$",
        "half": r"$\alpha_1 = \frac{1}{2}\alpha_3$",
        "negative": r"$\alpha_1 = -\alpha_3$",
        "negative-half": r"$\alpha_1 = -\frac{1}{2}\alpha_3$",
    }[name]


def _draw_curves(ax, curves, color, label=None, ls="-") -> None:
    for k, c in enumerate(curves):
        ax.plot(c[:, 0], c[:, 1], color=color, lw=1.2, ls=ls, label=label if k == 0 else None)


def _triangle(ax, **kw) -> None:
    tri = np.array([*REGION_22, REGION_22[0]])
    ax.plot(tri[:, 0], tri[:, 1], **kw)


def _square(ax) -> None:
    ax.set_xlim(*WINDOW)
    ax.set_ylim(*WINDOW)
    ax.set_aspect("equal")
    ax.set_xlabel(r"$\alpha_2$ [rad]")
    ax.set_ylabel(r"$\alpha_4$ [rad]")
    ax.grid(True, alpha=0.3)


def _write_csv(path: Path, header: list[str], rows: list[list]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return path


def _family_figures(
    name: str, cases: list[Case], out: Path, n_surf: int, n_curve: int, res: StageResult, certs: dict
) -> dict[str, list[np.ndarray]]:
    fam = FAMILIES[name]
    f_surf, f_zero, f_tri, _ = fam.figures
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(cases)))
    # Surfaces (Figs. 2, 4, 6, 8). The five surfaces of a family nearly coincide, so one 3-D
    # view (as in the paper) hides most of them: each case gets its own panel (top row), the
    # surface drawn as a map on one shared, zero-centred colour scale with its zero curve in
    # black, and the bottom panel shows their sections through alpha4 = 0, where the cases
    # can be told apart. The surfaces are symmetric about alpha2 = alpha4
    # (conditions.symmetry_check), so the section through alpha2 = 0 is the same curve; it
    # is drawn only for a surface that is not. A case whose surface equals an earlier one
    # (the mirror symmetries) is named as that case's twin and its section drawn dashed.
    from matplotlib.colors import TwoSlopeNorm

    fig = plt.figure(figsize=(2.9 * len(cases) + 1.2, 7.8), layout="constrained")
    gs = fig.add_gridspec(2, len(cases), height_ratios=(1.0, 1.25))
    ax2 = fig.add_subplot(gs[1, :])
    arrays: dict[str, np.ndarray] = {}
    seen: list[tuple[Case, np.ndarray]] = []
    surfaces = [surface(case, n=n_surf) for case in cases]
    zlo = min(float(np.nanmin(s.values)) for s in surfaces)
    zhi = max(float(np.nanmax(s.values)) for s in surfaces)
    norm = TwoSlopeNorm(0.0, min(zlo, -1e-9), max(zhi, 1e-9))
    symmetric = True
    twins: dict[str, str] = {}
    maps = []
    for k, (case, col, s) in enumerate(zip(cases, colors, surfaces, strict=True)):
        A2, A4 = np.meshgrid(s.alpha2, s.alpha4)
        axm = fig.add_subplot(gs[0, k], sharey=maps[0] if maps else None)
        mesh = axm.pcolormesh(A2, A4, s.values, cmap="RdBu_r", norm=norm, shading="auto", rasterized=True)
        if np.nanmin(s.values) < 0 < np.nanmax(s.values):
            axm.contour(A2, A4, s.values, levels=[0.0], colors="k", linewidths=1.0)
        axm.set_aspect("equal")
        axm.set_xlabel(r"$\alpha_2$ [rad]", fontsize=8)
        if maps:
            axm.tick_params(labelleft=False)
        else:
            axm.set_ylabel(r"$\alpha_4$ [rad]", fontsize=8)
        axm.tick_params(labelsize=7)
        maps.append(axm)
        i2, i4 = np.argmin(np.abs(s.alpha2)), np.argmin(np.abs(s.alpha4))
        atol = 1e-12 * max(np.abs(s.values).max(), 1.0)
        twin = next((c for c, v in seen if np.allclose(v, s.values, rtol=0, atol=atol)), None)
        seen.append((case, s.values))
        label = case.label if twin is None else f"{case.label} = ({twin.alpha1:g}, {twin.alpha3:g})"
        if twin is not None:
            twins[case.label] = f"({twin.alpha1:g}, {twin.alpha3:g})"
        axm.set_title(label, fontsize=8)
        style = {
            "color": col,
            "marker": SERIES_STYLES[k % len(SERIES_STYLES)]["marker"],
            "ms": 4,
            "mfc": "none",
        }
        every = max(1, len(s.alpha2) // 10)
        ax2.plot(
            s.alpha2,
            s.values[i4, :],
            lw=1.4,
            ls="-" if twin is None else (0, (4, 3)),
            markevery=(k * every // len(cases), every),
            label=label,
            **style,
        )
        if not np.allclose(s.values, s.values.T, rtol=0, atol=atol):
            symmetric = False
            ax2.plot(
                s.alpha4,
                s.values[:, i2],
                color=col,
                lw=1.0,
                ls=":",
                label=rf"{case.label}, along $\alpha_4$ at $\alpha_2 = 0$",
            )
        arrays[f"case{k}_values"] = s.values
        arrays[f"case{k}_alpha13"] = np.array([case.alpha1, case.alpha3])
        arrays["alpha2"], arrays["alpha4"] = s.alpha2, s.alpha4
    fig.colorbar(mesh, ax=maps, label="left side of (19) [-]\n(black: zero curve)", shrink=0.9, pad=0.02)
    ax2.axhline(0.0, color="k", lw=0.8)
    at4 = f"{s.alpha4[i4]:.3g}" if abs(s.alpha4[i4]) > 1e-12 else "0"
    ax2.set_xlabel(rf"$\alpha_2$ [rad], at $\alpha_4 = {at4}$ rad")
    ax2.set_ylabel("left side of (19) [-]")
    ax2.set_title(
        r"sections (every surface is symmetric about $\alpha_2 = \alpha_4$)" if symmetric else "sections",
        fontsize=9,
    )
    ax2.grid(True, alpha=0.3)
    note = "dashed: identical to the case named\n(the mirror symmetries)" if twins else None
    ax2.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title=note, title_fontsize=7)
    fig.suptitle(
        rf"Fig. {f_surf}: surfaces of the left side of Condition (19) over $(\alpha_2, \alpha_4)$, "
        f"{_family_title(name)}; one map per $(\\alpha_1, \\alpha_3)$",
        fontsize=10,
    )
    res.figures += save_figure(fig, out / f"fig{f_surf:02d}_surfaces_{name}", FORMATS)
    data = out / "data" / f"fig{f_surf:02d}_surfaces_{name}.npz"
    data.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(data, **arrays)
    res.data.append(data)
    # Zero curves (Figs. 3, 5, 7, 9) and triangles (Figs. 10-13).
    curves_of: dict[str, list[np.ndarray]] = {}
    rows = []
    for case in cases:
        cs = zero_curves(case_slice_of(case), n=n_curve)
        curves_of[case.label] = cs
        for j, c in enumerate(cs):
            rows += [[case.alpha1, case.alpha3, j, float(p[0]), float(p[1])] for p in c]
    res.data.append(
        _write_csv(
            out / "data" / f"fig{f_zero:02d}_zero_curves_{name}.csv",
            ["alpha1", "alpha3", "curve", "alpha2", "alpha4"],
            rows,
        )
    )
    for number, with_triangle in ((f_zero, False), (f_tri, True)):
        fig, ax = plt.subplots(figsize=(7.4, 5.2), layout="constrained")
        if with_triangle:
            tri = np.array(REGION_22)
            free = all(certs[c.label].verdict == "free" for c in cases)
            ax.fill(
                tri[:, 0],
                tri[:, 1],
                color="tab:green" if free else "tab:red",
                alpha=0.35,
                label="region (22): " + ("proved free" if free else "NOT proved free"),
            )
            _triangle(ax, color="k", lw=1)
        for case, col in zip(cases, colors, strict=True):
            twin = twins.get(case.label)
            _draw_curves(
                ax,
                curves_of[case.label],
                col,
                case.label if twin is None else f"{case.label} = {twin}",
                ls="-" if twin is None else (0, (4, 3)),
            )
        _square(ax)
        ax.legend(
            fontsize=7,
            loc="upper left",
            bbox_to_anchor=(1.02, 1.0),
            title="dashed: same curve as the case named" if twins else None,
            title_fontsize=7,
        )
        what = (
            "interested invertible triangular region"
            if with_triangle
            else r"$(\alpha_2, \alpha_4)$ violating Condition (19)"
        )
        ax.set_title(f"Fig. {number}: {what} ({_family_title(name)})", fontsize=9)
        kind = "triangle" if with_triangle else "zero_curves"
        res.figures += save_figure(fig, out / f"fig{number:02d}_{kind}_{name}", FORMATS)
    return curves_of


def _attitude_figure(out: Path, res: StageResult, n: int) -> list[str]:
    fig, axes = plt.subplots(2, 2, figsize=(9, 8.8), layout="constrained")
    lines = []
    half = math.pi / 2
    grid = np.linspace(-half, half, n)
    P, Th = np.meshgrid(grid, grid)
    exp17 = condition_17()
    rows = []
    for ax, (name, gait) in zip(axes.ravel(), ATTITUDE_GAITS, strict=True):
        aset = attitude_singular_set(gait)
        vals = exp17.evaluate(
            np.stack([*np.broadcast_arrays(*[np.full(P.shape, g) for g in gait]), P, Th], axis=-1)
        )
        ax.contourf(P, Th, np.sign(vals), levels=[-1.5, 0, 1.5], colors=["#f4c7c3", "#c9e7c9"], alpha=0.8)
        for k in range(aset.theta.shape[1]):
            ok = np.isfinite(aset.theta[:, k])
            ax.plot(aset.phi[ok], aset.theta[ok, k], "k.", ms=1.5, label="violates (17)" if k == 0 else None)
            rows += [[name, float(p), float(t)] for p, t in zip(aset.phi[ok], aset.theta[ok, k], strict=True)]
        for p in aset.singular_rolls:
            ax.axvline(p, color="k", lw=1.5)
            rows.append([name, float(p), "all"])
        if aset.nearest is not None:
            ax.plot(*aset.nearest, "r*", ms=9)
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_xlabel(r"$\phi$ [rad]")
        ax.set_ylabel(r"$\theta$ [rad]")
        near = "none" if aset.nearest is None else f"({aset.nearest[0]:.3f}, {aset.nearest[1]:.3f})"
        where = "none in the window" if aset.nearest is None else f"{near} rad"
        ax.set_title(f"{name}\nnearest singular attitude {where}", fontsize=8)
        lines.append(
            f"| {name} {tuple(gait)} | {near} | {aset.distance:.3f} | "
            + (", ".join(f"{p:.4f}" for p in aset.singular_rolls) or "-")
            + " |"
        )
    from matplotlib.patches import Patch

    handles = [
        plt.Line2D([], [], color="k", lw=1.5, label="violates Condition (17)"),
        plt.Line2D([], [], color="r", marker="*", ls="", ms=9, label="nearest singular attitude"),
        Patch(color="#c9e7c9", label="det(M) > 0"),
        Patch(color="#f4c7c3", label="det(M) < 0"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle("Remark 2: attitudes (phi, theta) violating Condition (17), four gaits", fontsize=10)
    res.figures += save_figure(fig, out / "attitude_singular_set", FORMATS)
    res.data.append(_write_csv(out / "data" / "attitude_singular_set.csv", ["gait", "phi", "theta"], rows))
    return lines


def _trim_figures(out: Path, res: StageResult, n: int, curves: dict) -> tuple[list[str], dict[str, float]]:
    lines = []
    share22: dict[str, float] = {}
    arrays = {}
    for name, fam in FAMILIES.items():
        cases = fam.cases()
        fig, axes = plt.subplots(
            1, len(cases), figsize=(3.3 * len(cases), 4.0), sharey=True, layout="constrained"
        )
        for k, (ax, case) in enumerate(zip(axes, cases, strict=True)):
            reg = trim_region(case, n=n)
            A2, A4 = np.meshgrid(reg.alpha2, reg.alpha4)
            ax.contourf(
                A2, A4, reg.feasible.astype(float), levels=[-0.5, 0.5, 1.5], colors=["#f4c7c3", "#c9e7c9"]
            )
            _draw_curves(ax, curves[case.label], "k")
            _triangle(ax, color="tab:blue", lw=1, ls="--")
            _square(ax)
            ax.set_title(f"{case.label}\nfeasible {100 * reg.feasible_fraction:.0f}% of window", fontsize=8)
            arrays[f"{name}_{k}_margin"] = reg.margin
            arrays[f"{name}_{k}_alpha13"] = np.array([case.alpha1, case.alpha3])
            mask = inside_polygon(np.column_stack([A2.ravel(), A4.ravel()]), REGION_22).reshape(A2.shape)
            m = reg.feasible[mask]
            share22[case.label] = float(np.mean(m))
            lines.append(
                f"| {case.label} | {100 * reg.feasible_fraction:.1f} % | {100 * float(np.mean(m)):.1f} % |"
            )
        fig.suptitle(
            f"Hover trim feasible (green) at zero attitude, {_family_title(name)}; black: "
            "singular curves of (19); dashed: region (22)",
            fontsize=9,
        )
        res.figures += save_figure(fig, out / f"trim_feasible_{name}", FORMATS)
    arrays["alpha2"] = arrays["alpha4"] = np.linspace(*WINDOW, n)
    data = out / "data" / "trim_feasible.npz"
    np.savez_compressed(data, **arrays)
    res.data.append(data)
    return lines, share22


def run(out: str | Path = "out", quick: bool = False) -> StageResult:
    """Derive and check the conditions; write Figs. 2-13 and the extra figures.

    Parameters
    ----------
    out : str or Path
        Output directory.
    quick : bool
        Coarser grids for the surfaces, curves and trim maps (the certified checks
        do not depend on a grid).

    Returns
    -------
    StageResult
    """
    t0 = time.perf_counter()
    out = Path(out)
    res = StageResult(
        "conditions", "Sections 4, 5.1, 5.2.1, 7: invertibility conditions and gait regions (Figs. 2-13)"
    )
    n_surf, n_curve, n_trim, n_att = (31, 161, 41, 61) if quick else (61, 401, 121, 181)
    veh = Vehicle()
    r17, r19 = report(False), report(True)
    ident = identity_check(veh, n_points=30)
    for r in (r17, r19):
        path = out / "data" / f"conditions_eq{r.equation}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(r.to_dict(), indent=2))
        res.data.append(path)
    certs, t_cert = _certify(out, res)
    switching = _switching(out, res)
    curves = {}
    for name, fam in FAMILIES.items():
        curves.update(_family_figures(name, fam.cases(), out, n_surf, n_curve, res, certs))
    att_lines = _attitude_figure(out, res, n_att)
    trim_lines, share22 = _trim_figures(out, res, n_trim, curves)
    ctx = ConditionsContext(
        vehicle=veh,
        r17=r17,
        r19=r19,
        identity=ident,
        e17=condition_17(veh),
        certificates=certs,
        switching=switching,
        symmetries=symmetry_check(veh),
        hover_margin=hover_trim((0.0, 0.0, 0.0, 0.0)).margin,
        nearest_gait1=attitude_singular_set(GAIT_1).nearest,
        trim_share_22=share22,
        trim_grid=n_trim,
    )
    res.claims = CLAIMS.evaluate(ctx)
    res.markdown = _markdown(ctx, t_cert, att_lines, trim_lines)
    res.seconds = time.perf_counter() - t0
    return res


def _certify(out: Path, res: StageResult) -> tuple[dict, float]:
    """Region (22) certified for each of the 20 cases; the certificates as CSV."""
    certs = {}
    rows = []
    t_cert = time.perf_counter()
    for case in all_cases():
        c = certify_polygon(case_slice_of(case), REGION_22)
        certs[case.label] = c
        rows.append(
            [
                case.family,
                case.alpha1,
                case.alpha3,
                c.verdict,
                c.sign,
                c.lower_bound,
                c.min_sampled,
                c.cells,
                c.depth,
            ]
        )
    t_cert = time.perf_counter() - t_cert
    res.data.append(
        _write_csv(
            out / "data" / "fig10_13_region22_certificates.csv",
            ["family", "alpha1", "alpha3", "verdict", "sign", "lower_bound", "min_sampled", "cells", "depth"],
            rows,
        )
    )
    return certs, t_cert


def _switching(out: Path, res: StageResult) -> Switching:
    """The switch (1, 1) -> (-1, -1) of every case, straight and via (0, 0, 0, 0), as CSV."""
    rows = []
    direct, via, unavoidable = [], [], []
    cases = all_cases()
    for case in cases:
        p = switching_path(case.gait(1, 1), case.gait(-1, -1))
        v = switching_via(case.gait(1, 1), case.gait(-1, -1))
        direct.append(p.crosses)
        via.append(any(q.crosses for q in v))
        unavoidable.append(p.unavoidable)
        rows.append(
            [
                case.family,
                case.alpha1,
                case.alpha3,
                p.crosses,
                len(p.crossings),
                ";".join(f"{c['t']:.6f}" for c in p.crossings),
                p.lower_bound,
                p.unavoidable,
                v[0].crosses,
                v[1].crosses,
            ]
        )
    header = [
        "family",
        "alpha1",
        "alpha3",
        "direct_crosses",
        "n_crossings",
        "t",
        "lower_bound",
        "unavoidable",
        "via0_leg1_crosses",
        "via0_leg2_crosses",
    ]
    res.data.append(_write_csv(out / "data" / "gait_switching.csv", header, rows))
    return Switching(tuple(cases), tuple(direct), tuple(via), tuple(unavoidable))


def _markdown(ctx: ConditionsContext, t_cert: float, att_lines: list[str], trim_lines: list[str]) -> str:
    """The body of the stage's report section."""
    r17, r19, ident, certs, symmetries = ctx.r17, ctx.r19, ctx.identity, ctx.certificates, ctx.symmetries
    trims = [(n, hover_trim(g)) for n, g in (("Gait 1", GAIT_1), ("Gait 2", GAIT_2))]
    md = [
        "Every condition here is derived by CasADi from the model; the print is only compared.",
        "",
        f"- det(Delta) = {ident.factor_expression} * det(M18) (max rel. error "
        f"{ident.max_rel_error_det:.1e}); "
        "Delta is singular whenever a propeller speed is zero, whatever the gait.",
        f"- Normalisation of Eq. (17): divide det(M18) by {r17.meanings.get('_divided_by', '')} = "
        f"{r17.derived.scale:.6e}; the same scale gives Eq. (19)'s 4.000.",
        "- Discrepancies of the print (see docs/errata.md):",
        *[f"  - Eq. ({r.equation}): {d.describe()}" for r in (r17, r19) for d in r.discrepancies],
        "- Mirror symmetries (derived, not stated in the paper): det(M18) is unchanged by "
        + "; by ".join(
            f"{c.name} ({'holds' if c.holds else 'FAILS'}, coefficient difference "
            f"{max(c.difference_17, c.difference_19):.1e})"
            for c in symmetries
        )
        + (
            ". At zero attitude both are plain exchanges, so every surface of Figs. 2-9 is symmetric "
            "about the diagonal alpha2 = alpha4, and the cases (alpha1, alpha3) and (alpha3, alpha1) have "
            "the same surface: in Figs. 6-7 (alpha1 = -alpha3) the five cases give three distinct surfaces "
            "and zero-curve sets ((-1.4, 1.4) = (1.4, -1.4), (-0.7, 0.7) = (0.7, -0.7))."
            if all(c.holds for c in symmetries)
            else "."
        ),
        "",
        "| derived term of (17) | coefficient | meaning (rho = L Kf / Km) |",
        "|---|---|---|",
        *[
            f"| {t.monomial} | {t.coefficient:+.4f} | {r17.meanings.get(t.monomial, '')} |"
            for t in r17.derived.terms
        ],
        "",
        "Region (22): certified check per case (free = proved no zero of Condition (19) on the closed "
        f"triangle; {t_cert:.2f} s for all 20).",
        "",
        "| case | verdict | proved min abs det | smallest sampled | cells |",
        "|---|---|---|---|---|",
        *[
            f"| {k} | {c.verdict} | {c.lower_bound:.3g} | {c.min_sampled:.3f} | {c.cells} |"
            for k, c in certs.items()
        ],
        "",
        "Remark 2: singular attitudes (closed form).",
        "",
        "| gait | nearest singular (phi, theta) | distance | rolls singular for every pitch |",
        "|---|---|---|---|",
        *att_lines,
        "",
        "Hover trim at zero attitude (feasible: varpi_1,3 < 0 < varpi_2,4):",
        "",
        *[
            f"- {n}: varpi = ({', '.join(f'{v:.1f}' for v in t.varpi)}) rad/s, feasible {t.feasible}, "
            f"margin {t.margin:.1f} rad/s, unheld horizontal acceleration "
            f"({t.horizontal_acceleration[0]:.3f}, {t.horizontal_acceleration[1]:.3f}) m/s^2"
            for n, t in trims
        ],
        "",
        "| case | trim-feasible share of the window | share of region (22) |",
        "|---|---|---|",
        *trim_lines,
    ]
    return "\n".join(md)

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

from tiltcas.conditions import condition_17, identity_check, symmetry_check
from tiltcas.conditions_print import printed_expansion, report
from tiltcas.families import FAMILIES, REGION_22, Case, all_cases
from tiltcas.params import GAIT_1, GAIT_2, PAPER_INITIAL_SPEED, Vehicle
from tiltcas.plots import SERIES_STYLES, save_figure
from tiltcas.regions import (
    WINDOW,
    attitude_singular_set,
    case_slice_of,
    certify_polygon,
    inside_polygon,
    surface,
    zero_curves,
)
from tiltcas.report import Claim, StageResult
from tiltcas.switching import switching_path, switching_via
from tiltcas.trim import hover_trim, trim_region

__all__ = ["run", "TOLERANCES"]

FORMATS = ("png", "pdf")
#: Tolerances of the numerical checks that decide the verdicts of this stage: relative
#: error of det(Delta) = k(varpi) det(M18) and of Delta = P M Q at random states, largest
#: coefficient difference between two derived expansions, and the rounding of the
#: print (4 significant digits) when two printed conditions are compared.
TOLERANCES: dict[str, float] = {
    "det_rel": 1e-11,
    "matrix_rel": 1e-13,
    "coefficient": 1e-9,
    "print_rounding": 1e-3,
}


def _span(values) -> str:
    """``98`` or ``97-99`` (percent, of fractions)."""
    lo, hi = f"{100 * min(values):.0f}", f"{100 * max(values):.0f}"
    return lo if lo == hi else f"{lo}-{hi}"


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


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
        mesh = axm.pcolormesh(A2, A4, s.values, cmap="RdBu_r", norm=norm, shading="auto")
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
    claims: list[Claim] = []
    ident_bad = [
        f"{what} {err:.1e} > {TOLERANCES[key]:g}"
        for what, err, key in (
            ("det(Delta) relative error", ident.max_rel_error_det, "det_rel"),
            ("Delta = P M Q relative error", ident.max_rel_error_matrix, "matrix_rel"),
            ("expansion coefficient difference", ident.max_coefficient_difference, "coefficient"),
        )
        if not err <= TOLERANCES[key]
    ]
    claims.append(
        Claim(
            claim="Proposition 1: the decoupling matrix is invertible iff Condition (17) holds (Eq. (16)), "
            "provided every propeller speed varpi_i is nonzero (implicit in the paper)",
            source="Section 4, Eqs. (16)-(18)",
            ours=f"det(Delta) = {ident.factor_expression} * det(M18), max rel. error "
            f"{ident.max_rel_error_det:.1e} "
            f"at {ident.n_points} random states; Delta = P M Q to {ident.max_rel_error_matrix:.1e}; "
            "the factor vanishes when any varpi_i = 0, so Delta is then singular whatever Condition (17) "
            "says",
            config="CasADi Delta of Eq. (12) (tiltcas.feedback) vs. the matrix of Eq. (18); tolerances "
            f"{TOLERANCES['det_rel']:g} (det), {TOLERANCES['matrix_rel']:g} (P M Q)",
            verdict="reproduced" if not ident_bad else "differs",
            reason="" if not ident_bad else "the identity check fails: " + "; ".join(ident_bad),
        )
    )
    n17 = len(r17.printed.terms)
    disc17 = "; ".join(d.describe() for d in r17.discrepancies)
    claims.append(
        Claim(
            claim="Condition (17) as printed (31 terms)",
            source="Eq. (17)",
            ours=f"{n17 - len(r17.discrepancies)} of {n17} printed terms agree within the print's rounding; "
            + (disc17 or "no discrepancy"),
            config="exact monomial expansion of the CasADi det of Eq. (18), normalised c1 c2 c3 s4 "
            "s_theta = 1",
            verdict="differs" if r17.discrepancies else "reproduced",
            reason=""
            if not r17.discrepancies
            else (
                "Typos in the print (see docs/errata.md): a factor s_theta printed where the "
                "derivation (and the "
                "print's own Eq. (19), whose 4.000 c1 c2 c3 c4 must come from it) has c_theta, and "
                "a factor s2 "
                "dropped. Independent sympy expansion agrees with ours to 1e-10 (tests/test_conditions.py)."
            ),
        )
    )
    claims.append(
        Claim(
            claim="Condition (19) as printed (15 terms, coefficients 4.000, 5.592, 0.9716, 2.000, 0.1687)",
            source="Eq. (19)",
            ours=f"{len(r19.printed.terms) - len(r19.discrepancies)} of {len(r19.printed.terms)} agree; "
            "5.592 = rho - 2/rho, 0.9716 = 1 - 1/rho^2, 0.1687 = 1/rho with rho = L Kf / Km",
            config="exact expansion of det(M18) at phi = theta = 0, normalised c1 c2 c3 c4 = 4",
            verdict="differs" if r19.discrepancies else "reproduced",
            reason="" if not r19.discrepancies else "; ".join(d.describe() for d in r19.discrepancies),
        )
    )
    e17 = condition_17(veh)
    hov = e17.restrict({4: 0.0, 5: 0.0})
    monos = {t.monomial for t in hov.terms} | {t.monomial for t in r19.derived.terms}
    diff = max(abs(hov.coefficient(m) - r19.derived.coefficient(m)) for m in monos)
    derived_ok = diff <= TOLERANCES["coefficient"]
    p17 = printed_expansion(r17.printed).restrict({4: 0.0, 5: 0.0})
    p19 = printed_expansion(r19.printed)
    pmonos = sorted({t.monomial for t in p17.terms} | {t.monomial for t in p19.terms})
    off = [
        (m, p17.coefficient(m), p19.coefficient(m))
        for m in pmonos
        if abs(p17.coefficient(m) - p19.coefficient(m)) > TOLERANCES["print_rounding"]
    ]
    printed_ok = not off
    # Misprints of (17) that survive theta = phi = 0 (derived monomial without sphi, stheta).
    order = [t.monomial for t in r17.printed.terms]
    culprits = [
        f"its {_ordinal(order.index(d.printed.monomial) + 1)} term, printed "
        f"{d.printed.coefficient:+.4g} {d.printed.monomial} where the derivation has "
        f"{d.derived.coefficient:+.4g} {d.derived.monomial}"
        for d in r17.discrepancies
        if d.printed is not None
        and d.derived is not None
        and d.printed.monomial in order
        and not {"sphi", "stheta"} & set(d.derived.monomial.split("*"))
    ]
    printed_text = (
        "the printed (17) at zero attitude gives the printed (19)"
        if printed_ok
        else "the printed (17) at zero attitude does not give the printed (19): it "
        + ", ".join(
            f"lacks its term {b:+.4g} {m}" if a == 0 else f"has {a:+.4g} {m} where (19) has {b:+.4g}"
            for m, a, b in off
        )
        + (" because of " + "; ".join(culprits) if culprits else "")
    )
    claims.append(
        Claim(
            claim="Substituting theta = 0, phi = 0 (Eqs. (20), (21)) into Condition (17) yields "
            "Condition (19)",
            source="Proof of Proposition 2",
            ours=f"derived (17) at zero attitude vs derived (19): max coefficient difference {diff:.1e} over "
            f"{len(monos)} monomials; {printed_text}",
            config="restriction of the derived Eq. (17) expansion vs. the independent Eq. (19) expansion; "
            f"tolerance {TOLERANCES['coefficient']:g}; printed ones compared to "
            f"{TOLERANCES['print_rounding']:g}",
            verdict="reproduced" if derived_ok else "differs",
            reason=(
                ""
                if printed_ok
                else "The derivation holds; the print's (17) misprint (docs/errata.md) "
                "breaks it for the printed equations."
            )
            if derived_ok
            else (f"the derived (17) at zero attitude differs from the derived (19) by {diff:.1e}"),
        )
    )
    zero = e17.restrict({0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0})
    zero_terms = " + ".join(f"{t.coefficient:g}*{t.monomial}" for t in zero.terms)
    claims.append(
        Claim(
            claim="The decoupling matrix of the gait (0, 0, 0, 0) is always invertible",
            source="Section 7",
            ours=f"Condition (17) at alpha = 0 is {zero_terms}, nonzero for |phi|, |theta| < pi/2 "
            "(with nonzero propeller speeds); the printed (17) would give 4 cphi stheta, zero at level",
            config="derived expansion restricted to alpha = 0",
            verdict="reproduced" if [t.monomial for t in zero.terms] == ["cphi*ctheta"] else "differs",
            reason="" if [t.monomial for t in zero.terms] == ["cphi*ctheta"] else "other terms survive",
        )
    )
    # Region (22): certified for all 20 cases.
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
    n_free = sum(c.verdict == "free" for c in certs.values())
    closest = min(certs.values(), key=lambda c: c.min_sampled)
    claims.append(
        Claim(
            claim="Any (alpha2, alpha4) within or on the triangle of region (22) satisfies Condition (19), "
            "in each of the 20 cases",
            source="Section 5.2.1, Eq. (22), Figs. 10-13",
            ours=f"proved free for {n_free} of 20 cases (certified Taylor bound, "
            f"{sum(c.cells for c in certs.values())} cells in all); the "
            f"smallest |det| seen is {closest.min_sampled:.3f} ({closest.label}), the normalised det is "
            "4 at the origin",
            config="branch-and-bound over the triangle, |f(x) - f(c)| <= (|f_2| + |f_4|) h + 2 S h^2",
            verdict="reproduced" if n_free == 20 else "differs",
            reason=""
            if n_free == 20
            else "some case is not proved free: "
            + ", ".join(f"{k}: {c.verdict}" for k, c in certs.items() if c.verdict != "free"),
        )
    )
    # Gait switching (Sections 5.2 and 7).
    rows = []
    direct, via, unavoidable = [], [], []
    for case in all_cases():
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
    res.data.append(
        _write_csv(
            out / "data" / "gait_switching.csv",
            [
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
            ],
            rows,
        )
    )
    symmetries = symmetry_check(veh)
    no_cross_cases = [c for c, d in zip(all_cases(), direct, strict=True) if not d]
    no_cross = [c.label for c in no_cross_cases]
    pairs = {(c.alpha1, c.alpha3) for c in no_cross_cases}
    mirrored = sorted(p for p in pairs if p[0] < p[1] and (p[1], p[0]) in pairs)
    mirror_note = (
        " "
        + ", ".join(f"({a:g}, {b:g}) and ({b:g}, {a:g})" for a, b in mirrored)
        + " are one case: the exchange alpha1 <-> alpha3 leaves Condition (19) unchanged "
        "(docs/conditions.md, mirror symmetries)."
        if mirrored and all(c.holds for c in symmetries)
        else ""
    )
    claims.append(
        Claim(
            claim="Switching from (alpha2, alpha4) = (1, 1) to (-1, -1) violates Condition (19) for any case",
            source="Section 5.2",
            ours=f"the straight switch crosses a singular curve in {sum(direct)} of 20 cases; not in "
            + (", ".join(no_cross) or "none"),
            config="certified 1-D bound along the segment (tiltcas.switching.switching_path)",
            verdict="reproduced" if all(direct) else "differs",
            reason=""
            if all(direct)
            else (
                "Genuine disagreement for the listed cases: det stays positive along the whole "
                "segment (proved "
                "lower bound in data/gait_switching.csv); there (1, 1) and (-1, -1) lie in the same region "
                "of Fig. 7. The paper's statement holds for the other cases." + mirror_note
            ),
        )
    )
    claims.append(
        Claim(
            claim="Returning to the gait (0, 0, 0, 0) as a middle step may avoid crossing the "
            "singular curves",
            source="Section 7",
            ours=f"for the paper's example switch (1, 1) -> (-1, -1) the route via (0, 0, 0, 0) "
            "still crosses in "
            f"{sum(via)} of 20 cases; in {sum(unavoidable)} cases det has opposite signs at the two gaits, "
            "so every continuous switch crosses",
            config="two certified straight legs; sign of det at both ends",
            verdict="reproduced" if not any(via) else "differs",
            reason=""
            if not any(via)
            else (
                "The sign of det(M) cannot change along a switch that avoids singular gaits "
                "(intermediate value "
                "theorem), so no intermediate gait, (0, 0, 0, 0) included, helps between gaits of "
                "opposite sign; "
                "the remedy can only join regions of the same sign. The paper's example is of "
                "opposite sign in "
                f"{sum(unavoidable)} of 20 cases."
            ),
        )
    )
    # Section 5.3 and trim.
    t0g = hover_trim((0.0, 0.0, 0.0, 0.0))
    frac = (4 * veh.Kf * PAPER_INITIAL_SPEED**2) / (veh.m * veh.g)
    claims.append(
        Claim(
            claim="|varpi| = 300 rad/s is not sufficient to compensate gravity, even for the gait "
            "(0, 0, 0, 0)",
            source="Section 5.3",
            ours=f"hover trim of (0, 0, 0, 0): |varpi| = {t0g.margin:.1f} rad/s; 300 rad/s gives "
            f"{100 * frac:.0f} % of m g",
            config="tiltcas.trim.hover_trim at zero attitude",
            verdict="reproduced" if t0g.margin > PAPER_INITIAL_SPEED else "differs",
            reason="" if t0g.margin > PAPER_INITIAL_SPEED else "the trim speed is below 300 rad/s",
        )
    )
    # Figures.
    curves = {}
    for name, fam in FAMILIES.items():
        curves.update(_family_figures(name, fam.cases(), out, n_surf, n_curve, res, certs))
    att_lines = _attitude_figure(out, res, n_att)
    a1 = attitude_singular_set(GAIT_1)
    claims.append(
        Claim(
            claim="A gait can violate Condition (17) at specific attitudes (Remark 2)",
            source="Section 4, Remark 2",
            ours=f"Gait 1 is singular at roll {a1.nearest[0]:.4f} rad for every pitch (alpha2 = "
            "alpha4 cancels "
            "the s_theta terms); see attitude_singular_set.png"
            if a1.nearest
            else "no singular attitude",
            config="closed-form zero set of the derived Eq. (17) over (phi, theta) in (-pi/2, pi/2)^2",
            verdict="reproduced" if a1.nearest else "differs",
            reason="" if a1.nearest else "Gait 1 has no singular attitude",
        )
    )
    trim_lines, share22 = _trim_figures(out, res, n_trim, curves)
    worst = min(share22, key=share22.get)
    others = [v for k, v in share22.items() if k != worst]
    exceptional = worst == "half (0.2, 0.4)" and share22[worst] == 0.0 and min(others) > 0.0
    claims.append(
        Claim(
            claim="(alpha1, alpha3) = (0.2, 0.4) is the exceptional case of the 20 (Section 6.2 "
            "singles it out "
            "as the only one that led to instability)",
            source="Section 6.2",
            ours=f"hover trim (zero attitude, required signs) is feasible on {100 * share22[worst]:.0f} % of "
            f"region (22) for {worst}, and on {_span(others)} % for each of the 19 others"
            + (
                ": (0.2, 0.4) is the only case with no feasible hover trim anywhere in region (22) (on the "
                "grid). Trim feasibility is a necessary-condition proxy, not a flight: whether the other 19 "
                "share a stable triangle is the admissible stage's claim"
                if exceptional
                else ""
            ),
            config=f"tiltcas.trim.trim_region, {n_trim} x {n_trim} grid of the window, points in region (22)",
            verdict="reproduced" if exceptional else "differs",
            reason=""
            if exceptional
            else (
                f"proxy, not a flight, and it does not single out (0.2, 0.4) alone: the trim's worst case is "
                f"{worst} ({100 * share22[worst]:.0f} % feasible), "
                f"the others {100 * min(others):.0f} % or more"
            ),
        )
    )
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
    res.claims = claims
    res.markdown = "\n".join(md)
    res.seconds = time.perf_counter() - t0
    return res

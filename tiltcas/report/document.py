"""Reproduction report: claims of the paper set beside our numbers.

Each experiment stage returns a :class:`StageResult` (figures, data files, claims and a
Markdown section; see :mod:`tiltcas.report.claims` for the claim registry that builds the
claims); :func:`write_report` renders them with the Jinja2 templates of
``tiltcas/report/templates`` into ``report.md``, ``report.html`` (self-contained and offline:
headline table, collapsible details, MathML formulas, figure thumbnails linking to the
full-size PNG and PDF) and ``claims.json``. ``python -m tiltcas.report DIR`` prints the
docs page ``docs/reproduction.md`` of a run.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass, replace
from pathlib import Path

from tiltcas.report.claims import VERDICTS, Claim, Configuration, StageResult, count_verdicts

__all__ = ["Claim", "Configuration", "StageResult", "write_report", "docs_page", "VERDICTS"]


@dataclass(frozen=True)
class _Figure:
    stem: str
    png: str
    pdf: str | None


def _figures(stage: StageResult, out: Path) -> list[_Figure]:
    """The PNG figures of a stage (paths relative to ``out``) with their PDF twins."""
    figs = []
    for f in stage.figures:
        if f.suffix != ".png":
            continue
        rel = f.relative_to(out) if f.is_relative_to(out) else f
        pdf = f.with_suffix(".pdf")
        has_pdf = pdf in stage.figures or pdf.exists()
        figs.append(_Figure(f.stem, rel.as_posix(), rel.with_suffix(".pdf").as_posix() if has_pdf else None))
    return figs


def _keyed(stages: list[StageResult]) -> list[StageResult]:
    """The stages with every claim keyed: a claim built outside a registry gets ``stage-n``."""
    return [
        replace(
            s, claims=[c if c.key else replace(c, key=f"{s.name}-{i}") for i, c in enumerate(s.claims, 1)]
        )
        for s in stages
    ]


def _context(out: Path, stages: list[StageResult], total_seconds: float) -> dict:
    claims = [c for s in stages for c in s.claims]
    return {
        "generated": f"{_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M UTC}",
        "total_seconds": total_seconds,
        "claims": claims,
        "counts": count_verdicts(claims),
        "stages": [
            {
                "name": s.name,
                "title": s.title,
                "markdown": s.markdown,
                "seconds": s.seconds,
                "claims": s.claims,
                "figures": _figures(s, out),
            }
            for s in stages
        ],
    }


def render_markdown(out: str | Path, stages: list[StageResult], total_seconds: float) -> str:
    """``report.md``: the headline table, each claim in detail, then the stages."""
    from tiltcas.report.render import environment

    return environment().get_template("report.md.j2").render(**_context(Path(out), stages, total_seconds))


def render_html(out: str | Path, stages: list[StageResult], total_seconds: float) -> str:
    """``report.html``: self-contained, offline (inline CSS, MathML, relative figure links)."""
    from tiltcas.report.render import environment

    return environment().get_template("report.html.j2").render(**_context(Path(out), stages, total_seconds))


def write_report(out: str | Path, stages: list[StageResult], total_seconds: float) -> list[Path]:
    """Write ``report.md``, ``report.html`` and ``claims.json`` into ``out``.

    Parameters
    ----------
    out : str or Path
        Output directory (the figures' paths are made relative to it).
    stages : list of StageResult
    total_seconds : float
        Wall time of the whole run.

    Returns
    -------
    list of Path
        ``[report.md, report.html, claims.json]``.
    """
    out = Path(out)
    stages = _keyed(stages)
    claims = [c for s in stages for c in s.claims]
    paths = [out / "report.md", out / "report.html", out / "claims.json"]
    paths[0].write_text(render_markdown(out, stages, total_seconds))
    paths[1].write_text(render_html(out, stages, total_seconds))
    paths[2].write_text(json.dumps([c.to_dict() for c in claims], indent=2, default=str))
    return paths


def load_claims(out: str | Path) -> list[Claim]:
    """The claims of a ``tiltcas reproduce`` directory (its ``claims.json``)."""
    return [Claim.from_dict(c) for c in json.loads((Path(out) / "claims.json").read_text())]


def docs_page(out: str | Path) -> str:
    """The docs page ``docs/reproduction.md`` from the ``claims.json`` of a run.

    Parameters
    ----------
    out : str or Path
        Output directory of ``tiltcas reproduce`` (holding ``claims.json``).

    Returns
    -------
    str
        Markdown: how to reproduce, how claims are counted and added, then the
        headline table and the details of that run's claims.
    """
    from tiltcas.report.render import environment

    claims = load_claims(out)
    return (
        environment().get_template("reproduction.md.j2").render(claims=claims, counts=count_verdicts(claims))
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m tiltcas.report [DIR]``: print :func:`docs_page` of a reproduce directory."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="python -m tiltcas.report",
        description="Print docs/reproduction.md for the output of `tiltcas reproduce`.",
    )
    ap.add_argument("out", nargs="?", default="out/reproduce", help="the --out DIR of tiltcas reproduce")
    args = ap.parse_args(argv)
    if not (Path(args.out) / "claims.json").is_file():
        ap.error(f"{args.out}: no claims.json (expected the --out directory of `tiltcas reproduce`)")
    sys.stdout.write(docs_page(args.out))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

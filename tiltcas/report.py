"""Reproduction report: claims of the paper set beside our numbers.

Each experiment stage returns a :class:`StageResult` (figures, data files, claims and
a Markdown section); :func:`write_report` assembles them into ``report.md`` and
``report.html`` in the output directory.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["Claim", "StageResult", "write_report", "VERDICTS"]

#: Allowed verdicts of a claim row.
VERDICTS: tuple[str, ...] = ("reproduced", "differs")


@dataclass(frozen=True)
class Claim:
    """One row of the claims table.

    Attributes
    ----------
    claim : str
        What the paper says.
    source : str
        Where (section, equation or figure).
    ours : str
        What we measured.
    config : str
        The configuration that produced our number.
    verdict : str
        ``"reproduced"`` or ``"differs"``.
    reason : str
        Why it differs (required for ``"differs"``): typo in the print, ambiguity,
        modelling choice, or genuine disagreement, with the evidence.
    """

    claim: str
    source: str
    ours: str
    config: str
    verdict: str
    reason: str = ""

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict = {self.verdict!r}: expected one of {VERDICTS}")
        if self.verdict == "differs" and not self.reason.strip():
            raise ValueError(f"claim {self.claim!r} differs but gives no reason")


@dataclass
class StageResult:
    """What one experiment stage produced.

    Attributes
    ----------
    name : str
        Stage name (module name in :mod:`tiltcas.experiments`).
    title : str
        Section title in the report.
    figures : list of Path
        Figure files written (PNG and PDF).
    data : list of Path
        Data files behind the figures (CSV, NPZ, JSON).
    claims : list of Claim
        Rows for the claims table.
    markdown : str
        Body of the report section (Markdown; figures referenced relative to the
        output directory).
    seconds : float
        Wall time of the stage.
    """

    name: str
    title: str
    figures: list[Path] = field(default_factory=list)
    data: list[Path] = field(default_factory=list)
    claims: list[Claim] = field(default_factory=list)
    markdown: str = ""
    seconds: float = 0.0


def _table_md(claims: list[Claim]) -> str:
    head = "| Claim | Source | Ours | Configuration | Verdict | Reason |\n|---|---|---|---|---|---|\n"
    rows = [
        "| "
        + " | ".join(
            s.replace("|", "\\|").replace("\n", " ")
            for s in (c.claim, c.source, c.ours, c.config, f"**{c.verdict}**", c.reason)
        )
        + " |"
        for c in claims
    ]
    return head + "\n".join(rows) + "\n"


def _inline(text: str) -> str:
    """Escape a line of Markdown and render its inline marks (bold, code, escaped pipes)."""
    import re

    s = html.escape(text).replace("\\|", "|")
    s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
    s = re.sub(r"(?<![\w*])\*([^*\s][^*]*)\*(?![\w*])", r"<em>\1</em>", s)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"(?<![\w])_([^_]+)_(?![\w])", r"<em>\1</em>", s)


def _md_to_html(md: str) -> str:
    """Minimal Markdown rendering (headings, images, tables, lists, paragraphs) for the report."""
    out: list[str] = []
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{_inline(line[level:].strip())}</h{level}>")
        elif line.startswith("!["):
            alt, src = line[2:].split("](", 1)
            out.append(
                f'<p><img src="{html.escape(src.rstrip(")"))}" alt="{html.escape(alt)}" '
                'style="max-width:48%"></p>'
            )
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            cells = [[c.strip() for c in r.strip().strip("|").split(" | ")] for r in rows]
            body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in cells[2:])
            header = "".join(f"<th>{_inline(c)}</th>" for c in cells[0])
            out.append(f"<table><tr>{header}</tr>{body}</table>")
            continue
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
            continue
        elif line.strip():
            out.append(f"<p>{_inline(line)}</p>")
        i += 1
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:auto;line-height:1.4}"
        "table{border-collapse:collapse}td,th{border:1px solid #999;padding:4px;"
        "font-size:13px;vertical-align:top}code{background:#f3f3f3}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>tiltcas report</title>"
        f"<style>{style}</style></head><body>{''.join(out)}</body></html>\n"
    )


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
    """
    out = Path(out)
    claims = [c for s in stages for c in s.claims]
    parts = [
        "# tiltcas reproduction report",
        "",
        "Z. Shen and T. Tsuchiya, *Gait Analysis for a Tiltrotor: The Dynamic Invertible Gait*.",
        f"Generated {_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M UTC} in {total_seconds:.1f} s.",
        "",
        "## Claims of the paper and our numbers",
        "",
        _table_md(claims),
    ]
    for s in stages:
        parts += ["", f"## {s.title}", "", s.markdown.strip(), ""]
        pngs = [f for f in s.figures if f.suffix == ".png"]
        for f in pngs:
            rel = f.relative_to(out) if f.is_relative_to(out) else f
            parts.append(f"![{f.stem}]({rel.as_posix()})")
        parts.append(f"\n_Stage `{s.name}`: {s.seconds:.1f} s._")
    md = "\n".join(parts) + "\n"
    paths = [out / "report.md", out / "report.html", out / "claims.json"]
    paths[0].write_text(md)
    paths[1].write_text(_md_to_html(md))
    paths[2].write_text(json.dumps([asdict(c) for c in claims], indent=2))
    return paths


def docs_page(out: str | Path) -> str:
    """The docs page ``docs/reproduction.md`` from the ``claims.json`` of a run.

    Parameters
    ----------
    out : str or Path
        Output directory of ``tiltcas reproduce`` (holding ``claims.json``).

    Returns
    -------
    str
        Markdown: how to reproduce, then the claims table of that run.
    """
    claims = [Claim(**c) for c in json.loads((Path(out) / "claims.json").read_text())]
    n_diff = sum(c.verdict == "differs" for c in claims)
    return (
        "\n".join(
            [
                "# Reproduction report",
                "",
                "`tiltcas reproduce --out DIR` (embedded defaults, all cores, no network) writes every",
                "figure of the paper (Figs. 2-27, PNG and PDF, numbered as in the paper), the data",
                "behind each (`DIR/data/`), and `report.md` / `report.html`: the claims table below",
                "followed by one section per stage with its figures. `--quick` runs the same stages",
                "at reduced resolution (CI runs it). The report is rewritten after every stage, so an",
                "interrupted run keeps what it finished.",
                "",
                f"The table below is the one of the full default run ({len(claims)} claims, "
                f"{len(claims) - n_diff} reproduced, {n_diff} differ); regenerate this page with",
                "`python -m tiltcas.report DIR > docs/reproduction.md`.",
                "",
                _table_md(claims),
            ]
        )
        + "\n"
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

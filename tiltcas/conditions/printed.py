"""Conditions (17) and (19) as printed, checked term by term against the derivation.

``tiltcas/conditions/data/printed_conditions.json`` holds Eqs. (17) and (19) as typed from the
paper (groups of monomials sharing a printed coefficient). :func:`load_printed` reads it,
:func:`compare` pairs every printed term with the expansion derived by CasADi
(:func:`tiltcas.conditions.derived.condition_17`, :func:`tiltcas.conditions.derived.condition_19`) and
lists each :class:`Discrepancy` (coefficient, sign, wrong/missing/extra factor, missing,
extra or duplicate term), and :func:`report` assembles the derived condition, its
comparison and the meaning of its coefficients: the contract of
``tiltcas conditions --json``. The print is only compared with, never used to derive.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from tiltcas.conditions.derived import (
    NORMALISATION_17,
    NORMALISATION_19,
    coefficient_meanings,
    condition_17,
    condition_19,
)
from tiltcas.conditions.expansion import Expansion, Term, from_coefficients, monomial_name, parse_monomial
from tiltcas.errors import ParameterError
from tiltcas.inputs import parse_json, read_text
from tiltcas.model.params import Vehicle

__all__ = [
    "PrintedTerm",
    "PrintedCondition",
    "load_printed",
    "Discrepancy",
    "compare",
    "printed_expansion",
    "ConditionReport",
    "report",
]


# ----------------------------------------------------------------------------- the print
@dataclass(frozen=True)
class PrintedTerm:
    """One term of a printed condition, as typed from the paper.

    Attributes
    ----------
    monomial : str
        Canonical monomial string (factor order of :data:`ANGLES`).
    coefficient : float
        Signed coefficient.
    text : str
        The coefficient as printed (e.g. ``"0.9716"``), for its rounding.
    printed_order : str
        The factors in the order of the print.
    """

    monomial: str
    coefficient: float
    text: str
    printed_order: str

    @property
    def tolerance(self) -> float:
        """Half a unit of the last printed digit (plus a hair for binary rounding)."""
        digits = self.text.split(".")[1] if "." in self.text else ""
        return 0.5 * 10.0 ** (-len(digits)) * (1.0 + 1e-9)


@dataclass(frozen=True)
class PrintedCondition:
    """A printed condition (Eq. (17) or (19)) expanded into signed terms.

    Attributes
    ----------
    equation : str
        ``"17"`` or ``"19"``.
    terms : tuple of PrintedTerm
    duplicates : tuple of str
        Monomials printed more than once.
    source : str
    """

    equation: str
    terms: tuple[PrintedTerm, ...]
    duplicates: tuple[str, ...] = ()
    source: str = ""


def _canonical(text: str) -> str:
    return monomial_name(parse_monomial(text))


def _printed_from_dict(equation: str, data: dict, source: str = "") -> PrintedCondition:
    terms: list[PrintedTerm] = []
    seen: set[str] = set()
    dups: list[str] = []
    where = f"{source}: eq{equation}" if source else f"eq{equation}"
    groups = data["groups"]
    if not isinstance(groups, list):
        raise ParameterError(f"{where}.groups", groups, "a list of groups")
    for gi, group in enumerate(groups):
        if not isinstance(group, dict) or "coefficient" not in group or "terms" not in group:
            raise ParameterError(f"{where}.groups[{gi}]", group, "an object with coefficient and terms")
        if isinstance(group["coefficient"], bool) or not isinstance(group["coefficient"], (str, int, float)):
            raise ParameterError(f"{where}.groups[{gi}].coefficient", group["coefficient"], "a number")
        ctext = str(group["coefficient"]).strip()
        try:
            coeff = float(ctext)
        except ValueError:
            raise ParameterError(f"{where}.groups[{gi}].coefficient", ctext, "a number") from None
        if not math.isfinite(coeff):
            raise ParameterError(f"{where}.groups[{gi}].coefficient", ctext, "a finite number")
        if not isinstance(group["terms"], list):
            raise ParameterError(f"{where}.groups[{gi}].terms", group["terms"], "a list of monomials")
        for ti, mono in enumerate(group["terms"]):
            if not isinstance(mono, str):
                raise ParameterError(f"{where}.groups[{gi}].terms[{ti}]", mono, "a monomial string")
            m = str(mono).strip()
            sign = -1.0 if m.startswith("-") else 1.0
            body = m.lstrip("+-").strip()
            try:
                canon = _canonical(body)
            except ParameterError as exc:
                raise ParameterError(
                    f"{where}.groups[{gi}].terms[{ti}]", mono, f"a monomial ({exc.field} {exc.allowed})"
                ) from None
            if canon in seen:
                dups.append(canon)
                continue
            seen.add(canon)
            mag = ctext.lstrip("+-")
            terms.append(PrintedTerm(canon, sign * coeff, mag, body))
    return PrintedCondition(equation, tuple(terms), tuple(dups), str(data.get("source", "")))


def load_printed(path: str | Path | None = None) -> dict[str, PrintedCondition]:
    """Load the transcription of Eqs. (17) and (19).

    Parameters
    ----------
    path : str or Path, optional
        A JSON file of the format of ``tiltcas/conditions/data/printed_conditions.json``
        (default: that file).

    Returns
    -------
    dict
        ``{"17": PrintedCondition, "19": PrintedCondition}``.

    Raises
    ------
    ParameterError
        If the file is missing, not JSON, or a term is malformed.
    """
    what = "printed conditions file"
    if path is None:
        file = Path(__file__).parent / "data" / "printed_conditions.json"
        raw = json.loads(file.read_text())
    else:
        raw = parse_json(read_text(path, what, kind="JSON"), what, str(path))
    if not isinstance(raw, dict):
        raise ParameterError(
            what, str(path), f"a JSON object with eq17 and eq19 (got a {type(raw).__name__})"
        )
    out = {}
    for eq in ("17", "19"):
        key = f"eq{eq}"
        if key not in raw or not isinstance(raw[key], dict) or "groups" not in raw[key]:
            raise ParameterError(what, str(path), f"an object with {key}.groups")
        out[eq] = _printed_from_dict(eq, raw[key], "" if path is None else str(path))
    return out


@dataclass(frozen=True)
class Discrepancy:
    """One printed term that differs from the derivation.

    Attributes
    ----------
    kind : str
        ``coefficient`` (same monomial, coefficient off by more than the print's
        rounding), ``sign`` (coefficient of the opposite sign), ``wrong_factor`` (one
        factor replaced by another), ``missing_factor`` (the print lacks a factor),
        ``extra_factor`` (the print has a factor too many), ``missing_term`` (a derived
        term absent from the print), ``extra_term`` (a printed term the derivation does
        not have), ``duplicate_term`` (a monomial printed twice).
    printed : Term or None
    derived : Term or None
    """

    kind: str
    printed: Term | None
    derived: Term | None

    def to_dict(self) -> dict:
        """``{"printed": {...} | None, "derived": {...} | None, "kind": ...}``."""
        return {
            "printed": None if self.printed is None else self.printed.to_dict(),
            "derived": None if self.derived is None else self.derived.to_dict(),
            "kind": self.kind,
        }

    def describe(self) -> str:
        """One line for humans."""
        p = "-" if self.printed is None else f"{self.printed.coefficient:+.4g} * {self.printed.monomial}"
        d = "-" if self.derived is None else f"{self.derived.coefficient:+.4g} * {self.derived.monomial}"
        return f"{self.kind}: printed {p}; derived {d}"


def _relation(printed: str, derived: str) -> str | None:
    p, d = set(printed.split("*")), set(derived.split("*"))
    if p < d and len(d) == len(p) + 1:
        return "missing_factor"
    if d < p and len(p) == len(d) + 1:
        return "extra_factor"
    if len(p) == len(d) and len(p ^ d) == 2:
        return "wrong_factor"
    return None


def compare(printed: PrintedCondition, derived: Expansion) -> list[Discrepancy]:
    """Term-by-term comparison of a printed condition with the derived expansion.

    A printed term agrees if the derivation has the same monomial with a coefficient
    within half a unit of the last printed digit. Unmatched printed terms are paired
    with unmatched derived terms of the same coefficient whose monomial differs by one
    factor (wrong, missing or extra); what remains is an extra or a missing term.

    Parameters
    ----------
    printed : PrintedCondition
        The transcription (see :func:`load_printed`).
    derived : Expansion
        The normalised derived expansion (:func:`condition_17` or :func:`condition_19`).

    Returns
    -------
    list of Discrepancy
        Empty if the print agrees term by term.
    """
    d_terms = {t.monomial: t for t in derived.terms}
    used: set[str] = set()
    out: list[Discrepancy] = [
        Discrepancy("duplicate_term", Term(m, float("nan")), None) for m in printed.duplicates
    ]
    left: list[PrintedTerm] = []
    for p in printed.terms:
        d = d_terms.get(p.monomial)
        if d is None:
            left.append(p)
            continue
        used.add(p.monomial)
        if abs(p.coefficient - d.coefficient) <= p.tolerance:
            continue
        kind = "sign" if abs(p.coefficient + d.coefficient) <= p.tolerance else "coefficient"
        out.append(Discrepancy(kind, Term(p.monomial, p.coefficient), d))
    free = [d for m, d in d_terms.items() if m not in used]
    for p in left:
        best = None
        for d in free:
            rel = _relation(p.monomial, d.monomial)
            if rel is not None and abs(p.coefficient - d.coefficient) <= p.tolerance:
                best = (rel, d)
                break
        if best is None:
            out.append(Discrepancy("extra_term", Term(p.monomial, p.coefficient), None))
        else:
            free.remove(best[1])
            out.append(Discrepancy(best[0], Term(p.monomial, p.coefficient), best[1]))
    out += [Discrepancy("missing_term", None, d) for d in free]
    return out


def printed_expansion(printed: PrintedCondition) -> Expansion:
    """The printed condition as an :class:`Expansion` (to evaluate it)."""
    n = 6 if printed.equation == "17" else 4
    d = {parse_monomial(t.monomial)[:n]: t.coefficient for t in printed.terms}
    return from_coefficients(d, n, 0.0, 1.0)


@dataclass(frozen=True)
class ConditionReport:
    """Derived condition, its comparison with the print, and the evidence.

    Attributes
    ----------
    equation : str
    derived : Expansion
    printed : PrintedCondition
    discrepancies : list of Discrepancy
    meanings : dict
    """

    equation: str
    derived: Expansion
    printed: PrintedCondition
    discrepancies: list[Discrepancy] = field(default_factory=list)
    meanings: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The contract of ``tiltcas conditions --json``."""
        norm = NORMALISATION_19 if self.equation == "19" else NORMALISATION_17
        return {
            "equation": self.equation,
            "normalisation": {
                "monomial": norm[0],
                "coefficient": norm[1],
                "raw_coefficient": self.meanings.get("_normaliser", ""),
                "divided_by": self.derived.scale,
                "divided_by_symbolic": self.meanings.get("_divided_by", ""),
            },
            "terms": self.derived.to_dicts(),
            "meanings": {k: v for k, v in self.meanings.items() if not k.startswith("_")},
            "discrepancies": [d.to_dict() for d in self.discrepancies],
            "n_printed_terms": len(self.printed.terms),
            "expansion_residual": self.derived.residual,
        }


def report(
    hover: bool = False,
    vehicle: Vehicle = Vehicle(),
    printed_path: str | Path | None = None,
    meanings: bool = True,
) -> ConditionReport:
    """Derive Condition (17) (or (19)), compare it with the print.

    Parameters
    ----------
    hover : bool
        Condition (19) instead of (17).
    vehicle : Vehicle
    printed_path : str or Path, optional
        Another transcription file (default: the packaged one).
    meanings : bool
        Also derive the symbolic meaning of each coefficient.

    Returns
    -------
    ConditionReport
    """
    eq = "19" if hover else "17"
    derived = condition_19(vehicle) if hover else condition_17(vehicle)
    printed = load_printed(printed_path)[eq]
    mean = coefficient_meanings(vehicle, hover) if meanings else {}
    return ConditionReport(eq, derived, printed, compare(printed, derived), mean)

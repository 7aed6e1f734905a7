"""The derivation checked against the print: Eqs. (10)-(15) errata as claims.

Every printed equation of the FL design that differs from the CasADi derivation becomes a
claims-table row with the evidence of :func:`tiltcas.conditions.errata.model_errata`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from tiltcas.conditions.errata import Erratum, model_errata
from tiltcas.report import StageResult
from tiltcas.report.claims import Claim, ClaimRegistry, first_sentence

__all__ = ["run", "CLAIMS"]

#: The claims of the derivation stage: one per printed equation of the FL design.
CLAIMS = ClaimRegistry("derivation")

#: Equations of the FL design checked against the print (prefix of ``Erratum.equation``).
EQUATIONS: tuple[tuple[str, str], ...] = (
    ("eq10", "Eq. (10)"),
    ("eq11", "Eq. (11)"),
    ("eq12_drift", "Eq. (12)"),
    ("eq15", "Eq. (15)"),
    ("eq2_text", "Eq. (2), text"),
)


def _equation_claim(key: str, prefix: str):
    def claim(errata: list[Erratum]) -> Claim | None:
        e = next((e for e in errata if e.equation.startswith(prefix)), None)
        if e is None:  # model_errata found nothing to report for this equation
            return None
        return Claim(
            claim=f"{e.equation} as printed: {e.printed}",
            source=e.equation,
            ours=e.derived,
            config="CasADi derivation along the controller model (Eqs. (1)-(6), (8))",
            verdict="differs",
            reason=f"{e.kind}: {e.evidence}",
            summary=f"{e.kind}: " + first_sentence(e.evidence, 130),
        )

    claim.__name__ = key
    claim.__doc__ = f"{prefix} as printed against the CasADi derivation."
    return claim


for _key, _prefix in EQUATIONS:
    CLAIMS.register(_equation_claim(_key, _prefix))


def run(out: str | Path = "out", quick: bool = False) -> StageResult:
    """Build the errata of the model and the FL law and write them as JSON.

    Parameters
    ----------
    out : str or Path
        Output directory.
    quick : bool
        Accepted for a uniform interface (this stage is instant).

    Returns
    -------
    StageResult
    """
    t0 = time.perf_counter()
    out = Path(out)
    errata = model_errata()
    data = out / "data" / "errata_model.json"
    data.parent.mkdir(parents=True, exist_ok=True)
    data.write_text(json.dumps([e.to_dict() for e in errata], indent=2))
    claims = CLAIMS.evaluate(errata)
    lines = ["| where | printed | derived | kind |", "|---|---|---|---|"]
    lines += [f"| {e.equation} | {e.printed} | {e.derived} | {e.kind} |" for e in errata]
    md = (
        "tiltcas derives y', y'', y''', Delta and Ma with CasADi; the printed equations are "
        "evaluated beside the derivation (`tiltcas.conditions.errata`). Full list with evidence: "
        "`data/errata_model.json` and docs/errata.md.\n\n" + "\n".join(lines)
    )
    return StageResult(
        "derivation",
        "Derivation vs print: Eqs. (10)-(15)",
        [],
        [data],
        claims,
        md,
        time.perf_counter() - t0,
    )

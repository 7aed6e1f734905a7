"""``tiltcas conditions``: Condition (17) (or (19) with ``--hover``) derived and checked against the print."""

from __future__ import annotations

import argparse

from tiltcas.cli.common import print_json

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``conditions`` command."""
    p = sub.add_parser(
        "conditions",
        help="derive the invertibility condition (17) or (19) and compare it with the print",
        description="Expand det of the matrix of Eq. (18) (CasADi) into monomials of s1..s4, "
        "c1..c4, sphi, cphi, stheta, ctheta, normalised as the paper prints Eq. (17) "
        "(coefficient of c1*c2*c3*s4*stheta = 1) or Eq. (19) (c1*c2*c3*c4 = 4), and list "
        "every printed term that differs.",
    )
    p.add_argument(
        "--hover",
        action="store_true",
        help="Condition (19): phi = theta = 0 (Eqs. (20), (21)) (default: off, Condition (17))",
    )
    p.add_argument(
        "--printed",
        metavar="FILE",
        help="transcription to compare with (default: tiltcas/conditions/data/printed_conditions.json)",
    )
    p.add_argument(
        "--no-meanings",
        action="store_true",
        help="skip the symbolic meaning of the coefficients (faster) (default: off)",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON (default: text)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``tiltcas conditions``."""
    from tiltcas.conditions.derived import identity_check
    from tiltcas.conditions.printed import report

    rep = report(hover=args.hover, printed_path=args.printed, meanings=not args.no_meanings)
    if args.json:
        out = rep.to_dict()
        out["identity"] = identity_check(n_points=20).to_dict()
        print_json(out)
        return 0
    d = rep.to_dict()
    norm = d["normalisation"]
    print(
        f"Condition ({rep.equation}) derived from det of Eq. (18), {len(d['terms'])} terms, "
        f"normalised by {norm['divided_by']:.6e}"
        + (f" = {norm['divided_by_symbolic']}" if norm["divided_by_symbolic"] else "")
        + ":"
    )
    for t in d["terms"]:
        meaning = d["meanings"].get(t["monomial"], "")
        print(f"  {t['coefficient']:+.4f} * {t['monomial']}" + (f"    [{meaning}]" if meaning else ""))
    if d["meanings"]:
        print("  (rho = L*Kf/Km)")
    print(f"{len(rep.discrepancies)} discrepancies with the print ({d['n_printed_terms']} printed terms):")
    for disc in rep.discrepancies:
        print("  " + disc.describe())
    return 0

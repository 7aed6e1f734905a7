r"""Claims of the paper as a registry: one small function per claim, a stage is a list of them.

A *claim* is one statement of the paper (or of this project's documentation) set beside
what we compute. Each claim is produced by a small function that takes the numbers a
stage computed (its *context*, any object the stage chooses) and returns a
:class:`Claim` whose ``ours``, ``verdict``, ``reason`` and ``summary`` are built from
those numbers: no fixed wording that would stay the same if the result changed.

Verdict rule for claims checked in several configurations
----------------------------------------------------------
When one statement is checked in several configurations (start, gains, flight time,
integrator ...), they are *sub-rows of one claim*, never separate claims, so the counts
of the report are counts of claims. The claim's verdict is the verdict on the
**paper's configuration** (the ``primary`` sub-row, by default the first); the other
configurations keep their own verdicts as sub-rows and never change the claim's verdict.
:meth:`Claim.from_configurations` applies this rule.

Adding claims (the API for new capabilities)
--------------------------------------------
A new capability adds claims by adding entries; nothing else in the report changes::

    # tiltcas/experiments/my_stage.py
    from tiltcas.report.claims import Claim, ClaimRegistry, Configuration, StageResult

    CLAIMS = ClaimRegistry("my_stage")

    @CLAIMS.register
    def hover_is_held(ctx) -> Claim:
        err = ctx.hover_error  # computed once by run() below
        ok = err < 1e-3
        return Claim(
            claim="The vehicle holds hover",
            source="Section 6.1",
            ours=f"max position error {err:.2e} m",
            config=ctx.label,
            verdict="reproduced" if ok else "differs",
            reason="" if ok else f"the error {err:.2e} m exceeds 1e-3 m",
            summary=f"hover error {err:.1e} m",
        )

    def run(out, quick=False) -> StageResult:
        ctx = ...  # simulate, draw figures, write data
        return StageResult("my_stage", "Title", figures, data, CLAIMS.evaluate(ctx), markdown, secs)

and add ``"my_stage"`` to :data:`tiltcas.experiments.STAGES`. A claim function's name
is its ``key`` (a stable identifier in ``claims.json``) unless the Claim sets one; a
function returns None when the run did not compute what it needs.
Claims checked in several configurations return
``Claim.from_configurations(..., configurations=[Configuration(...), ...])``.
Text may contain LaTeX between single dollars (``$c_\theta$``): the HTML report renders
it as MathML, offline. :class:`Claim` and :class:`StageResult` are also importable from
:mod:`tiltcas.report`.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

__all__ = [
    "VERDICTS",
    "Configuration",
    "Claim",
    "ClaimRegistry",
    "StageResult",
    "count_verdicts",
    "first_sentence",
]

#: Allowed verdicts of a claim and of each of its configurations.
VERDICTS: tuple[str, ...] = ("reproduced", "differs")


def _check_verdict(what: str, verdict: str, reason: str) -> None:
    if verdict not in VERDICTS:
        raise ValueError(f"{what}: verdict = {verdict!r}, expected one of {VERDICTS}")
    if verdict == "differs" and not reason.strip():
        raise ValueError(f"{what} differs but gives no reason")


#: The end of a sentence: a period or semicolon after a word, a number or a bracket, not
#: after an abbreviation of the paper's (Eq., Eqs., Fig., Figs., e.g., i.e., vs.).
_SENTENCE_END = re.compile(
    r"(?<!\bEq)(?<!\bEqs)(?<!\bFig)(?<!\bFigs)(?<!\be\.g)(?<!\bi\.e)(?<!\bvs)(?<=[A-Za-z0-9)\]%])[.;](\s|$)"
)


def first_sentence(text: str, limit: int = 160) -> str:
    """The first sentence of ``text`` (up to ``limit`` characters, cut at a word).

    Parameters
    ----------
    text : str
    limit : int
        Longest result, characters (an ellipsis marks a cut).

    Returns
    -------
    str
    """
    text = " ".join(text.split())
    m = _SENTENCE_END.search(text)
    s = text[: m.start() + 1].rstrip(".;") if m else text
    if len(s) <= limit:
        return s
    cut = s[:limit].rsplit(" ", 1)[0]
    return cut.rstrip(",;:") + " ..."


@dataclass(frozen=True)
class Configuration:
    """One configuration of a claim (a sub-row of the claims table).

    Attributes
    ----------
    name : str
        Short name (``"paper"``, ``"paper-hurwitz"``, ``"perturbed start"`` ...).
    ours : str
        What we measured in this configuration.
    config : str
        How (start, gains, resolution, integrator ...).
    verdict : str
        ``"reproduced"`` or ``"differs"``, in this configuration.
    reason : str
        Why it differs (required for ``"differs"``), from the numbers.
    """

    name: str
    ours: str
    config: str
    verdict: str
    reason: str = ""

    def __post_init__(self) -> None:
        _check_verdict(f"configuration {self.name!r}", self.verdict, self.reason)


@dataclass(frozen=True)
class Claim:
    """One claim of the paper beside our numbers (one row of the headline table).

    Attributes
    ----------
    claim : str
        What the paper says.
    source : str
        Where (section, equation or figure).
    ours : str
        What we measured (in the paper's configuration).
    config : str
        The configuration that produced our number.
    verdict : str
        ``"reproduced"`` or ``"differs"``: the verdict on the paper's configuration.
    reason : str
        Why it differs (required for ``"differs"``): typo in the print, ambiguity,
        modelling choice, or genuine disagreement, with the evidence.
    summary : str
        One line for the headline table, built from the numbers (default: the first
        sentence of ``reason`` for a claim that differs, of ``ours`` otherwise).
    key : str
        Stable identifier (default: the name of the claim function in its registry).
    configurations : tuple of Configuration
        The configurations in which the claim was checked, the paper's first; empty
        when there is only one.
    numbers : dict
        Machine-readable numbers behind the verdict (JSON-ready), for tests and tools.
    """

    claim: str
    source: str
    ours: str
    config: str
    verdict: str
    reason: str = ""
    summary: str = ""
    key: str = ""
    configurations: tuple[Configuration, ...] = ()
    numbers: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        _check_verdict(f"claim {self.claim!r}", self.verdict, self.reason)
        if not all(isinstance(c, Configuration) for c in self.configurations):
            raise TypeError(f"claim {self.claim!r}: configurations must be Configuration objects")
        object.__setattr__(self, "configurations", tuple(self.configurations))

    @property
    def headline(self) -> str:
        """The one-line reason of the headline table (``summary``, or a first sentence)."""
        if self.summary:
            return self.summary
        return first_sentence(self.reason if self.verdict == "differs" else self.ours)

    @classmethod
    def from_configurations(
        cls,
        claim: str,
        source: str,
        configurations: Sequence[Configuration],
        primary: str | None = None,
        summary: str = "",
        key: str = "",
        numbers: dict[str, Any] | None = None,
    ) -> Claim:
        """One claim checked in several configurations; its verdict is the primary one's.

        Parameters
        ----------
        claim, source : str
            As in :class:`Claim`.
        configurations : sequence of Configuration
            Every configuration checked (at least one).
        primary : str, optional
            Name of the paper's configuration (default: the first).
        numbers : dict, optional
            As in :class:`Claim`.
        summary, key : str
            As in :class:`Claim`; the summary defaults to the primary's first sentence
            followed by the verdicts of the other configurations.

        Returns
        -------
        Claim
            ``ours``, ``config``, ``verdict`` and ``reason`` of the primary configuration,
            every configuration (primary first) in ``configurations``.
        """
        configurations = list(configurations)
        if not configurations:
            raise ValueError(f"claim {claim!r}: no configuration given")
        names = [c.name for c in configurations]
        if primary is None:
            primary = names[0]
        if primary not in names:
            raise ValueError(f"claim {claim!r}: primary = {primary!r}, expected one of {names}")
        p = configurations[names.index(primary)]
        rest = [c for c in configurations if c is not p]
        if not summary:
            head = first_sentence(p.reason if p.verdict == "differs" else p.ours, 110)
            others = ", ".join(f"{c.name}: {c.verdict}" for c in rest)
            summary = head + (f" (other configurations: {others})" if others else "")
        return cls(
            claim=claim,
            source=source,
            ours=p.ours,
            config=f"{p.name}: {p.config}",
            verdict=p.verdict,
            reason=p.reason,
            summary=summary,
            key=key,
            configurations=(p, *rest),
            numbers=dict(numbers or {}),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the keys of ``claims.json``, plus ``headline``)."""
        d = asdict(self)
        d["numbers"] = _jsonable(self.numbers)
        d["headline"] = self.headline
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Claim:
        """Inverse of :meth:`to_dict` (unknown keys, such as ``headline``, are ignored)."""
        known = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in d.items() if k in known}
        kw["configurations"] = tuple(Configuration(**c) for c in kw.get("configurations", ()))
        return cls(**kw)


def _jsonable(v: Any) -> Any:
    """Plain Python of ``v`` (numpy scalars and arrays, tuples) for ``json.dumps``."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "tolist"):  # numpy scalar or array
        return v.tolist()
    return v


ClaimFunction = Callable[[Any], "Claim | None"]


class ClaimRegistry:
    """The claims of one stage: an ordered list of claim functions.

    Parameters
    ----------
    stage : str
        Stage name (module name in :mod:`tiltcas.experiments`).
    """

    def __init__(self, stage: str) -> None:
        self.stage = stage
        self._functions: list[ClaimFunction] = []

    def register(self, fn: ClaimFunction) -> ClaimFunction:
        """Add a claim function (usable as a decorator); returns it unchanged."""
        if any(f.__name__ == fn.__name__ for f in self._functions):
            raise ValueError(f"stage {self.stage!r}: claim {fn.__name__!r} registered twice")
        self._functions.append(fn)
        return fn

    @property
    def keys(self) -> tuple[str, ...]:
        """Names of the registered claim functions, in order."""
        return tuple(f.__name__ for f in self._functions)

    def __len__(self) -> int:
        return len(self._functions)

    def __iter__(self):
        return iter(self._functions)

    def evaluate(self, context: Any, only: Iterable[str] | None = None) -> list[Claim]:
        """Call every claim function on ``context``, in order.

        Parameters
        ----------
        context : object
            What the stage computed (passed unchanged to every function).
        only : iterable of str, optional
            Keys of the functions to call (default: all).

        Returns
        -------
        list of Claim
            Each with its ``key`` set (the function's name unless it set one). A function
            that returns None (the stage did not compute what it needs, e.g. a subset of
            configurations was run) contributes no claim.
        """
        wanted = None if only is None else set(only)
        if wanted is not None and not wanted <= set(self.keys):
            raise ValueError(f"stage {self.stage!r}: unknown claims {sorted(wanted - set(self.keys))}")
        out = []
        for fn in self._functions:
            if wanted is not None and fn.__name__ not in wanted:
                continue
            c = fn(context)
            if c is None:  # the stage did not compute what this claim needs (e.g. --only)
                continue
            if not isinstance(c, Claim):
                raise TypeError(f"claim function {fn.__name__!r} returned {type(c).__name__}, not a Claim")
            out.append(c if c.key else replace(c, key=fn.__name__))
        return out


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
        The stage's claims (normally ``registry.evaluate(context)``).
    markdown : str
        Body of the report section (Markdown; figures referenced relative to the
        output directory; LaTeX between single dollars).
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


def count_verdicts(claims: Iterable[Claim]) -> dict[str, int]:
    """Number of claims per verdict (claims, not configurations).

    Parameters
    ----------
    claims : iterable of Claim

    Returns
    -------
    dict
        ``{"claims": n, "reproduced": r, "differs": d}``.
    """
    claims = list(claims)
    return {"claims": len(claims), **{v: sum(c.verdict == v for c in claims) for v in VERDICTS}}

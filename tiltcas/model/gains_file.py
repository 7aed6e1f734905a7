"""Gains files: a law and its gains, written by ``tiltcas tune`` and read with ``--gains FILE``.

The layout (TOML or JSON, chosen by the suffix)::

    [law]
    name = "integral"          # paper | integral | indi
    ki = [1.0, 1.0, 1.0, 1.0]  # integral law: phi, theta, psi, Z
    # cutoff_hz = 5.0, damping = 0.7071  (indi law)

    [gains]                    # the PD of Eqs. (14)-(15) (the fields of Gains)
    kp1 = [4.0, 4.0, 4.0]
    kp2 = [6.0, 6.0, 6.0]
    kp3 = [4.0, 4.0, 4.0]
    kpz1 = 4.0
    kpz2 = 6.0
    kpz3 = 4.0

    [tune]                     # optional: how the gains were chosen (not read back)

Every gain must be finite and >= 0; unknown sections or keys, and lists of the wrong
length, are refused with the file, the key and the value named.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

from tiltcas.errors import ParameterError
from tiltcas.inputs import parse_json, parse_toml, read_text
from tiltcas.model.laws import ControlLaw, law_from_mapping
from tiltcas.model.params import Gains

__all__ = ["gains_file_dict", "gains_from_dict", "load_gains", "gains_file_text"]

_VECTORS = ("kp1", "kp2", "kp3")
_SCALARS = ("kpz1", "kpz2", "kpz3")


def _gain(source: str, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{source}: {key}", value, "a number >= 0")
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise ParameterError(f"{source}: {key}", value, "a finite gain >= 0")
    return v


def gains_file_dict(law: ControlLaw, gains: Gains, tune: Mapping | None = None) -> dict:
    """The layout of a gains file for a law and its gains (``tune``: optional provenance)."""
    out = {
        "law": law.to_dict(),
        "gains": {
            **{k: [float(v) for v in getattr(gains, k)] for k in _VECTORS},
            **{k: float(getattr(gains, k)) for k in _SCALARS},
        },
    }
    if tune:
        out["tune"] = json.loads(json.dumps(dict(tune)))
    return out


def gains_from_dict(data: object, source: str = "gains") -> tuple[ControlLaw, Gains]:
    """Validate the layout of :func:`gains_file_dict` and build the law and the gains.

    Raises
    ------
    ParameterError
        On an unknown section or key, a wrong shape, or a gain that is negative, NaN or
        infinite.
    """
    if not isinstance(data, Mapping):
        raise ParameterError(source, type(data).__name__, "a table with sections law and gains")
    for k in data:
        if k not in ("law", "gains", "tune"):
            raise ParameterError(f"{source}: section", k, "one of gains, law, tune")
    law_t = data.get("law", {})
    if not isinstance(law_t, Mapping):
        raise ParameterError(f"{source}: law", law_t, "a table")
    if "ki" in law_t:
        ki = law_t["ki"]
        if not isinstance(ki, list) or len(ki) != 4:
            raise ParameterError(f"{source}: law.ki", ki, "a list of 4 integral gains (phi, theta, psi, Z)")
        law_t = {**law_t, "ki": [_gain(source, f"law.ki[{i}]", v) for i, v in enumerate(ki)]}
    for k in ("cutoff_hz", "damping"):
        if k in law_t:
            _gain(source, f"law.{k}", law_t[k])
    law = law_from_mapping(law_t, source)
    g_t = data.get("gains", {})
    if not isinstance(g_t, Mapping):
        raise ParameterError(f"{source}: gains", g_t, "a table")
    kwargs: dict = {}
    for k, v in g_t.items():
        if k in _VECTORS:
            if not isinstance(v, list) or len(v) != 3:
                raise ParameterError(f"{source}: gains.{k}", v, "a list of 3 gains (phi, theta, psi)")
            kwargs[k] = tuple(_gain(source, f"gains.{k}[{i}]", x) for i, x in enumerate(v))
        elif k in _SCALARS:
            kwargs[k] = _gain(source, f"gains.{k}", v)
        else:
            raise ParameterError(f"{source}: gains key", k, "one of " + ", ".join(_VECTORS + _SCALARS))
    return law, Gains(**kwargs)


def load_gains(path: str | Path) -> tuple[ControlLaw, Gains]:
    """Read a gains file (``.toml`` or ``.json``), validated (see the module docs)."""
    p = Path(path)
    if p.suffix.lower() not in (".toml", ".json"):
        raise ParameterError("gains", str(path), "a .toml or .json file")
    text = read_text(p, "gains")
    data = (
        parse_json(text, "gains", str(path))
        if p.suffix.lower() == ".json"
        else parse_toml(text, "gains", str(path))
    )
    return gains_from_dict(data, str(path))


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def gains_file_text(data: Mapping, suffix: str) -> str:
    """The text of a gains file: JSON for ``.json``, else TOML (flat tables of numbers and lists)."""
    if suffix.lower() == ".json":
        return json.dumps(data, indent=2) + "\n"
    lines: list[str] = []
    for section, table in data.items():
        lines.append(f"[{section}]")
        for k, v in table.items():
            if isinstance(v, Mapping):  # one level of nesting (tune.criterion): inline JSON as a string
                v = json.dumps(v, sort_keys=True)
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)

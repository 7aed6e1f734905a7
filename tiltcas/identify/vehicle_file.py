"""The identified vehicle as a vehicle file with an ``uncertainty`` section, and its spread.

:func:`identified_spec` turns an :class:`~tiltcas.identify.estimate.Identification` into a
:class:`~tiltcas.flight.vehicles.VehicleSpec`: the nominal vehicle is the estimate
(m, L, g, I_B, K_f, K_m), the plant is the identified plant model with the estimated
rotor inertia and the centre-of-mass offset as ``plant.param_error.com_*`` (in units of
L: the law of Eqs. (9)-(15) does not know the offset, the plant that flies does).
:func:`vehicle_file_data` adds the section ``uncertainty``: per estimated parameter its
value, unit, standard deviation and 95 % interval, the correlation matrix and how they
were obtained. :meth:`VehicleSpec.from_dict` accepts the file back (and ignores the
section); :func:`read_uncertainty` reads it.

For the robust atlas (:mod:`tiltcas.sweep.robust`): :func:`spread_from_uncertainty` gives
the :class:`~tiltcas.flight.vehicles.Spread` whose box is the 95 % intervals
(half-width 1.96 sigma, relative to the nominal value; com_* in units of L), and
:func:`variants_from_uncertainty` draws correlated Gaussian plant variants from the
covariance (relative errors, as :class:`~tiltcas.flight.vehicles.ParameterErrors`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import ParameterErrors, PlantOptions, Spread, VehicleSpec
from tiltcas.identify.model import UNITS
from tiltcas.inputs import parse_json, parse_toml, read_text
from tiltcas.model.params import Vehicle

__all__ = [
    "identified_spec",
    "vehicle_file_data",
    "to_toml",
    "vehicle_file_text",
    "read_uncertainty",
    "spread_from_uncertainty",
    "variants_from_uncertainty",
]

_Z95 = 1.959963984540054
#: Estimator parameter -> key of tiltcas.flight.vehicles.ERROR_KEYS (Jr has none).
_ERROR_KEY = {k: k for k in ("m", "Kf", "Km", "L", "Ixx", "Iyy", "Izz", "com_x", "com_y", "com_z")}


def identified_spec(ident, g: float = 9.8) -> VehicleSpec:
    """The vehicle spec of an identification (module docstring)."""
    v = ident.values
    vehicle = Vehicle(m=v["m"], L=v["L"], g=g, inertia=(v["Ixx"], v["Iyy"], v["Izz"]), Kf=v["Kf"], Km=v["Km"])
    com = {k: v[k] / v["L"] for k in ("com_x", "com_y", "com_z") if v[k] != 0.0}
    plant = PlantOptions(
        ident.settings.plant, rotor_inertia=max(0.0, v["Jr"]), errors=ParameterErrors(tuple(com.items()))
    )
    return VehicleSpec(vehicle, plant, ident.settings.plant)


def vehicle_file_data(ident, g: float = 9.8) -> dict:
    """The vehicle-file layout of :meth:`VehicleSpec.to_dict` plus the ``uncertainty`` section."""
    data = identified_spec(ident, g).to_dict()
    unc: dict = {
        "method": "output error on segments of "
        f"{ident.settings.horizon:g} s after an equation-error start (tiltcas identify)",
        "covariance": ident.settings.covariance,
        "confidence": 0.95,
        "known": dict(ident.known),
    }
    for k in ident.free:
        lo, hi = ident.interval(k)
        unc[k] = {"value": ident.values[k], "unit": UNITS[k], "std": ident.std[k], "low95": lo, "high95": hi}
    unc["correlation"] = {"names": list(ident.free), "matrix": np.round(ident.correlation(), 8).tolist()}
    data["uncertainty"] = unc
    return data


def _toml_value(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if not math.isfinite(x):
            raise ParameterError("vehicle file", x, "finite numbers")
        return repr(x)
    if isinstance(x, str):
        return json.dumps(x)
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in x) + "]"
    raise ParameterError("vehicle file", type(x).__name__, "numbers, strings and lists")


def to_toml(data: Mapping, prefix: str = "") -> str:
    """TOML text of nested tables of numbers, strings, booleans and lists (None entries left out)."""
    lines, tables = [], []
    for k, v in data.items():
        if v is None:
            continue
        if isinstance(v, Mapping):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = []
    if lines or prefix:
        if prefix:
            out.append(f"[{prefix}]")
        out.extend(lines)
        out.append("")
    for k, v in tables:
        out.append(to_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out)


def vehicle_file_text(ident, path: str | Path, g: float = 9.8) -> str:
    """The vehicle file's text: JSON for a ``.json`` path, else TOML."""
    data = vehicle_file_data(ident, g)
    if str(path).lower().endswith(".json"):
        return json.dumps(data, indent=2) + "\n"
    head = "# tiltcas vehicle file identified from a flight log (tiltcas identify)\n"
    return head + to_toml(data)


def read_uncertainty(path: str | Path) -> dict:
    """The ``uncertainty`` section of a vehicle file (and the nominal values it refers to).

    Returns
    -------
    dict
        ``{"spec": VehicleSpec, "names": [...], "value": ndarray, "std": ndarray, "correlation": ndarray}``.

    Raises
    ------
    ParameterError
        No ``uncertainty`` section, or one that is not of :func:`vehicle_file_data`'s layout.
    """
    p = Path(path)
    text = read_text(p, "vehicle")
    data = (
        parse_json(text, "vehicle", str(p))
        if p.suffix.lower() == ".json"
        else parse_toml(text, "vehicle", str(p))
    )
    spec = VehicleSpec.from_dict(data, source=str(p))
    unc = data.get("uncertainty") if isinstance(data, Mapping) else None
    if not isinstance(unc, Mapping):
        raise ParameterError(
            f"{p}: uncertainty", None, "an [uncertainty] section (a file written by tiltcas identify)"
        )
    try:
        corr = unc["correlation"]
        names = [str(n) for n in corr["names"]]
        R = np.asarray(corr["matrix"], float)
        value = np.array([float(unc[n]["value"]) for n in names])
        std = np.array([float(unc[n]["std"]) for n in names])
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterError(
            f"{p}: uncertainty", str(exc), "value and std per parameter and a correlation table"
        ) from None
    if R.shape != (len(names), len(names)) or not np.all(np.isfinite(R)) or np.any(std < 0):
        raise ParameterError(
            f"{p}: uncertainty.correlation", R.shape, f"a {len(names)}x{len(names)} finite matrix"
        )
    return {"spec": spec, "names": names, "value": value, "std": std, "correlation": R}


def _relative(u: dict) -> tuple[list[str], np.ndarray, list[str]]:
    """Keys of ERROR_KEYS, relative standard deviations (com_*: units of L), skipped names."""
    L = u["spec"].vehicle.L
    keys, rel, skipped = [], [], []
    for n, v, s in zip(u["names"], u["value"], u["std"], strict=True):
        if n not in _ERROR_KEY:
            skipped.append(n)
            continue
        keys.append(_ERROR_KEY[n])
        rel.append(s / L if n.startswith("com") else s / abs(v))
    return keys, np.array(rel), skipped


def spread_from_uncertainty(path: str | Path, width: float = _Z95) -> tuple[Spread, list[str]]:
    """The robust atlas's Spread of a vehicle file: half-width ``width`` sigma per parameter.

    Returns
    -------
    (Spread, skipped)
        ``skipped``: estimated parameters the Spread has no key for (Jr).

    Raises
    ------
    ParameterError
        A half-width of 100 % or more (the variants would not exist).
    """
    u = read_uncertainty(path)
    keys, rel, skipped = _relative(u)
    vals = tuple((k, float(width * r)) for k, r in zip(keys, rel, strict=True) if r > 0)
    return Spread(vals), skipped


def variants_from_uncertainty(
    path: str | Path, n: int, seed: int = 0, exclude: tuple[str, ...] = ()
) -> list[ParameterErrors]:
    """N plant variants drawn from the file's Gaussian (mean 0, the covariance in relative terms).

    Each variant's errors are added to the file's own ``plant.param_error`` (the identified
    centre-of-mass offset); draws are seeded (:func:`numpy.random.default_rng`). Parameters
    named in ``exclude`` are neither drawn (their marginal is dropped from the Gaussian) nor
    taken from the file's ``param_error``.
    """
    if isinstance(n, bool) or int(n) != n or not 1 <= n <= 4096:
        raise ParameterError("robust", n, "a number of variants in [1, 4096]")
    u = read_uncertainty(path)
    keys, rel, _ = _relative(u)
    keep = [i for i, k in enumerate(keys) if k not in exclude]
    keys, rel = [keys[i] for i in keep], rel[keep]
    idx = [u["names"].index(k) for k in keys]
    R = u["correlation"][np.ix_(idx, idx)]
    cov = R * np.outer(rel, rel)
    rng = np.random.default_rng(int(seed))
    draws = rng.multivariate_normal(np.zeros(len(keys)), cov, size=int(n), method="eigh")
    base = {k: v for k, v in u["spec"].plant.errors.values if k not in exclude}
    out = []
    for row in draws:
        e = dict(base)
        for k, d in zip(keys, row, strict=True):
            e[k] = e.get(k, 0.0) + float(d)
        out.append(ParameterErrors(tuple(e.items())))
    return out

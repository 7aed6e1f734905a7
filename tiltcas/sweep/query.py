"""Queries of a 4-D gait atlas (:mod:`tiltcas.sweep.atlas4d`): admissible gaits, margins, neighbours.

A gait of the atlas is *admissible* when its flight is stable under the one criterion
of :mod:`tiltcas.flight.stability` and its hover trim is not singular (Condition (19)). Its
*margin* is the Euclidean distance in gait space (rad) to the nearest cell of the grid
that is not admissible (unstable, or singular), computed exactly on the grid with
:func:`scipy.ndimage.distance_transform_edt`; where the box of the atlas ends closer
than any such cell, the margin is the distance to the first grid point outside the box
and is flagged ``margin_bound = "box"`` (a lower bound: nothing is known beyond).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tiltcas.budget import BASE_BYTES, Estimate, check
from tiltcas.errors import ParameterError

__all__ = ["AtlasData", "load_atlas", "QueryResult", "query"]


@dataclass(frozen=True)
class AtlasData:
    """The cells of an atlas as 4-D arrays indexed ``[i1, i2, i3, i4]``.

    Attributes
    ----------
    directory : pathlib.Path
    manifest : dict
        The ``atlas4d.json``.
    axes : tuple of 4 ndarray
        Grid values, rad.
    known : ndarray of bool
        Cells whose tile has been computed.
    stable, singular : ndarray of bool
        Verdict of the flight; hover trim singular (Condition (19)).
    cause : ndarray of int
        Index into ``causes`` (``causes[0] == "stable"``; unknown cells: -1).
    causes : tuple of str
    trim_varpi : ndarray (..., 4)
        Hover trim propeller speeds, rad/s.
    """

    directory: Path
    manifest: dict
    axes: tuple[np.ndarray, ...]
    known: np.ndarray
    stable: np.ndarray
    singular: np.ndarray
    cause: np.ndarray
    causes: tuple[str, ...]
    trim_varpi: np.ndarray
    _margin: list = field(default_factory=list, repr=False, compare=False)

    @property
    def resolution(self) -> float:
        """Grid step, rad."""
        return float(self.manifest["grid"]["resolution"])

    @property
    def admissible(self) -> np.ndarray:
        """Stable and not singular (known cells only)."""
        return self.known & self.stable & ~self.singular

    @property
    def complete(self) -> bool:
        """Whether every tile has been computed."""
        return bool(self.known.all())

    def margins(self) -> tuple[np.ndarray, np.ndarray]:
        """Margin of every cell (rad; 0 where not admissible) and whether the box bounds it."""
        if not self._margin:
            from scipy import ndimage

            bad = self.known & ~(self.stable & ~self.singular)
            r = self.resolution
            if bad.any():
                d_fail = ndimage.distance_transform_edt(~bad) * r
            else:
                d_fail = np.full(bad.shape, np.inf)
            d_edge = np.full(bad.shape, np.inf)
            for a, n in enumerate(bad.shape):
                i = np.arange(n)
                e = (np.minimum(i, n - 1 - i) + 1) * r
                shape = [1, 1, 1, 1]
                shape[a] = n
                d_edge = np.minimum(d_edge, e.reshape(shape))
            margin = np.where(self.admissible, np.minimum(d_fail, d_edge), 0.0)
            self._margin.extend([margin, self.admissible & (d_edge < d_fail)])
        return self._margin[0], self._margin[1]

    def cell_of(self, gait: Sequence[float], what: str = "gait") -> tuple[int, int, int, int]:
        """Index of the grid cell nearest to a gait inside the box."""
        g = _gait(gait, what)
        box = self.manifest["grid"]["box"]
        r = self.resolution
        idx = []
        for a in range(4):
            lo, hi = box[2 * a], box[2 * a + 1]
            if not (lo - r / 2 <= g[a] <= hi + r / 2):
                raise ParameterError(
                    f"{what}[{a}]", g[a], f"alpha{a + 1} within the atlas box [{lo:g}, {hi:g}]"
                )
            idx.append(int(np.argmin(np.abs(self.axes[a] - g[a]))))
        return tuple(idx)  # type: ignore[return-value]

    def neighbour_causes(self, cell: Sequence[int]) -> dict[str, int]:
        """Verdicts of the 8 face neighbours of a cell (``"stable"``, a cause, or ``"singular"``)."""
        out: Counter = Counter()
        for a in range(4):
            for s in (-1, 1):
                c = list(cell)
                c[a] += s
                if not 0 <= c[a] < self.known.shape[a]:
                    out["outside_box"] += 1
                    continue
                t = tuple(c)
                if not self.known[t]:
                    out["not_computed"] += 1
                elif self.singular[t] and self.stable[t]:
                    out["singular"] += 1
                else:
                    out[self.causes[self.cause[t]]] += 1
        return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def _gait(g: Sequence[float] | None, what: str) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in g)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ParameterError(what, g, "4 tilt angles, rad") from None
    if len(v) != 4 or not all(math.isfinite(x) for x in v):
        raise ParameterError(what, g, "4 finite tilt angles, rad")
    return v


#: Memory of one grid cell of a loaded atlas and its margins, bytes (arrays of
#: :class:`AtlasData`, 4 trim speeds, the distance transforms and their temporaries).
CELL_BYTES: int = 160


def _manifest_grid(d: Path, info: dict):
    """The grid of a manifest, or an :class:`AtlasDirectoryError` naming the file."""
    from tiltcas.sweep.atlas4d import AtlasDirectoryError, Grid4D

    g = info.get("grid")
    if not isinstance(g, dict) or "resolution" not in g or not isinstance(g.get("box"), list):
        raise AtlasDirectoryError(
            f"{d / 'atlas4d.json'}: grid = {g!r} is not allowed: expected an object with resolution and box"
        )
    try:
        return Grid4D(g["resolution"], tuple(g["box"]))
    except ParameterError as exc:
        raise AtlasDirectoryError(f"{d / 'atlas4d.json'}: grid.{exc}") from None


def _table_problem(t, shape: tuple[int, ...]) -> str | None:
    """What is wrong with a table of tile rows (types, nulls, indices outside the grid), or None."""
    import pyarrow as pa

    kinds = {"stable": pa.types.is_boolean, "singular": pa.types.is_boolean, "cause": pa.types.is_string}
    for name in t.column_names:
        typ = t.schema.field(name).type
        ok = kinds.get(name, pa.types.is_integer if name[0] == "i" else pa.types.is_floating)(typ)
        if not ok:
            return f"column {name} is of type {typ}"
        if t[name].null_count:
            return f"column {name} has {t[name].null_count} missing values"
    for a, c in enumerate(("i1", "i2", "i3", "i4")):
        if c in t.column_names and t.num_rows:
            v = np.asarray(t[c].to_numpy())
            lo, hi = int(v.min()), int(v.max())
            if lo < 0 or hi >= shape[a]:
                return f"index {c} = {lo if lo < 0 else hi} outside the grid (0 .. {shape[a] - 1})"
    return None


def _bad_tile(data: Path, cols: list[str], shape: tuple[int, ...]) -> str | None:
    """The first tile file that is not a tile of this atlas, and why (None if none is found)."""
    import pyarrow.parquet as pq

    files = sorted(p for p in data.rglob("*") if p.is_file() and not p.name.startswith((".", "_")))
    for path in files:
        try:
            t = pq.read_table(path, columns=[c for c in cols if c != "i1"], partitioning=None)
        except Exception as exc:  # noqa: BLE001 - any reader error means: not a tile
            return f"{path} is not a tile of a 4-D atlas ({str(exc).splitlines()[0]})"
        problem = _table_problem(t, (1, *shape[1:]))
        part = path.parent.name.partition("=")
        if problem is None and (part[0] != "i1" or not part[2].isdigit() or int(part[2]) >= shape[0]):
            problem = f"folder {path.parent.name} is not i1=<index 0 .. {shape[0] - 1}>"
        if problem is not None:
            return f"{path} is not a tile of this 4-D atlas: {problem}"
    return None


def load_atlas(directory: str | Path, memory_limit: int | None = None) -> AtlasData:
    """Read an atlas directory into 4-D arrays (the columns a query needs).

    Parameters
    ----------
    directory : path
    memory_limit : int, optional
        Largest memory of the arrays, bytes (default :func:`tiltcas.budget.default_memory_limit`).

    Raises
    ------
    AtlasDirectoryError
        If the directory holds no 4-D atlas, its manifest has no valid grid, or a tile
        is not a tile of it (unreadable, a column missing or of another type, an index
        outside the grid); the message names the file.
    BudgetError
        If the atlas's arrays would not fit in ``memory_limit``.
    """
    import pyarrow as pa
    import pyarrow.dataset as ds

    from tiltcas.sweep.atlas4d import AtlasDirectoryError, read_manifest

    d = Path(directory)
    info = read_manifest(d)
    grid = _manifest_grid(d, info)
    shape = grid.shape
    check(
        Estimate(f"query of a 4-D atlas of {grid.size} cells", 0, int(BASE_BYTES + grid.size * CELL_BYTES)),
        memory_limit=memory_limit,
    )
    known = np.zeros(shape, bool)
    stable = np.zeros(shape, bool)
    singular = np.zeros(shape, bool)
    cause = np.full(shape, -1, np.int16)
    trim = np.full((*shape, 4), np.nan)
    causes = ["stable"]
    if (d / "data").is_dir():
        cols = ["i1", "i2", "i3", "i4", "stable", "cause", "singular"] + [
            f"trim_varpi{k}" for k in range(1, 5)
        ]
        try:
            t = ds.dataset(d / "data", format="parquet", partitioning="hive").to_table(columns=cols)
            problem = _table_problem(t, shape)
        except (pa.ArrowException, OSError, ValueError) as exc:
            problem = str(exc).splitlines()[0]
        if problem is not None:
            raise AtlasDirectoryError(_bad_tile(d / "data", cols, shape) or f"{d / 'data'}: {problem}")
        if t.num_rows:
            idx = tuple(np.asarray(t[c].to_numpy(), dtype=np.int64) for c in ("i1", "i2", "i3", "i4"))
            known[idx] = True
            stable[idx] = t["stable"].to_numpy()
            singular[idx] = t["singular"].to_numpy()
            names = np.asarray(t["cause"].to_numpy(zero_copy_only=False), dtype=object)
            names = np.where(names == "", "stable", names)
            uniq = sorted(set(names) - {"stable"})
            causes += uniq
            code = {c: i for i, c in enumerate(causes)}
            cause[idx] = np.array([code[c] for c in names], dtype=np.int16)
            for k in range(4):
                trim[(*idx, np.full(idx[0].size, k))] = t[f"trim_varpi{k + 1}"].to_numpy()
    return AtlasData(d, info, grid.axes, known, stable, singular, cause, tuple(causes), trim)


@dataclass(frozen=True)
class QueryResult:
    """Admissible gaits of an atlas that pass the filters of :func:`query`.

    Attributes
    ----------
    directory : str
    grid : dict
    complete : bool
        Every tile computed (else margins are upper bounds where cells are missing).
    n_cells, n_known, n_admissible : int
    filters : dict
    contains : dict or None
        With ``contains``: the cell of that gait, its verdict and margin.
    gaits : list of dict
        Matching admissible gaits (``alpha``, ``margin``, ``margin_bound``,
        ``trim_varpi``, ``neighbours``), best first.
    n_matching : int
        How many matched before ``limit``.
    """

    directory: str
    grid: dict
    complete: bool
    n_cells: int
    n_known: int
    n_admissible: int
    filters: dict
    contains: dict | None
    gaits: list[dict]
    n_matching: int

    def to_dict(self) -> dict:
        """The contract of ``tiltcas query --json``."""
        return dict(self.__dict__)


def _row(a: AtlasData, cell: tuple[int, ...], margin: np.ndarray, by_box: np.ndarray) -> dict:
    adm = bool(a.admissible[cell])
    return {
        "alpha": [float(a.axes[k][cell[k]]) for k in range(4)],
        "cell": [int(c) for c in cell],
        "admissible": adm,
        "verdict": ("not_computed" if not a.known[cell] else a.causes[a.cause[cell]])
        if not (a.known[cell] and a.stable[cell] and a.singular[cell])
        else "singular",
        "margin": float(margin[cell]),
        "margin_bound": ("box" if by_box[cell] else "failure") if adm else None,
        "trim_varpi": [float(v) for v in a.trim_varpi[cell]],
        "neighbours": a.neighbour_causes(cell),
    }


def query(
    directory: str | Path,
    contains: Sequence[float] | None = None,
    min_margin: float | None = None,
    near: Sequence[float] | None = None,
    limit: int = 20,
) -> QueryResult:
    """The admissible gaits of a 4-D atlas, with margins, hover trim speeds and neighbour causes.

    Parameters
    ----------
    directory : path
        An atlas directory of :func:`tiltcas.sweep.atlas4d.run_atlas4d`.
    contains : 4 float, optional
        Report the grid cell of this gait (is it admissible? its margin and neighbours);
        the gaits listed are then that cell if admissible.
    min_margin : float, optional
        Only gaits whose margin is at least this, rad.
    near : 4 float, optional
        Sort by distance to this gait (default: by decreasing margin).
    limit : int
        Largest number of gaits listed.

    Returns
    -------
    QueryResult
    """
    if int(limit) != limit or limit < 0:
        raise ParameterError("limit", limit, "an integer >= 0")
    if min_margin is not None and not (math.isfinite(min_margin) and min_margin >= 0):
        raise ParameterError("min_margin", min_margin, "a finite number of rad >= 0")
    near_v = None if near is None else np.asarray(_gait(near, "near"))
    a = load_atlas(directory)
    cell_c = None if contains is None else a.cell_of(contains, "contains")
    margin, by_box = a.margins()
    mask = a.admissible.copy()
    if min_margin is not None:
        mask &= margin >= min_margin - 1e-12
    if cell_c is not None:
        only = np.zeros_like(mask)
        only[cell_c] = True
        mask &= only
    cells = np.argwhere(mask)
    if near_v is not None:
        pts = np.column_stack([a.axes[k][cells[:, k]] for k in range(4)])
        order = np.lexsort((*cells.T[::-1], np.linalg.norm(pts - near_v, axis=1)))
    else:
        order = np.lexsort((*cells.T[::-1], -margin[tuple(cells.T)]))
    chosen = [tuple(int(v) for v in cells[i]) for i in order[: int(limit)]]
    filters = {
        "contains": None if contains is None else list(_gait(contains, "contains")),
        "min_margin": min_margin,
        "near": None if near_v is None else near_v.tolist(),
        "limit": int(limit),
    }
    return QueryResult(
        str(a.directory),
        a.manifest["grid"],
        a.complete,
        int(a.known.size),
        int(a.known.sum()),
        int(a.admissible.sum()),
        filters,
        None if cell_c is None else _row(a, cell_c, margin, by_box),
        [_row(a, c, margin, by_box) for c in chosen],
        int(len(cells)),
    )

"""One closed-loop sample, and the recorded series of a batch of flights.

A *sample* is what the simulator knows at one time on the grid: the closed-loop state
(the plant state of Eqs. (1)-(7) and the controller's continuous yaw) and the outputs of
the law there (U of Eq. (13), det and cond_1 of Delta, and the attitude the controller
measured), :data:`N_SAMPLE` numbers in the order of the names below. The RK4 chunks of
:mod:`tiltcas.flight.simulator` write samples component-major, (B, N_SAMPLE, n) per batch, and
:class:`SeriesRecorder` keeps them in that layout, so each quantity's series is a
contiguous row and each flight's series are views.
"""

from __future__ import annotations

import numpy as np

from tiltcas.model.dynamics import N_PLANT

__all__ = [
    "N_CL",
    "N_OUT",
    "N_SAMPLE",
    "X",
    "Z",
    "OMEGA",
    "VARPI",
    "PSI_CONTINUOUS",
    "U",
    "DET",
    "COND",
    "ATTITUDE",
    "SeriesRecorder",
]

#: Size of the closed-loop state: the plant state and the controller's continuous yaw.
N_CL = N_PLANT + 1
#: Outputs of the closed loop at a sample: U (4), det Delta, cond_1 Delta, (phi, theta, psi).
N_OUT = 9
#: Entries of one sample: the closed-loop state, then the outputs.
N_SAMPLE = N_CL + N_OUT

#: Where each quantity sits in a sample (indices into its N_SAMPLE entries).
X = slice(0, N_PLANT)  # plant state, layout of tiltcas.model.dynamics.PLANT_STATES
Z = 2  # altitude
OMEGA = slice(15, 18)  # body rates p, q, r
VARPI = slice(18, 22)  # propeller speeds
PSI_CONTINUOUS = N_PLANT  # the controller's integrated yaw
U = slice(N_CL, N_CL + 4)  # command U = d varpi / dt
DET = N_CL + 4  # det Delta
COND = N_CL + 5  # 1-norm condition number of Delta
ATTITUDE = slice(N_CL + 6, N_CL + 9)  # (phi, theta, psi) as the controller measured them


class SeriesRecorder:
    """Preallocated series of a batch: every ``every``-th sample plus each flight's last.

    Chunks write their samples (closed-loop state and outputs, :data:`N_SAMPLE`
    components) into one component-major (B, 32, slots) buffer, and each flight's series
    are (transposed) views of its row, so no per-flight concatenation is needed. ``t``
    and ``reference`` are shared by all flights (one row), except for each flight's own
    off-grid last sample.
    """

    def __init__(self, batch: int, n_samples: int, every: int) -> None:
        self.batch, self.every = batch, every
        self.slots = (n_samples - 1) // every + 2  # grid samples + one off-grid last
        self.samples = np.empty((batch, N_SAMPLE, self.slots))
        self.t = np.empty(self.slots)
        self.reference = np.empty((self.slots, 4))
        self.last_t = np.empty(batch)  # each flight's off-grid last sample (shared keys)
        self.last_reference = np.empty((batch, 4))
        self.count = np.zeros(batch, dtype=int)  # slots in use per flight
        self.off_grid = np.zeros(batch, dtype=bool)  # whether the last slot is off the grid

    def in_place(self, k0: int, flights: np.ndarray, n: int) -> np.ndarray | None:
        """The buffer's (b, 32, n) view for samples ``k0 ...`` of ``flights``, to be written in place.

        For a chunk that keeps every sample (``every == 1``) of a contiguous range of
        flights, the chunk can write its samples straight into the buffer (no block of
        its own, no copy): :meth:`add` then finds them there. None otherwise.
        """
        if self.every != 1 or flights.size == 0 or flights[-1] - flights[0] + 1 != flights.size:
            return None
        if k0 < 0 or k0 + n > self.slots:
            return None
        return self.samples[int(flights[0]) : int(flights[-1]) + 1, :, k0 : k0 + n]

    def add(
        self,
        k0: int,
        flights: np.ndarray,
        t: np.ndarray,
        samples: np.ndarray,
        ref: np.ndarray,
        keep: np.ndarray,
        written: bool = False,
    ) -> None:
        """Record samples ``k0, k0 + 1, ...`` (b, 32, n) of ``flights``, the first ``keep[j]`` of row j.

        ``written``: the samples are already in the buffer, in the view :meth:`in_place` gave.
        """
        n, every = len(t), self.every
        # Basic slices (plain copies) where possible: all flights of a range, every sample.
        contiguous = flights[-1] - flights[0] + 1 == flights.size
        rows = slice(int(flights[0]), int(flights[-1]) + 1) if contiguous else flights
        if every == 1:
            self.t[k0 : k0 + n], self.reference[k0 : k0 + n] = t, ref
            if not written:
                self.samples[rows, :, k0 : k0 + n] = samples
        else:
            first = -k0 % every  # the chunk's first grid sample (a sweep's chunks hold one or none)
            if first < n:
                grid = slice(first, n, every)
                slots = slice((k0 + first) // every, (k0 + n - 1) // every + 1)
                self.t[slots], self.reference[slots] = t[grid], ref[grid]
                self.samples[rows, :, slots] = samples[:, :, grid]
        k_last = k0 + np.asarray(keep, dtype=int) - 1  # the last kept sample of each flight
        n_grid = k_last // every + 1
        off = k_last % every != 0
        self.off_grid[flights] = off
        self.count[flights] = n_grid + off
        j = np.flatnonzero(off)  # an event between grid samples (or the last one): keep it as well
        if j.size:
            i, loc = flights[j], np.asarray(keep, dtype=int)[j] - 1
            # Two index arrays split by a slice: NumPy puts their (b,) dimension first.
            self.samples[i, :, n_grid[j]] = samples[j, :, loc]
            self.last_t[i], self.last_reference[i] = t[loc], ref[loc]

    def all_series(self) -> list[dict]:
        """:meth:`series` of every flight, in order."""
        out = []
        for i, (n, off) in enumerate(zip(self.count.tolist(), self.off_grid.tolist(), strict=True)):
            t, ref = self.t[:n].copy(), self.reference[:n].copy()
            if off:
                t[n - 1], ref[n - 1] = self.last_t[i], self.last_reference[i]
            out.append(self._views(t, ref, self.samples[i, :, :n].T))
        return out

    @staticmethod
    def _views(t: np.ndarray, ref: np.ndarray, s: np.ndarray) -> dict:
        return {
            "t": t,
            "reference": ref,
            "x": s[:, X],
            "u": s[:, U],
            "det": s[:, DET],
            "cond": s[:, COND],
            "attitude": s[:, ATTITUDE],
            "z": s[:, Z],
            "varpi": s[:, VARPI],
        }

    def series(self, i: int) -> dict:
        """The recorded series of flight ``i`` (views of the buffer, shared keys copied)."""
        n = int(self.count[i])
        t, ref = self.t[:n].copy(), self.reference[:n].copy()
        if self.off_grid[i]:
            t[n - 1], ref[n - 1] = self.last_t[i], self.last_reference[i]
        return self._views(t, ref, self.samples[i, :, :n].T)  # (n, 32) view

"""References y_r(t) = (phi_r, theta_r, psi_r, Z_r) and their derivatives.

The feedback law (Eqs. (14), (15)) needs y_r, y_r', y_r'' and y_r'''. A
:class:`Reference` is a CasADi function ``ref(t, offset) -> [y_r, y_r', y_r'', y_r''']``
(16 entries) with ``y_r(t) = offset + f(t)``: the constant reference of Section 5.3 is
``f = 0`` with ``offset = 0``. A time-varying reference is given either as an
expression of ``t`` (CasADi derives the three derivatives) or with its derivatives
given explicitly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["Reference"]


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference trajectory for the four outputs of Eq. (9).

    Attributes
    ----------
    name : str
        A short description (recorded with results).
    function : casadi.Function
        ``ref(t, offset) -> r`` with r the 16-vector [y_r, y_r', y_r'', y_r'''].
    """

    name: str
    function: ca.Function
    _maps: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    #: True for :meth:`constant` (lets :meth:`evaluate` skip the CasADi call).
    constant_value: bool = field(default=False, init=False, repr=False, compare=False)

    @classmethod
    def constant(cls) -> Reference:
        """The constant reference y_r = offset (zero derivatives).

        Returns
        -------
        Reference
        """
        t = ca.SX.sym("t")
        off = ca.SX.sym("offset", 4)
        r = ca.vertcat(off, ca.DM.zeros(12)) + 0 * t
        ref = cls("constant", ca.Function("ref", [t, off], [r], ["t", "offset"], ["r"]))
        object.__setattr__(ref, "constant_value", True)
        return ref

    @classmethod
    def from_expression(cls, f: Callable[[ca.SX], Sequence], name: str = "custom") -> Reference:
        """A reference y_r(t) = offset + f(t); CasADi differentiates f three times.

        Parameters
        ----------
        f : callable
            ``f(t)`` returns four CasADi expressions of the scalar symbol ``t``
            (phi_r, theta_r, psi_r, Z_r), e.g. ``lambda t: [0.1 * ca.sin(t), 0, 0, 0]``.
        name : str
            Description recorded with results.

        Returns
        -------
        Reference
        """
        t = ca.SX.sym("t")
        off = ca.SX.sym("offset", 4)
        r0 = ca.vertcat(*[ca.SX(v) for v in f(t)])
        if r0.numel() != 4:
            raise ValueError(f"a reference has 4 components, f(t) returned {r0.numel()}")
        r1 = ca.jacobian(r0, t)
        r2 = ca.jacobian(r1, t)
        r3 = ca.jacobian(r2, t)
        r = ca.vertcat(r0 + off, r1, r2, r3)
        return cls(name, ca.Function("ref", [t, off], [r], ["t", "offset"], ["r"]))

    @classmethod
    def from_derivatives(cls, f: Callable[[ca.SX], Sequence[Sequence]], name: str = "custom") -> Reference:
        """A reference with user-given derivatives.

        Parameters
        ----------
        f : callable
            ``f(t)`` returns four sequences (y_r, y_r', y_r'', y_r'''), each of four
            CasADi expressions of ``t``. They are trusted as given.
        name : str
            Description recorded with results.

        Returns
        -------
        Reference
        """
        t = ca.SX.sym("t")
        off = ca.SX.sym("offset", 4)
        parts = [ca.vertcat(*[ca.SX(v) for v in d]) for d in f(t)]
        if len(parts) != 4 or any(p.numel() != 4 for p in parts):
            raise ValueError("f(t) must return 4 derivative orders of 4 components each")
        r = ca.vertcat(parts[0] + off, parts[1], parts[2], parts[3])
        return cls(name, ca.Function("ref", [t, off], [r], ["t", "offset"], ["r"]))

    def evaluate(self, t: np.ndarray, offset: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
        """Evaluate the reference at sample times.

        Parameters
        ----------
        t : array_like
            Times, s (N,).
        offset : sequence of 4 float
            Constant offset.

        Returns
        -------
        numpy.ndarray
            Shape (N, 16): [y_r, y_r', y_r'', y_r'''] per sample.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if self.constant_value:  # y_r = offset, zero derivatives: no CasADi call needed
            out = np.zeros((t.size, 16))
            out[:, 0:4] = np.asarray(offset, float)
            return out
        fn = self._maps.get(t.size)
        if fn is None:
            fn = self._maps[t.size] = self.function.map(t.size)
        return np.asarray(fn(t.reshape(1, -1), np.asarray(offset, float))).T

"""Closed-loop error dynamics of the third-order PD loops (Eqs. (14), (15)).

With the decoupling exact, each output error e = y_r - y obeys
e''' + k1 e'' + k2 e' + k3 e = 0. Its characteristic polynomial is
s^3 + k1 s^2 + k2 s + k3; by the Routh-Hurwitz criterion it is Hurwitz if and only if
k1 > 0, k3 > 0 and k1 k2 > k3. On the boundary (k1 k2 = k3 with k1, k2 > 0, or
k3 = 0 with k1, k2 > 0) the loop is *marginal*: poles on the imaginary axis, an
excited error neither grows nor decays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.model.params import Gains

__all__ = ["LoopAnalysis", "analyse_loop", "analyse_gains"]

#: Relative tolerance of the boundary test k1 k2 = k3 (floating-point gains).
BOUNDARY_RTOL = 1e-12


@dataclass(frozen=True)
class LoopAnalysis:
    """Characteristic polynomial, poles and verdict of one loop.

    Attributes
    ----------
    loop : str
        ``phi``, ``theta``, ``psi`` or ``Z``.
    gains : tuple of 3 float
        (k1, k2, k3).
    polynomial : tuple of 4 float
        Coefficients of s^3 + k1 s^2 + k2 s + k3, highest power first.
    poles : tuple of complex
        Roots of the polynomial (``numpy.roots``).
    verdict : str
        ``"hurwitz"``, ``"marginal"`` or ``"unstable"`` (decided by Routh-Hurwitz,
        not by the floating-point poles).
    """

    loop: str
    gains: tuple[float, float, float]
    polynomial: tuple[float, float, float, float]
    poles: tuple[complex, ...]
    verdict: str

    def to_dict(self) -> dict:
        """JSON-ready form: poles as [re, im] pairs."""
        return {
            "gains": list(self.gains),
            "polynomial": list(self.polynomial),
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "verdict": self.verdict,
        }


def routh_verdict(k1: float, k2: float, k3: float) -> str:
    """Routh-Hurwitz verdict of s^3 + k1 s^2 + k2 s + k3.

    Parameters
    ----------
    k1, k2, k3 : float
        Coefficients.

    Returns
    -------
    str
        ``"hurwitz"``, ``"marginal"`` or ``"unstable"``.

    Raises
    ------
    ParameterError
        If a coefficient is not finite.
    """
    k3_orig = k3
    for name, k in (("k1", k1), ("k2", k2), ("k3", k3)):
        if not math.isfinite(k):
            raise ParameterError(name, k, "a finite coefficient")
    # The verdict only depends on the half-plane of the roots, which s = c sigma (c > 0)
    # preserves: scale the coefficients to at most 1 so k1 k2 cannot overflow (gains of
    # 1e155 and more were called marginal through inf - inf).
    c = max(abs(k1), math.sqrt(abs(k2)), abs(k3) ** (1.0 / 3.0), 1.0)
    k1, k2, k3 = k1 / c, k2 / c / c, (0.0 if k3 == 0 else k3 / c / c / c)
    if k3 == 0.0 and k3_orig != 0.0:
        k3 = math.copysign(5e-324, k3_orig)  # underflow: keep its sign, it is not a root at 0
    margin = k1 * k2 - k3
    scale = max(abs(k1 * k2), abs(k3), 1e-300)
    on_boundary = abs(margin) <= BOUNDARY_RTOL * scale
    if k1 > 0 and k2 > 0 and k3 > 0 and margin > 0 and not on_boundary:
        return "hurwitz"
    # Not Hurwitz: marginal iff no root in the open right half-plane and the roots on the
    # imaginary axis are simple. On the axis are s = 0 (k3 = 0) and s = +-j sqrt(k2)
    # (k1 k2 = k3, k2 > 0); s^3 + k1 s^2 + k2 s factors as s (s^2 + k1 s + k2).
    if k3 == 0:
        if k1 > 0 and k2 > 0:
            return "marginal"  # s (s^2 + k1 s + k2): 0 simple, the rest stable
        if k1 == 0 and k2 > 0:
            return "marginal"  # s (s^2 + k2): 0, +-j sqrt(k2), all simple
        return "unstable"  # a right-half-plane root or a repeated root at 0
    if on_boundary and k2 > 0 and k1 > 0:
        return "marginal"  # (s + k1)(s^2 + k2)
    return "unstable"


def analyse_loop(loop: str, k1: float, k2: float, k3: float) -> LoopAnalysis:
    """Analyse one third-order loop.

    Parameters
    ----------
    loop : str
        Name of the loop.
    k1, k2, k3 : float
        Gains on e'', e' and e.

    Returns
    -------
    LoopAnalysis
    """
    poly = (1.0, float(k1), float(k2), float(k3))
    poles = tuple(complex(p) for p in np.roots(poly))
    poles = tuple(sorted(poles, key=lambda p: (p.real, p.imag)))
    return LoopAnalysis(loop, (k1, k2, k3), poly, poles, routh_verdict(k1, k2, k3))


def analyse_gains(gains: Gains = Gains()) -> dict[str, LoopAnalysis]:
    """Analyse the four loops of a gain set.

    Parameters
    ----------
    gains : Gains
        Controller gains.

    Returns
    -------
    dict
        ``{"phi": LoopAnalysis, "theta": ..., "psi": ..., "Z": ...}``.
    """
    return {name: analyse_loop(name, *k) for name, k in gains.loops().items()}

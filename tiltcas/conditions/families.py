"""The gait families of Section 5.1: four restrictions, five (alpha1, alpha3) cases each.

Each restriction ties alpha1 to alpha3 and leaves (alpha2, alpha4) free:

* ``equal``:         alpha1 = alpha3,       alpha1 in (-0.15, -0.075, 0, 0.075, 0.15)
  (Section 5.1.1, Figs. 2, 3, 10, 20);
* ``half``:          alpha1 = alpha3 / 2,   alpha1 in (-0.2, -0.1, 0, 0.1, 0.2)
  (Section 5.1.2, Figs. 4, 5, 11, 21);
* ``negative``:      alpha1 = -alpha3,      alpha1 in (-1.4, -0.7, 0, 0.7, 1.4)
  (Section 5.1.3, Figs. 6, 7, 12, 22);
* ``negative-half``: alpha1 = -alpha3 / 2,  alpha1 in (-0.3, -0.15, 0, 0.15, 0.3)
  (Section 5.1.4, Figs. 8, 9, 13, 23).

The paper prints the value list once per family as "alpha1 = (ratio) alpha3 = values";
we read the values as those of alpha1 (for ``half`` the printed (alpha1, alpha3) =
(0.2, 0.4) of Section 6.2 confirms this reading).
"""

from __future__ import annotations

from dataclasses import dataclass

from tiltcas.errors import ParameterError

__all__ = ["Family", "FAMILIES", "Case", "all_cases", "family", "REGION_22", "TRIANGLE_62"]


@dataclass(frozen=True)
class Family:
    """One restriction alpha3 = alpha1 / ratio of Section 5.1.

    Attributes
    ----------
    name : str
        ``equal``, ``half``, ``negative`` or ``negative-half``.
    ratio : float
        alpha1 = ratio * alpha3.
    alpha1_values : tuple of float
        The paper's five values of alpha1, rad.
    section : str
        Section of the paper.
    figures : tuple of int
        Figure numbers: determinant surfaces, zero curves, triangle, admissible set.
    """

    name: str
    ratio: float
    alpha1_values: tuple[float, ...]
    section: str
    figures: tuple[int, int, int, int]

    def cases(self) -> list[Case]:
        """The five (alpha1, alpha3) cases of this family."""
        # "+ 0.0" turns the -0.0 of 0 / (negative ratio) into 0.0 (labels, store keys).
        return [Case(self.name, a1, a1 / self.ratio + 0.0) for a1 in self.alpha1_values]


@dataclass(frozen=True)
class Case:
    """One (alpha1, alpha3) pair; (alpha2, alpha4) are explored.

    Attributes
    ----------
    family : str
        Family name.
    alpha1, alpha3 : float
        Fixed tilt angles, rad.
    """

    family: str
    alpha1: float
    alpha3: float

    def gait(self, alpha2: float, alpha4: float) -> tuple[float, float, float, float]:
        """The full gait (alpha1, alpha2, alpha3, alpha4)."""
        return (self.alpha1, float(alpha2), self.alpha3, float(alpha4))

    @property
    def label(self) -> str:
        """e.g. ``half (0.2, 0.4)``."""
        return f"{self.family} ({self.alpha1:g}, {self.alpha3:g})"


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family("equal", 1.0, (-0.15, -0.075, 0.0, 0.075, 0.15), "5.1.1", (2, 3, 10, 20)),
        Family("half", 0.5, (-0.2, -0.1, 0.0, 0.1, 0.2), "5.1.2", (4, 5, 11, 21)),
        Family("negative", -1.0, (-1.4, -0.7, 0.0, 0.7, 1.4), "5.1.3", (6, 7, 12, 22)),
        Family("negative-half", -0.5, (-0.3, -0.15, 0.0, 0.15, 0.3), "5.1.4", (8, 9, 13, 23)),
    )
}

#: Vertices U, V, M of the triangle of region (22) in the (alpha2, alpha4) plane.
REGION_22: tuple[tuple[float, float], ...] = ((-1.5, 1.5), (1.5, -1.5), (1.0, 1.0))
#: Vertices of the triangle that Section 6.2 says is stable for 19 of 20 cases.
TRIANGLE_62: tuple[tuple[float, float], ...] = ((-1.3, 1.3), (1.3, -1.3), (1.0, 1.0))


def family(name: str) -> Family:
    """Look up a family by name.

    Raises
    ------
    ParameterError
        If the name is not one of :data:`FAMILIES`.
    """
    try:
        return FAMILIES[name]
    except KeyError:
        raise ParameterError("family", name, "one of " + ", ".join(FAMILIES)) from None


def all_cases() -> list[Case]:
    """The 20 cases of Section 5.1, family by family."""
    return [c for f in FAMILIES.values() for c in f.cases()]

"""Invertibility of the decoupling matrix: Conditions (16)-(21), region (22), trim, switching.

* :mod:`tiltcas.conditions.derived`: Conditions (17) and (19) derived by CasADi;
* :mod:`tiltcas.conditions.printed`: the conditions as printed, checked term by term;
* :mod:`tiltcas.conditions.errata`: where the printed Eqs. (10)-(15) differ from the derivation;
* :mod:`tiltcas.conditions.expansion`: monomial expansion of trigonometric polynomials;
* :mod:`tiltcas.conditions.families`: the gait families and cases of Section 5.1;
* :mod:`tiltcas.conditions.regions`: surfaces and zero curves of Condition (19), Figs. 2-13;
* :mod:`tiltcas.conditions.switching`: whether a straight gait switch meets a singular gait;
* :mod:`tiltcas.conditions.trim`: the hover trim of a gait.
"""

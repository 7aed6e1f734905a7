"""Fixed-step chunks: ``n`` RK4 steps of the closed loop as one CasADi Function.

The chunk is the unit the simulator evaluates (SX/MX backend) and the code generator
compiles (:mod:`tiltcas.codegen`); defining it here, below both, keeps the data path one
way (``simulate`` and ``codegen`` import it; neither imports the other for it).
"""

from __future__ import annotations

import casadi as ca

from tiltcas.errors import ParameterError

__all__ = ["rk4_chunk"]


def rk4_chunk(step: ca.Function, n_steps: int, prefix: str = "rk4_chunk") -> ca.Function:
    """``n_steps`` calls of ``step`` as one Function: the last state and every sample.

    Parameters
    ----------
    step : casadi.Function
        ``(z[24], alloc, gains, offset, dt) -> (z_next, sample[32])``, as
        :meth:`Simulator._build_rk4_step` makes it.
    n_steps : int
        Steps per call (>= 1).
    prefix : str
        The Function is named ``<prefix>_<n_steps>``.

    Returns
    -------
    casadi.Function
        ``(z, alloc, gains, offset, dt) -> (z_end[24], S[n x 32])``: sample j is row j
        (component-major in memory, so each quantity's series is contiguous). The
        per-flight constants are single columns, repeated inside (mapping the
        ``mapaccum`` directly would make CasADi repeat them over the n steps).
    """
    if int(n_steps) != n_steps or n_steps < 1:
        raise ParameterError("n_steps", n_steps, "an integer >= 1")
    n = int(n_steps)
    name = f"{prefix}_{n}"
    acc = step.mapaccum(f"{name}_acc", n)
    args = [ca.MX.sym(nm, step.size1_in(i)) for i, nm in enumerate(step.name_in())]
    z_all, samples = acc.call(args)
    return ca.Function(name, args, [z_all[:, n - 1], samples.T], step.name_in(), ["z_end", "S"])

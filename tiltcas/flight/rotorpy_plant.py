"""A tilted-rotor vehicle for RotorPy: a plant no one here wrote, with tiltcas's rotor axes.

`RotorPy <https://github.com/spencerfolk/rotorpy>`_ (its ``rotorpy.vehicles.multirotor.Multirotor``)
integrates a rigid body with first-order motors (time constant ``tau_m``), rotor drag
(H-force, induced inflow, translational lift, blade flapping), parasitic frame drag and
wind, all for rotors whose axes are the body z axis. :func:`tilted_multirotor_class` returns
a subclass whose only change to the physics is the wrench: rotor i spins about the tilted
axis n_i(alpha_i) of tiltcas's model (Eqs. (3), (5); :func:`tiltcas.model.dynamics.rotor_axes`)::

    F_i = K_f w_i^2 n_i                        thrust along the axis (w_i >= 0: RotorPy's speed)
    M_i = r_i x (F_i + H_i) + d_i K_m w_i^2 n_i  arm moment + drag reaction, d_i the spin sense
    H_i = -w_i (k_d (I - n_i n_i^T) + k_z n_i n_i^T) v_i       rotor drag in the rotor's frame
    F_i += k_h |(I - n_i n_i^T) v_i|^2 n_i     translational lift (in-plane airspeed)
    M_i += -k_flap w_i (v_i x n_i)             flapping moment

with v_i the local airspeed at the hub (body frame, wind included). At alpha = 0 (n_i = e_z)
every term is RotorPy's own expression; RotorPy's motor model, integrator
(``solve_ivp``) and state handling are untouched.

Nothing of the geometry is retyped: the axes come from tiltcas's thrust matrix, and the
rotor positions r_i, the spin senses d_i and K_m are read off tiltcas's thrust and torque
matrices at alpha = 0 (:func:`tilted_geometry`), so the same vehicle that tiltcas's rigid
plant (:func:`tiltcas.flight.plant.build_plant`) flies is the one RotorPy flies.

Conventions (both z up, W_R body to world, :func:`rotorpy_state`, :func:`plant_state_of`):

=====================  ==========================================  =========================
quantity               tiltcas plant state (Eqs. (1)-(7))           RotorPy state dict
=====================  ==========================================  =========================
position, velocity     x[0:3], x[3:6]                               ``x``, ``v``
attitude               W_R, column-major, x[6:15]                   ``q`` = [i, j, k, w] of W_R
body rates             x[15:18]                                     ``w``
rotor speeds           varpi_i, signed: s = (-1, 1, -1, 1)          ``rotor_speeds`` = s_i varpi_i >= 0
rotor acceleration     U = varpi'                                   s_i (cmd - w_i) / tau_m
=====================  ==========================================  =========================

rotorpy is imported inside the functions only: ``import tiltcas`` never needs it, and a
call without it raises :class:`tiltcas.errors.ParameterError` naming the package.
"""

from __future__ import annotations

import math
from functools import lru_cache
from types import ModuleType
from typing import Any

import numpy as np

from tiltcas.errors import ParameterError
from tiltcas.flight.vehicles import PlantOptions, com_offset, perturbed_vehicle
from tiltcas.model.params import REQUIRED_SIGNS, Vehicle, as_gait, check_finite

__all__ = [
    "AERO_KEYS",
    "require_rotorpy",
    "rotorpy_defaults",
    "tilted_geometry",
    "rotor_axes_of",
    "quad_params_of",
    "tilted_multirotor_class",
    "rotorpy_state",
    "plant_state_of",
]

#: RotorPy's aerodynamic coefficients (parasitic drag, rotor drag, inflow, lift, flapping).
AERO_KEYS: tuple[str, ...] = ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z", "k_h", "k_flap")

_SIGNS = np.array(REQUIRED_SIGNS, dtype=float)


def require_rotorpy() -> ModuleType:
    """RotorPy's multirotor module, or a ParameterError naming the missing package.

    Raises
    ------
    ParameterError
        If ``rotorpy`` (or a package it needs) cannot be imported.
    """
    try:
        import rotorpy.vehicles.multirotor as multirotor
    except ImportError as exc:
        raise ParameterError(
            "rotorpy",
            f"not importable ({exc})",
            "the rotorpy package installed (pip install rotorpy; it is in tiltcas's test extra) "
            "for the RotorPy plant",
        ) from None
    return multirotor


def rotorpy_defaults() -> dict[str, float]:
    """RotorPy's default motor time constant and aerodynamic coefficients.

    Read from RotorPy's own default vehicle (``rotorpy.vehicles.hummingbird_params``, the
    parameters its ``Multirotor`` defaults to), not retyped.

    Returns
    -------
    dict
        ``tau_m`` (s) and the :data:`AERO_KEYS` (RotorPy's units).
    """
    require_rotorpy()
    from rotorpy.vehicles.hummingbird_params import quad_params

    return {k: float(quad_params.get(k, 0.0)) for k in ("tau_m", *AERO_KEYS)}


@lru_cache(maxsize=32)
def _matrices(alpha: tuple[float, ...], kf: float, km: float, arm: float) -> tuple[np.ndarray, np.ndarray]:
    import casadi as ca

    from tiltcas.model.dynamics import thrust_matrix, torque_matrix

    v = Vehicle(Kf=kf, Km=km, L=arm)
    a = ca.DM(alpha)
    return np.asarray(ca.evalf(thrust_matrix(a, v))), np.asarray(ca.evalf(torque_matrix(a, v)))


def rotor_axes_of(alpha: Any, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """The unit spin axes n_i(alpha_i), one row per rotor, body frame.

    :func:`tiltcas.model.dynamics.rotor_axes` of the thrust matrix F(alpha) of Eq. (3):
    n_i = s_i F[:, i] / K_f (n_i = e_z at alpha = 0).

    Parameters
    ----------
    alpha : sequence of 4 float
        Tilt angles, rad.
    vehicle : Vehicle

    Returns
    -------
    ndarray (4, 3)
    """
    import casadi as ca

    from tiltcas.model.dynamics import rotor_axes

    g = as_gait(alpha, "alpha")
    F, _ = _matrices(g, vehicle.Kf, vehicle.Km, vehicle.L)
    return np.asarray(ca.evalf(rotor_axes(ca.DM(F), vehicle.Kf))).T.copy()


def tilted_geometry(
    vehicle: Vehicle = Vehicle(), plant: PlantOptions = PlantOptions()
) -> dict[str, np.ndarray]:
    """Rotor positions, spin senses and K_m of the plant, read off tiltcas's Eqs. (3), (5).

    Column i of the torque matrix tau(0) (per w_i = varpi_i |varpi_i|) is the arm moment
    r_i x F[:, i] plus the drag reaction along n_i = e_z. The reaction's component along
    s_i n_i gives the spin sense d_i and K_m (RotorPy's ``rotor_directions``, ``k_m``), and
    the arm moment gives r_i = F[:, i] x m_i / |F[:, i]|^2 (r_i is perpendicular to the
    axis). Positions are measured from the plant's centre of mass (the offset of
    ``plant.errors`` subtracted), with the plant's (perturbed) L, K_f, K_m.

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters.
    plant : PlantOptions
        Only ``plant.errors`` is used here.

    Returns
    -------
    dict
        ``rotor_pos`` (4, 3) m, ``rotor_directions`` (4,) of +-1, ``k_m`` N m s^2,
        ``k_eta`` N s^2.
    """
    pv = perturbed_vehicle(vehicle, plant.errors)
    F, T = _matrices((0.0,) * 4, pv.Kf, pv.Km, pv.L)
    axes = rotor_axes_of((0.0,) * 4, pv)
    pos = np.empty((4, 3))
    dirs = np.empty(4)
    kms = np.empty(4)
    for i in range(4):
        # tau[:, i] w_i with w_i = s_i (unit speed, the designed spin sense) is the torque
        # of rotor i at |varpi_i| = 1: its component along n_i is d_i K_m.
        along = float(_SIGNS[i] * T[:, i] @ axes[i])
        dirs[i], kms[i] = np.sign(along), abs(along)
        arm_moment = T[:, i] - (T[:, i] @ axes[i]) * axes[i]
        pos[i] = np.cross(F[:, i], arm_moment) / (F[:, i] @ F[:, i])
    c = np.asarray(com_offset(vehicle, plant.errors))
    return {"rotor_pos": pos - c, "rotor_directions": dirs, "k_m": float(kms.mean()), "k_eta": float(pv.Kf)}


def quad_params_of(
    vehicle: Vehicle = Vehicle(),
    plant: PlantOptions = PlantOptions("rigid"),
    tau_m: float | None = None,
    aero: dict[str, float] | None = None,
) -> dict[str, Any]:
    """RotorPy's ``quad_params`` dict of a tiltcas vehicle (and its plant errors).

    Parameters
    ----------
    vehicle : Vehicle
        Nominal parameters.
    plant : PlantOptions
        The plant's parameter errors and centre-of-mass offset are applied. RotorPy's plant
        is the rigid body (Euler's equation with omega x I omega): ``plant.model`` must be
        ``"rigid"``. RotorPy models neither rotor inertia nor tiltcas's motor limits, so
        both must be off.
    tau_m : float, optional
        Motor time constant, s; 0: ideal motors (the rotor speed is the command). Default
        RotorPy's (:func:`rotorpy_defaults`).
    aero : dict, optional
        The :data:`AERO_KEYS` coefficients; default RotorPy's. Keys left out are 0.

    Returns
    -------
    dict
        RotorPy's keys plus ``g`` (tiltcas's gravity; RotorPy's own is 9.81).

    Raises
    ------
    ParameterError
        On a plant RotorPy cannot represent, a negative or non-finite ``tau_m`` or an
        unknown or bad aerodynamic coefficient.
    """
    if not isinstance(plant, PlantOptions):
        raise ParameterError("plant", type(plant).__name__, "a tiltcas.flight.vehicles.PlantOptions")
    if plant.model != "rigid":
        raise ParameterError("plant", plant.model, "'rigid' (RotorPy's Multirotor is the rigid body)")
    if plant.rotor_inertia != 0.0:
        raise ParameterError("rotor_inertia", plant.rotor_inertia, "0 (RotorPy models no rotor inertia)")
    if plant.limits.active:
        raise ParameterError(
            "motor_limits", plant.limits.to_dict(), "none (RotorPy has its own speed clip and motor lag)"
        )
    defaults = rotorpy_defaults()
    tau = defaults["tau_m"] if tau_m is None else check_finite("motor_time_constant", tau_m)
    if tau < 0:
        raise ParameterError("motor_time_constant", tau_m, "a time constant >= 0, s (0: ideal motors)")
    coeffs = {k: defaults[k] for k in AERO_KEYS} if aero is None else {}
    for k, v in (aero or {}).items():
        if k not in AERO_KEYS:
            raise ParameterError("aero", k, "one of " + ", ".join(AERO_KEYS))
        x = check_finite(f"aero[{k}]", v)
        if x < 0:
            raise ParameterError(f"aero[{k}]", v, "a coefficient >= 0")
        coeffs[k] = x
    coeffs = {k: coeffs.get(k, 0.0) for k in AERO_KEYS}
    pv = perturbed_vehicle(vehicle, plant.errors)
    geo = tilted_geometry(vehicle, plant)
    return {
        "mass": pv.m,
        "Ixx": pv.inertia[0],
        "Iyy": pv.inertia[1],
        "Izz": pv.inertia[2],
        "Ixy": 0.0,
        "Ixz": 0.0,
        "Iyz": 0.0,
        "num_rotors": 4,
        "rotor_pos": {f"r{i + 1}": geo["rotor_pos"][i] for i in range(4)},
        "rotor_directions": geo["rotor_directions"],
        "rotor_speed_min": 0.0,  # RotorPy's rotors do not reverse: tiltcas's sign pattern holds
        "rotor_speed_max": np.inf,  # the stability criterion bounds |varpi| (varpi_max)
        "k_eta": geo["k_eta"],
        "k_m": geo["k_m"],
        "tau_m": float(tau),
        "motor_noise_std": 0.0,
        **coeffs,
        "g": pv.g,
    }


@lru_cache(maxsize=1)
def tilted_multirotor_class() -> type:
    """The subclass of RotorPy's ``Multirotor`` with tilted rotor axes (built on first call).

    ``TiltedMultirotor(quad_params, alpha, vehicle=Vehicle(), aero=True, initial_state=None,
    integrator_kwargs=None)``: ``quad_params`` from :func:`quad_params_of`, ``alpha`` the gait
    (rad), ``vehicle`` the (plant's) parameters the axes are computed with. ``tau_m = 0``
    means ideal motors: at each ``step`` the rotor speeds are set to the (clipped) command
    and held, otherwise RotorPy's first-order motor acts. ``set_gait(alpha)`` changes the
    axes. Only ``cmd_motor_speeds`` is supported (RotorPy's other abstractions allocate for
    untilted rotors).

    Returns
    -------
    type
    """
    multirotor = require_rotorpy()
    Multirotor = multirotor.Multirotor

    class TiltedMultirotor(Multirotor):
        """RotorPy's Multirotor whose rotor i spins about tiltcas's axis n_i(alpha_i)."""

        def __init__(
            self,
            quad_params: dict,
            alpha: Any,
            vehicle: Vehicle = Vehicle(),
            aero: bool = True,
            initial_state: dict | None = None,
            integrator_kwargs: dict | None = None,
        ) -> None:
            params = dict(quad_params)
            self.ideal_motors = float(params["tau_m"]) == 0.0
            if self.ideal_motors:
                # RotorPy divides by tau_m: any positive value, never acting (the rotor speeds
                # are set to the command and their rate is (w - w) / tau_m = 0).
                params["tau_m"] = 1.0
            kwargs = {} if initial_state is None else {"initial_state": initial_state}
            super().__init__(
                params,
                control_abstraction="cmd_motor_speeds",
                aero=aero,
                enable_ground=False,
                integrator_kwargs=integrator_kwargs,
                **kwargs,
            )
            self.g = float(params.get("g", self.g))
            self.weight = np.array([0.0, 0.0, -self.mass * self.g])
            self.vehicle = vehicle
            self.set_gait(alpha)

        def set_gait(self, alpha: Any) -> None:
            """Tilt the rotors to ``alpha`` (rad)."""
            self.alpha = as_gait(alpha, "alpha")
            self.rotor_axes = rotor_axes_of(self.alpha, self.vehicle)  # (4, 3)
            self._wrench_terms = None  # the constants of compute_body_wrench, as floats

        def step(self, state: dict, control: dict, t_step: float) -> dict:
            if self.ideal_motors:
                speeds = np.clip(
                    self.get_cmd_motor_speeds(state, control), self.rotor_speed_min, self.rotor_speed_max
                )
                state = {**state, "rotor_speeds": np.array(speeds, dtype=float)}
            return super().step(state, control, t_step)

        def _s_dot_fn(self, t: float, s: np.ndarray, cmd_rotor_speeds: np.ndarray) -> np.ndarray:
            if not self.ideal_motors:
                return super()._s_dot_fn(t, s, cmd_rotor_speeds)
            return super()._s_dot_fn(t, s, np.asarray(s[16:], dtype=float))  # rate exactly 0: held

        def compute_body_wrench(
            self, body_rates: np.ndarray, rotor_speeds: np.ndarray, body_airspeed_vector: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray]:
            """Body force and moment of the tilted rotors (RotorPy's formulas about each n_i).

            Per rotor i at r_i, spinning at w_i about n_i, with local airspeed l_i = v + omega x r_i:
            thrust k_eta w_i^2 n_i, and with aerodynamics the in-plane drag
            -w_i (k_d l_perp + k_z n_i (n_i . l_i)), the flapping moment -k_flap w_i (l_i x n_i),
            translational lift k_h |l_perp|^2 n_i and the body's parasitic drag
            -|v| D v; the yaw moment d_i k_m w_i^2 n_i. Written on Python floats, rotor by rotor:
            it is called at every stage of every step of a RotorPy flight (45,000 times in a 20 s
            flight), where NumPy on (3, 4) arrays spent some 130 us a call in overheads (a
            third of the flight); tests/test_rotorpy_plant.py checks it against RotorPy's formula
            evaluated in each rotor's own frame. The axes, arms, rotor directions and drag
            matrix are read into floats at the first call after :meth:`set_gait`.
            """
            if self._wrench_terms is None:
                self._wrench_terms = (
                    self.rotor_axes.tolist(),
                    np.asarray(self.rotor_geometry, dtype=float).tolist(),
                    np.asarray(self.rotor_dir, dtype=float).ravel().tolist(),
                    np.asarray(self.drag_matrix, dtype=float).tolist() if self.aero else None,
                )
            axes, arms, dirs, drag = self._wrench_terms
            p, q, r = (float(c) for c in body_rates)
            vx, vy, vz = (float(c) for c in body_airspeed_vector)
            k_eta, k_m = float(self.k_eta), float(self.k_m)
            fx = fy = fz = mx = my = mz = 0.0
            aero = bool(self.aero)
            if aero:
                k_d, k_z, k_flap, k_h = float(self.k_d), float(self.k_z), float(self.k_flap), float(self.k_h)
            speeds = np.asarray(rotor_speeds, dtype=float).tolist()
            for (nx, ny, nz), (rx, ry, rz), d, w in zip(axes, arms, dirs, speeds, strict=True):
                w2 = w * w
                t = k_eta * w2
                gx, gy, gz = t * nx, t * ny, t * nz  # the rotor's force, thrust first
                y = d * k_m * w2
                yx, yy, yz = y * nx, y * ny, y * nz  # its moment
                if aero:
                    lx, ly, lz = vx + (q * rz - r * ry), vy + (r * rx - p * rz), vz + (p * ry - q * rx)
                    ax_ = nx * lx + ny * ly + nz * lz  # airspeed along the axis
                    ix, iy, iz = lx - nx * ax_, ly - ny * ax_, lz - nz * ax_  # in the rotor's plane
                    lift = k_h * (ix * ix + iy * iy + iz * iz)
                    gx += lift * nx - w * (k_d * ix + k_z * nx * ax_)
                    gy += lift * ny - w * (k_d * iy + k_z * ny * ax_)
                    gz += lift * nz - w * (k_d * iz + k_z * nz * ax_)
                    c = -k_flap * w
                    yx += c * (ly * nz - lz * ny)
                    yy += c * (lz * nx - lx * nz)
                    yz += c * (lx * ny - ly * nx)
                fx, fy, fz = fx + gx, fy + gy, fz + gz
                mx += (ry * gz - rz * gy) + yx
                my += (rz * gx - rx * gz) + yy
                mz += (rx * gy - ry * gx) + yz
            if aero:
                speed = math.sqrt(vx * vx + vy * vy + vz * vz)
                (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = drag
                fx -= speed * (d00 * vx + d01 * vy + d02 * vz)
                fy -= speed * (d10 * vx + d11 * vy + d12 * vz)
                fz -= speed * (d20 * vx + d21 * vy + d22 * vz)
            return np.array([fx, fy, fz]), np.array([mx, my, mz])

    TiltedMultirotor.__module__ = __name__
    return TiltedMultirotor


def __getattr__(name: str) -> Any:  # PEP 562: the class without importing rotorpy at import
    if name == "TiltedMultirotor":
        return tilted_multirotor_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def rotorpy_state(x: Any, wind: Any = (0.0, 0.0, 0.0)) -> dict[str, np.ndarray]:
    """RotorPy's state dict of a tiltcas plant state (22, layout of ``PLANT_STATES``).

    Parameters
    ----------
    x : sequence of 22 float
        Position, velocity, W_R column-major, body rates, signed propeller speeds.
    wind : sequence of 3 float
        Wind velocity, world frame, m/s.

    Returns
    -------
    dict
        ``x``, ``v``, ``q`` ([i, j, k, w] of W_R), ``w``, ``wind``, ``rotor_speeds``
        (= s_i varpi_i).
    """
    from scipy.spatial.transform import Rotation

    x = np.asarray(x, dtype=float)
    R = x[6:15].reshape(3, 3, order="F")
    return {
        "x": x[0:3].copy(),
        "v": x[3:6].copy(),
        "q": Rotation.from_matrix(R).as_quat(),
        "w": x[15:18].copy(),
        "wind": np.asarray(wind, dtype=float).copy(),
        "rotor_speeds": _SIGNS * x[18:22],
    }


def plant_state_of(state: dict) -> np.ndarray:
    """The tiltcas plant state (22) of a RotorPy state dict (the inverse of :func:`rotorpy_state`).

    Parameters
    ----------
    state : dict
        RotorPy's ``x``, ``v``, ``q``, ``w``, ``rotor_speeds``.

    Returns
    -------
    ndarray (22,)
        W_R of the (normalised) quaternion, column-major; varpi_i = s_i w_i.
    """
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(np.asarray(state["q"], dtype=float)).as_matrix()
    return np.concatenate(
        [
            np.asarray(state["x"], dtype=float),
            np.asarray(state["v"], dtype=float),
            R.ravel(order="F"),
            np.asarray(state["w"], dtype=float),
            _SIGNS * np.asarray(state["rotor_speeds"], dtype=float),
        ]
    )

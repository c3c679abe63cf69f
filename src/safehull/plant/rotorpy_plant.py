"""RotorPy (PyPI ``rotorpy``) as a plant: one ``Multirotor`` per follower.

Optional: ``pip install "safehull[rotorpy]"``. Each vehicle is driven with RotorPy's
``cmd_ctatt`` abstraction (collective thrust in N and attitude as a quaternion in
x, y, z, w order), exactly the command (3)-(4) the paper assumes an attitude controller
receives. RotorPy integrates its own dynamics (rotor speeds, optional aerodynamics and
wind); safehull's controller only sees the positions and velocities it reports.
"""

from __future__ import annotations

import numpy as np

from safehull.geometry import matrix_from_quat_xyzw, quat_xyzw_from_matrix
from safehull.plant.rigid_body import VehicleParams, vehicle_params

#: RotorPy's gravitational acceleration (fixed inside its Multirotor), m/s^2.
ROTORPY_GRAVITY = 9.81


class RotorPyMissingError(ImportError):
    """RotorPy is not installed (``pip install "safehull[rotorpy]"``)."""


def _import_rotorpy():
    try:
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RotorPyMissingError(
            "the 'rotorpy' plant needs RotorPy: pip install \"safehull[rotorpy]\""
        ) from exc

    class ForcedMultirotor(Multirotor):
        """RotorPy's Multirotor with an extra world-frame force held over each step.

        RotorPy has no input for external forces; safehull's drag rho v and disturbance
        Delta(t) of (2) enter here so that every plant sees the same translational effects.
        The force is added to RotorPy's velocity derivative (state vector entries 3:6).
        """

        external_force = np.zeros(3)

        def _s_dot_fn(self, t, s, cmd_rotor_speeds):
            s_dot = super()._s_dot_fn(t, s, cmd_rotor_speeds)
            s_dot[3:6] += self.external_force / self.mass
            return s_dot

    return ForcedMultirotor


def rotorpy_parameter_set(name: str, overrides: dict | None = None) -> dict:
    """A parameter set shipped with RotorPy ('hummingbird', 'crazyflie', ...), with
    scalar entries replaced by ``overrides`` (e.g. ``{"mass": 0.6, "kp_att": 400.0}``).

    Raises
    ------
    ValueError if there is no such set; KeyError if an override names no scalar entry.
    """
    _import_rotorpy()
    import importlib

    try:
        module = importlib.import_module(f"rotorpy.vehicles.{name}_params")
    except ImportError as exc:
        raise ValueError(f"RotorPy has no parameter set '{name}'") from exc
    params = dict(module.quad_params)
    for key, value in (overrides or {}).items():
        if key not in params or not np.isscalar(params[key]):
            scalars = sorted(k for k, v in params.items() if np.isscalar(v))
            raise KeyError(
                f"'{key}' is not a scalar entry of RotorPy's '{name}' (one of {', '.join(scalars)})"
            )
        params[key] = float(value)
    return params


def vehicle_from_rotorpy(quad_params: dict, tilt_max: float = np.radians(45)) -> VehicleParams:
    """safehull's :class:`VehicleParams` for a RotorPy parameter dictionary.

    Maps mass, principal inertia, rotor positions and directions, thrust and moment
    coefficients, rotor speed limits, motor time constant and RotorPy's attitude gains
    (``kp_att``, ``kd_att``, the same J-scaled geometric law). Products of inertia and
    aerodynamic coefficients have no counterpart and must be zero / switched off for the
    two models to agree.
    """
    positions = np.array([quad_params["rotor_pos"][k] for k in quad_params["rotor_pos"]])
    if positions.shape[0] != 4:
        raise ValueError("safehull's rigid body has four rotors")
    return vehicle_params(
        mass=quad_params["mass"],
        inertia=[quad_params["Ixx"], quad_params["Iyy"], quad_params["Izz"]],
        rotor_xy=positions[:, :2],
        rotor_dir=quad_params["rotor_directions"],
        k_thrust=quad_params["k_eta"],
        k_moment=quad_params["k_m"],
        rotor_speed_min=quad_params["rotor_speed_min"],
        rotor_speed_max=quad_params["rotor_speed_max"],
        motor_tau=quad_params["tau_m"],
        kp_att=quad_params.get("kp_att", 3000.0),
        kd_att=quad_params.get("kd_att", 360.0),
        tilt_max=tilt_max,
    )


class RotorPyFleet:
    """N RotorPy vehicles stepped in lock-step with ``cmd_ctatt`` commands.

    Parameters
    ----------
    quad_params : dict, a RotorPy parameter set (the same for every vehicle)
    positions : (N, 3) initial positions, m (vehicles start level and at rest)
    aero : bool, RotorPy's aerodynamic effects (drag, rotor drag, translational lift)
    rotor_speeds : float or None, initial rotor speed (default: hover)
    integrator_kwargs : dict for scipy's solve_ivp inside RotorPy
    wind : list of RotorPy wind objects (one per vehicle, ``update(t, position)``), optional;
        wind acts through RotorPy's aerodynamics only (``aero=True``)
    """

    def __init__(
        self,
        quad_params,
        positions,
        aero=False,
        rotor_speeds=None,
        integrator_kwargs=None,
        wind=None,
    ):
        multirotor = _import_rotorpy()
        self.params = quad_params
        positions = np.asarray(positions, dtype=float)
        hover = np.sqrt(quad_params["mass"] * ROTORPY_GRAVITY / (4 * quad_params["k_eta"]))
        speed = hover if rotor_speeds is None else float(rotor_speeds)
        self.vehicles = []
        self.states = []
        for p in positions:
            state = {
                "x": p.copy(),
                "v": np.zeros(3),
                "q": np.array([0.0, 0.0, 0.0, 1.0]),
                "w": np.zeros(3),
                "wind": np.zeros(3),
                "rotor_speeds": np.full(4, speed),
            }
            self.vehicles.append(
                multirotor(
                    quad_params,
                    initial_state=state,
                    control_abstraction="cmd_ctatt",
                    aero=aero,
                    integrator_kwargs=integrator_kwargs,
                )
            )
            self.states.append(state)
        self.wind = wind
        self.t = 0.0

    @property
    def n(self) -> int:
        return len(self.vehicles)

    def positions(self) -> np.ndarray:
        return np.array([s["x"] for s in self.states])

    def velocities(self) -> np.ndarray:
        return np.array([s["v"] for s in self.states])

    def attitudes(self) -> np.ndarray:
        """(N, 3, 3) body-to-world rotation matrices."""
        return np.array([matrix_from_quat_xyzw(s["q"]) for s in self.states])

    def step(self, thrust, attitude, dt: float, external_force=None) -> None:
        """Advance every vehicle by dt with the held commands.

        Parameters
        ----------
        thrust : (N,) collective thrust, N
        attitude : (N, 3, 3) desired attitudes R_d
        external_force : (N, 3) world-frame force held over the step, N (optional)
        """
        if external_force is not None:
            for vehicle, force in zip(self.vehicles, external_force, strict=True):
                vehicle.external_force = np.asarray(force, dtype=float).copy()
        if self.wind is not None:
            for state, wind in zip(self.states, self.wind, strict=True):
                state["wind"] = np.asarray(wind.update(self.t, state["x"]), dtype=float)
        for i, vehicle in enumerate(self.vehicles):
            control = {"cmd_thrust": float(thrust[i]), "cmd_q": quat_xyzw_from_matrix(attitude[i])}
            self.states[i] = vehicle.step(self.states[i], control, dt)
        self.t += dt


def rotorpy_wind(kind: str, args: dict, count: int) -> list:
    """``count`` instances of a RotorPy wind model by class name (e.g. 'ConstantWind',
    'SinusoidWind', 'LadderWind', 'DrydenWind'), list arguments turned into arrays."""
    _import_rotorpy()
    import rotorpy.wind.default_winds as default_winds

    modules = [default_winds]
    try:
        import rotorpy.wind.dryden_winds as dryden_winds

        modules.append(dryden_winds)
    except ImportError:  # pragma: no cover - optional in RotorPy
        pass
    for module in modules:
        cls = getattr(module, kind, None)
        if isinstance(cls, type):
            kwargs = {
                k: np.asarray(v, dtype=float) if isinstance(v, list) else v for k, v in args.items()
            }
            return [cls(**kwargs) for _ in range(count)]
    raise ValueError(f"RotorPy has no wind model '{kind}'")

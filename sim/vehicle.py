"""The vehicle: dynamics + eq. 25 + finite-time attitude law + mixer, behind one step API.

``Vehicle.step(setpoint)`` advances exactly one physics step of ``1 / rate_hz`` seconds and
returns the new ``TrueState``; ``setpoint=None`` means motors off (disarmed). ``Vehicle.track``
runs a whole reference trajectory in one compiled loop (offline tracking, ``uavmission
simulate``). The closed loop of one step is a single numba kernel on a flat state vector
(``sim.closed_loop.closed_loop_step``); the records going in and out (``Disturbances``,
``TrueState``, ``TrackResult``) are defined in ``sim.vehicle_types`` and re-exported here.

Setpoint semantics (PX4 TrajectorySetpoint), per axis: finite position -> position control with
velocity and acceleration as feed-forward (NaN feed-forward = 0); NaN position with finite
velocity -> velocity control; only acceleration finite -> acceleration only; nothing finite on
an axis -> ``SetpointError``. Yaw: finite ``yaw_rad`` -> heading; NaN yaw with finite
``yaw_rate_rad_s`` -> the heading reference integrates the rate; both NaN -> hold the heading
the vehicle had when it entered that mode.

Sampled references: Omega_d and Omegadot_d are backward differences of R_d at the physics step,
right for a reference that changes every step (``track``). A setpoint stream sampled slower than
that (offboard at 20-100 Hz) leaves small steps in R_d, and each would be a rate spike; set
``reference_period_s`` to the stream's period and the differences go through a second-order
filter at ``1 / period`` (the built-in MAVLink vehicle does so in OFFBOARD; see the
``sim.navigator`` docstring for the measured effect). Default 0: unchanged behaviour.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from links.messages import Setpoint
from sim.airframes import AirframeParams, load_airframe
from sim.closed_loop import (
    C_ATTERR,
    C_DOMF,
    C_OMDP,
    C_OMF,
    C_RD,
    C_RDP,
    NC,
    NPRM,
    NX,
    PM_ADOWN,
    PM_AUP,
    PM_CBD,
    PM_CRD,
    PM_DOMDMAX,
    PM_EPS,
    PM_EPSPSI,
    PM_FCOLMAX,
    PM_FCOLMIN,
    PM_FLOOR,
    PM_FMAX,
    PM_G,
    PM_GA,
    PM_GSTD,
    PM_H,
    PM_KAPPA,
    PM_KP,
    PM_M,
    PM_MINV,
    PM_OMDMAX,
    PM_P,
    PM_PEMAX,
    PM_REFW,
    PM_TILT,
    PM_VEMAX,
    PM_WIND,
    ST_OK,
    ST_SETPOINT,
    STATUS_MESSAGES,
    X_ACC,
    X_F,
    X_LANDED,
    X_NEWTON,
    X_OM,
    X_POS,
    X_R,
    X_ROT,
    X_T,
    X_VEL,
    closed_loop_step,
    track_loop,
)
from sim.control.gains import ControllerGains
from sim.errors import NumericalError, SetpointError, SimError
from sim.mixer import lag_coefficient, mix
from sim.so3 import quat_from_rotation, rotation_from_quat, rotation_z
from sim.vehicle_types import Disturbances, TrackResult, TrueState

FloatArray = NDArray[np.float64]

# Disturbances, TrueState and TrackResult live in sim.vehicle_types; they are re-exported here
# because ``sim.vehicle`` is the documented entry point (docs/simulator.md).
__all__ = ["Disturbances", "TrackResult", "TrueState", "Vehicle", "hover_setpoint"]


def _vec3(value: ArrayLike, what: str) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SetpointError(f"{what} must be three numbers, got {value!r}") from None
    if arr.shape != (3,):
        raise SetpointError(f"{what} must have shape (3,), got shape {arr.shape}")
    return arr


class Vehicle:
    """A simulated quadrotor: LGVI dynamics, eq. 25 + finite-time attitude control, mixer.

    Parameters
    ----------
    airframe : AirframeParams or str
        Parameters, or a preset name / TOML path for ``load_airframe``.
    rate_hz : float
        Physics and control rate; one ``step`` advances ``1 / rate_hz`` seconds.
    disturbances : Disturbances or None
        None = the ideal model (no aerodynamics, no noise).
    seed : int
        Seeds every random draw (gusts, sensor noise): two vehicles with equal seeds and inputs
        produce identical states.
    position_ned_m, yaw_rad :
        Initial pose, at rest and level. Above the floor the rotors start at hover thrust (the
        vehicle is hovering there); on the floor they start stopped.
    gains : ControllerGains or None
        None = ``ControllerGains.for_airframe(airframe)``.
    gravity_m_s2, floor_d_m :
        Gravity and the D coordinate of the floor plane (default 0).
    """

    def __init__(
        self,
        airframe: AirframeParams | str = "x500",
        rate_hz: float = 500.0,
        disturbances: Disturbances | None = None,
        seed: int = 0,
        position_ned_m: ArrayLike = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        gains: ControllerGains | None = None,
        gravity_m_s2: float = 9.81,
        floor_d_m: float = 0.0,
    ) -> None:
        if not isinstance(airframe, AirframeParams):
            airframe = load_airframe(airframe)
        if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= 1e5):
            raise SimError(f"rate_hz must be within [1, 1e5], got {rate_hz}")
        if not (math.isfinite(gravity_m_s2) and gravity_m_s2 > 0.0):
            raise SimError(f"gravity must be > 0, got {gravity_m_s2}")
        if not math.isfinite(floor_d_m):
            raise SimError(f"floor_d_m must be finite, got {floor_d_m}")
        self._airframe = airframe
        self._rate_hz = float(rate_hz)
        self._h = 1.0 / self._rate_hz
        self._dist = disturbances
        self._seed = int(seed)
        self._gains = gains if gains is not None else ControllerGains.for_airframe(airframe)
        self._g = float(gravity_m_s2)
        self._floor = float(floor_d_m)
        self._build_params()
        self.reset(position_ned_m, yaw_rad)

    # ---- construction helpers ----
    def _build_params(self) -> None:
        a, gn, d, h = self._airframe, self._gains, self._dist, self._h
        prm = np.zeros(NPRM)
        prm[PM_M] = a.mass_kg
        prm[PM_G] = self._g
        prm[PM_H] = h
        prm[PM_FMAX] = a.rotor_thrust_max_newton
        prm[PM_AUP] = lag_coefficient(a.motor_time_constant_up_s, h)
        prm[PM_ADOWN] = lag_coefficient(a.motor_time_constant_down_s, h)
        prm[PM_FLOOR] = self._floor
        if d is not None:
            prm[PM_CRD] = a.rotor_drag_coefficient_n_s_m if d.rotor_drag else 0.0
            prm[PM_CBD] = a.body_drag_coefficient_n_s_m if d.body_drag else 0.0
            prm[PM_WIND : PM_WIND + 3] = d.wind_ned_m_s
            prm[PM_GSTD] = d.gust_std_m_s
            prm[PM_GA] = math.exp(-h / d.gust_time_constant_s)
        prm[PM_P] = gn.p
        prm[PM_KAPPA] = gn.kappa
        prm[PM_KP] = gn.k_p
        prm[PM_EPS] = gn.eps_s
        prm[PM_EPSPSI] = gn.eps_psi
        ainv0 = np.linalg.inv(a.allocation)[:, 0]
        prm[PM_FCOLMAX] = gn.collective_max_fraction * a.rotor_thrust_max_newton / ainv0.max()
        total_max = a.rotor_thrust_max_newton / ainv0.max()
        prm[PM_FCOLMIN] = min(gn.collective_min_fraction * total_max, 0.5 * a.mass_kg * self._g)
        prm[PM_TILT] = gn.tilt_max_rad
        prm[PM_PEMAX] = gn.position_error_max_m
        prm[PM_VEMAX] = gn.vertical_error_max_m
        prm[PM_MINV] = gn.min_vertical_thrust_fraction
        prm[PM_OMDMAX] = gn.desired_rate_max_rad_s
        prm[PM_DOMDMAX] = gn.desired_rate_dot_max_rad_s2
        self._prm = prm
        J = np.ascontiguousarray(a.inertia)
        A = np.ascontiguousarray(a.allocation)
        self._mats = (
            J,
            np.ascontiguousarray(np.linalg.inv(J)),
            np.ascontiguousarray(np.array(gn.L_nm, dtype=np.float64)),
            np.array(gn.morse_weights, dtype=np.float64),
            np.array(gn.position_gain_n_m, dtype=np.float64),
            np.array(gn.velocity_gain_n_s_m, dtype=np.float64),
            A,
            np.ascontiguousarray(np.linalg.inv(A)),
        )
        self._nan_sp = np.full(11, np.nan)
        self._zero3 = np.zeros(3)

    def reset(
        self,
        position_ned_m: ArrayLike = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        attitude_q_wxyz: ArrayLike | None = None,
    ) -> TrueState:
        """Place the vehicle at rest, level, at ``position_ned_m`` with heading ``yaw_rad``.

        ``attitude_q_wxyz`` (a unit quaternion, FRD body to NED) starts it at that attitude
        instead of level (upset-recovery studies); ``yaw_rad`` is then ignored.
        Re-seeds the random streams (so a reset vehicle repeats itself exactly).
        """
        pos = np.asarray(position_ned_m, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise SimError(f"initial position must be three finite numbers, got {position_ned_m!r}")
        if not math.isfinite(yaw_rad):
            raise SimError(f"initial yaw must be finite, got {yaw_rad}")
        R0 = rotation_z(float(yaw_rad))
        if attitude_q_wxyz is not None:
            q = np.asarray(attitude_q_wxyz, dtype=np.float64)
            if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1) > 1e-6:
                raise SimError(
                    f"initial attitude must be a unit quaternion, got {attitude_q_wxyz!r}"
                )
            R0 = rotation_from_quat(q / np.linalg.norm(q))
        pos = pos.copy()
        pos[2] = min(pos[2], self._floor)  # never start below the floor
        x = np.zeros(NX)
        x[X_POS : X_POS + 3] = pos
        x[X_R : X_R + 9] = R0.ravel()
        airborne = pos[2] < self._floor
        if airborne:
            x[X_ROT : X_ROT + 4] = mix(
                self._airframe.mass_kg * self._g, self._zero3, self._mats[7], self._prm[PM_FMAX]
            )
            x[X_F] = float(np.sum(x[X_ROT : X_ROT + 4]))
        x[X_LANDED] = 0.0 if airborne else 1.0
        self._x = x
        self._c = np.zeros(NC)
        self._c[C_RDP : C_RDP + 9] = x[X_R : X_R + 9]
        self._c[C_RD : C_RD + 9] = x[X_R : X_R + 9]
        self._rng = np.random.default_rng(self._seed)
        self._noise: FloatArray | None = None
        self._gust_noise = np.zeros(3)
        self._draw_noise()
        return self.state

    def _draw_noise(self) -> None:
        d = self._dist
        if d is None:
            return
        if d.gust_std_m_s > 0.0:
            self._gust_noise = self._rng.standard_normal(3)
        if d.has_sensor_noise:
            std = np.repeat(
                [
                    d.position_noise_std_m,
                    d.velocity_noise_std_m_s,
                    d.attitude_noise_std_rad,
                    d.gyro_noise_std_rad_s,
                ],
                3,
            )
            self._noise = std * self._rng.standard_normal(12)

    # ---- public API ----
    @property
    def airframe(self) -> AirframeParams:
        """The airframe parameters."""
        return self._airframe

    @property
    def rate_hz(self) -> float:
        """Physics/control rate [Hz]."""
        return self._rate_hz

    @property
    def dt_s(self) -> float:
        """Step length 1 / rate_hz [s]."""
        return self._h

    @property
    def gains(self) -> ControllerGains:
        """The controller gains in use."""
        return self._gains

    @property
    def reference_period_s(self) -> float:
        """Sample period [s] of the setpoints fed to ``step`` (0 = a new one every step)."""
        w = float(self._prm[PM_REFW])
        return 1.0 / w if w > 0.0 else 0.0

    @reference_period_s.setter
    def reference_period_s(self, period_s: float) -> None:
        """Declare that the reference changes only every ``period_s`` seconds (a sampled
        stream, held or extrapolated between samples); 0 = every step (plain differences).

        Omega_d and Omegadot_d are then taken from R_d's one-step difference through a critically
        damped second-order filter of natural frequency ``1 / period_s`` (at most ``0.5 / h``):
        the rate spike each sample's small step in R_d makes becomes that sample period's mean
        rate. Measured (x500, 500 Hz, stream extrapolated by ``sim.navigator``): the 50 Hz
        figure-8 of tests/sim 32 mm RMS with plain differences, 1.6 mm filtered (offline,
        a reference every step: 1.1 mm).
        """
        p = float(period_s)
        if not (math.isfinite(p) and p >= 0.0):
            raise SimError(f"reference period must be finite and >= 0, got {period_s}")
        w = 0.0 if p == 0.0 else min(1.0 / p, 0.5 / self._h)
        if w > 0.0 and self._prm[PM_REFW] == 0.0:
            # Switched on mid-flight: start the filter at the last differenced rate, at rest.
            self._c[C_OMF : C_OMF + 3] = self._c[C_OMDP : C_OMDP + 3]
            self._c[C_DOMF : C_DOMF + 3] = 0.0
        self._prm[PM_REFW] = w

    @property
    def desired_rotation(self) -> FloatArray:
        """R_d of the last armed step (3, 3)."""
        return self._c[C_RD : C_RD + 9].reshape(3, 3).copy()

    @property
    def attitude_error_rad(self) -> float:
        """Angle of R_d^T R at the start of the last armed step [rad]."""
        return float(self._c[C_ATTERR])

    @property
    def newton_iterations(self) -> int:
        """Newton iterations of the last step's implicit solve."""
        return int(self._x[X_NEWTON])

    @property
    def state(self) -> TrueState:
        """The current true state (fresh arrays)."""
        x = self._x
        R = x[X_R : X_R + 9].reshape(3, 3).copy()
        return TrueState(
            t_s=float(x[X_T]),
            position_ned_m=x[X_POS : X_POS + 3].copy(),
            velocity_ned_m_s=x[X_VEL : X_VEL + 3].copy(),
            acceleration_ned_m_s2=x[X_ACC : X_ACC + 3].copy(),
            attitude_q_wxyz=quat_from_rotation(R),
            rotation_matrix=R,
            angular_velocity_frd_rad_s=x[X_OM : X_OM + 3].copy(),
            thrust_newton=float(x[X_F]),
            rotor_thrust_newton=x[X_ROT : X_ROT + 4].copy(),
            landed=bool(x[X_LANDED] > 0.5),
            _noise=self._noise,
        )

    def setpoint_vector(self, setpoint: Setpoint) -> FloatArray:
        """Validate a ``Setpoint`` into the kernel's (11,) vector; raises ``SetpointError``."""
        try:
            pos = setpoint.position_ned_m
            vel = setpoint.velocity_ned_m_s
            acc = setpoint.acceleration_ned_m_s2
            yaw = float(setpoint.yaw_rad)
            rate = float(setpoint.yaw_rate_rad_s)
        except (AttributeError, TypeError, ValueError):
            raise SetpointError(f"expected a links.messages.Setpoint, got {setpoint!r}") from None
        sp = np.empty(11)
        sp[0:3] = _vec3(pos, "setpoint position_ned_m")
        sp[3:6] = _vec3(vel, "setpoint velocity_ned_m_s")
        sp[6:9] = _vec3(acc, "setpoint acceleration_ned_m_s2")
        sp[9] = yaw
        sp[10] = rate
        vals = sp.tolist()  # plain floats: math.* on them is far cheaper than numpy reductions
        if any(math.isinf(x) for x in vals):
            names: tuple[str, ...] = ("position_ned_m",) * 3 + ("velocity_ned_m_s",) * 3
            names += ("acceleration_ned_m_s2",) * 3 + ("yaw_rad", "yaw_rate_rad_s")
            which = sorted({n for n, x in zip(names, vals, strict=True) if math.isinf(x)})
            raise SetpointError(
                f"setpoint {', '.join(which)} must be finite or NaN (not commanded), not inf"
            )
        bad = [
            "NED"[i]
            for i in range(3)
            if math.isnan(vals[i]) and math.isnan(vals[3 + i]) and math.isnan(vals[6 + i])
        ]
        if bad:
            raise SetpointError(
                f"setpoint commands nothing on axis {','.join(bad)}: give a position, velocity "
                "or acceleration (NaN everywhere is only valid for yaw)"
            )
        return sp

    def step(self, setpoint: Setpoint | None) -> TrueState:
        """Advance one physics step of ``1 / rate_hz`` s; ``None`` = disarmed (motors off).

        Raises ``SetpointError`` for a malformed setpoint and ``NumericalError`` if the
        integration fails (the state is then left at the last good step).
        """
        if setpoint is None:
            sp, armed = self._nan_sp, False
        else:
            sp, armed = self.setpoint_vector(setpoint), True
        self._step_vector(sp, armed)
        return self.state

    def step_vector(self, sp: FloatArray, armed: bool = True) -> None:
        """Fast path: advance one step with an already validated (11,) setpoint vector
        ``[pos(3), vel(3), acc(3), yaw, yaw_rate]``; read ``state`` afterwards if needed."""
        self._step_vector(np.asarray(sp, dtype=np.float64), armed)

    def _step_vector(self, sp: FloatArray, armed: bool) -> None:
        st = closed_loop_step(self._x, self._c, sp, armed, self._gust_noise, self._prm, *self._mats)
        if st != ST_OK:
            self._raise(st)
        self._draw_noise()

    def _raise(self, st: int) -> None:
        if st == ST_SETPOINT:
            raise SetpointError("setpoint commands nothing on some axis")
        raise NumericalError(
            f"{STATUS_MESSAGES.get(st, 'unknown failure')} at t = {self._x[X_T]:.4f} s"
        )

    def track(
        self,
        t_s: ArrayLike,
        position_ned_m: ArrayLike,
        velocity_ned_m_s: ArrayLike | None = None,
        acceleration_ned_m_s2: ArrayLike | None = None,
        yaw_rad: ArrayLike | float | None = None,
        start_at_rest: bool = True,
    ) -> TrackResult:
        """Track a sampled reference trajectory in one compiled loop (offline tracking).

        The reference (``t_s`` (K,) increasing, positions (K, 3), optional velocities and
        accelerations as feed-forward, yaw (K,) or a constant; default 0) is linearly
        interpolated at the vehicle's step times from ``t_s[0]`` to ``t_s[-1]``. With
        ``start_at_rest`` the vehicle is first reset, hovering at rest at the first sample.
        """
        t = np.asarray(t_s, dtype=np.float64)
        p = np.asarray(position_ned_m, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or p.shape != (t.size, 3):
            raise SetpointError(
                "trajectory needs t_s (K,) and position (K, 3) with K >= 2, "
                f"got {t.shape} and {p.shape}"
            )
        if not np.all(np.diff(t) > 0):
            raise SetpointError("trajectory times must be strictly increasing")
        arrays = [p]
        for arr, name in ((velocity_ned_m_s, "velocity"), (acceleration_ned_m_s2, "acceleration")):
            if arr is None:
                arrays.append(np.zeros_like(p))
            else:
                a = np.asarray(arr, dtype=np.float64)
                if a.shape != p.shape:
                    raise SetpointError(
                        f"trajectory {name} must have shape {p.shape}, got {a.shape}"
                    )
                arrays.append(a)
        if yaw_rad is None:
            yaw = np.zeros(t.size)
        else:
            yaw = np.broadcast_to(np.asarray(yaw_rad, dtype=np.float64), t.shape).astype(np.float64)
        for a in [*arrays, t, yaw]:
            if not np.all(np.isfinite(a)):
                raise SetpointError("trajectory contains NaN or inf")
        if start_at_rest:
            self.reset(p[0], float(yaw[0]))
        h = self._h
        n = math.floor((t[-1] - t[0]) / h + 1e-9)
        if n < 2:
            raise SetpointError(
                f"trajectory lasts {t[-1] - t[0]:.3g} s, shorter than two simulation steps"
            )
        tk = t[0] + h * np.arange(n + 1)  # step k uses the reference at tk[k], ends at tk[k+1]

        def interp(a: FloatArray, times: FloatArray) -> FloatArray:
            return np.stack([np.interp(times, t, a[:, i]) for i in range(a.shape[1])], axis=1)

        sps = np.empty((n, 11))
        sps[:, 0:3] = interp(arrays[0], tk[:-1])
        sps[:, 3:6] = interp(arrays[1], tk[:-1])
        sps[:, 6:9] = interp(arrays[2], tk[:-1])
        sps[:, 9] = np.interp(tk[:-1], t, np.unwrap(yaw))
        sps[:, 10] = np.nan
        gust = np.zeros((n, 3))
        if self._dist is not None and self._dist.gust_std_m_s > 0.0:
            gust = self._rng.standard_normal((n, 3))
        out_x = np.empty((n, NX))
        out_c = np.empty((n, NC))
        st, k = track_loop(self._x, self._c, sps, gust, self._prm, *self._mats, out_x, out_c)
        if st != ST_OK:
            raise NumericalError(f"{STATUS_MESSAGES.get(st, 'failure')} at step {k} of tracking")
        return TrackResult(
            t_s=tk[1:].copy(),
            position_ned_m=out_x[:, X_POS : X_POS + 3].copy(),
            velocity_ned_m_s=out_x[:, X_VEL : X_VEL + 3].copy(),
            desired_position_ned_m=interp(arrays[0], tk[1:]),
            desired_velocity_ned_m_s=interp(arrays[1], tk[1:]),
            rotation=out_x[:, X_R : X_R + 9].reshape(n, 3, 3).copy(),
            angular_velocity_frd_rad_s=out_x[:, X_OM : X_OM + 3].copy(),
            thrust_newton=out_x[:, X_F].copy(),
            rotor_thrust_newton=out_x[:, X_ROT : X_ROT + 4].copy(),
            attitude_error_rad=out_c[:, C_ATTERR].copy(),
        )


def hover_setpoint(position_ned_m: Sequence[float], yaw_rad: float = 0.0) -> Setpoint:
    """Convenience: hold ``position_ned_m`` at heading ``yaw_rad`` (zero feed-forward)."""
    return Setpoint.hold(np.asarray(position_ned_m, dtype=np.float64), yaw_rad)

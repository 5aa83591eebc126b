"""The flight core: commander, navigator, battery and fence, ticked at the navigator rate.

Like PX4's ``commander`` + ``navigator`` + ``battery_status`` seen from the physics: each tick
takes the vehicle's state, runs the commander (timers, failsafes, geofence action) and the
navigator, and leaves the :class:`sim.navigator.SetpointTrack` the physics follows until the
next tick. It also builds what others see of the vehicle (:class:`sim.snapshot.Snapshot`,
:class:`sim.snapshot.TruthSample`) and posts the events PX4 announces (STATUSTEXT, mission item
reached) to counted mailboxes the io thread sends. No I/O, no threads, no clock of its own.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from links.geo import GeoOrigin, ned_to_geodetic
from links.messages import FlightMode, Setpoint
from links.vocab import MavMissionType, WireMissionItem
from sim.battery import Battery, BatteryWarning
from sim.commander import Commander, Conditions, LandedState, Severity, battery_level
from sim.errors import SimError
from sim.flight_tasks import NavContext
from sim.geofence import Zone, breached, zones_from_items
from sim.mailbox import Mailbox
from sim.mission_exec import MissionState
from sim.navigator import Navigator, SetpointTrack
from sim.params import ParamTable
from sim.pathgen import PathGenerator
from sim.snapshot import Snapshot, TruthSample, euler_from_q

FloatArray = NDArray[np.float64]


class FlightCore:
    """The vehicle's decision-making between the physics and the links.

    Parameters
    ----------
    params
        The vehicle's parameter table (shared with the links' PARAM_* handlers).
    origin
        WGS-84 origin of local NED (home starts at ``start_ned_m``).
    system_id
        MAVLink system id (copied into each snapshot for the emitters).
    path_generator
        Smooth-path generator of the auto modes (None: built-in profile).
    """

    def __init__(
        self,
        params: ParamTable,
        origin: GeoOrigin,
        system_id: int,
        start_ned_m: FloatArray,
        path_generator: PathGenerator | None = None,
    ) -> None:
        self.params = params
        self.origin = origin
        self.system_id = system_id
        self.commander = Commander(params)
        self.navigator = Navigator(self.commander, origin, path_generator)
        self.navigator.set_home(start_ned_m)
        p = params
        self.battery = Battery(
            p.real("BAT1_CAPACITY"),
            int(p.get("BAT1_N_CELLS")),
            p.real("BAT1_V_CHARGED"),
            p.real("BAT1_V_EMPTY"),
        )
        self.fence: list[Zone] = []
        self.track = SetpointTrack(None)
        #: STATUSTEXT (severity, text) and MISSION_ITEM_REACHED seqs for the io thread.
        self.statustext: Mailbox[tuple[int, str]] = Mailbox(64)
        self.reached: Mailbox[int] = Mailbox(64)
        #: Set by PARAM_SET of a gain: the vehicle is rebuilt at its next disarmed rest.
        self.gains_dirty = False
        self.landed_state = LandedState.ON_GROUND
        self._was_landed = True
        self._mission_state_seen = MissionState.NO_MISSION
        self._depletion_announced = False

    # ------------------------------------------------------------------ inputs
    def conditions(self, state: Any, t_s: float) -> Conditions:
        """What the commander's checks see now."""
        return Conditions(
            landed=state.landed,
            home_valid=self.navigator.home_valid,
            global_position_valid=True,
            mission_valid=self.navigator.executor.valid,
            offboard_signal=self.navigator.offboard_signal(t_s),
            battery_fraction=self.battery.remaining_fraction,
        )

    def load_items(self, mission_type: int, items: list[WireMissionItem]) -> None:
        """A completed upload (or a clear): a mission for the executor, or the fence."""
        if mission_type == MavMissionType.MISSION:
            self.navigator.executor.load(items)
        elif mission_type == MavMissionType.FENCE:
            self.fence, bad = zones_from_items(items, self.origin)
            self.commander.reset_geofence()
            if bad:
                self.statustext.append((Severity.WARNING, f"Geofence: {bad} items ignored"))

    # ------------------------------------------------------------------ the tick
    def tick(self, state: Any, vehicle: Any, dt_s: float) -> bool:
        """One navigator-rate update from the vehicle's ``state``; ``dt_s`` since the last.

        Returns True when the vehicle must be rebuilt where it stands (new gains, applied only
        disarmed on the ground).
        """
        t = state.t_s
        _, _, yaw = euler_from_q(state.attitude_q_wxyz)
        self.commander.update(self.conditions(state, t), t)
        why = None
        if self.commander.armed and not state.landed:
            why = breached(
                self.fence,
                state.position_ned_m,
                self.navigator.home_ned_m,
                self.params.real("GF_MAX_HOR_DIST"),
                self.params.real("GF_MAX_VER_DIST"),
            )
        if self.commander.geofence(why, state.landed, t):
            self.navigator.reset_mode_task()  # e.g. a reposition in HOLD: stop here
        armed = self.commander.armed
        ctx = NavContext(
            t, state.position_ned_m, state.velocity_ned_m_s, yaw, state.landed, armed, self.params
        )
        out = self.navigator.update(ctx)
        sp = out.setpoint
        rebuild = False
        if sp is None or not armed:
            self.track = SetpointTrack(None)
            if not armed and state.landed and self.gains_dirty:
                self.gains_dirty = False
                rebuild = True
        else:
            try:
                vec = vehicle.setpoint_vector(sp)
            except SimError:
                # A client setpoint that commands nothing on some axis: hold instead.
                vec = vehicle.setpoint_vector(Setpoint.hold(state.position_ned_m, yaw))
            self.track = self.navigator.setpoint_track(vec, t)
            if hasattr(vehicle, "reference_period_s"):
                offboard = self.commander.mode is FlightMode.OFFBOARD
                # The controller filters Omega_d at the stream's period (sim.navigator).
                vehicle.reference_period_s = self.navigator.offboard_period_s if offboard else 0.0
        self.landed_state = out.landed_state
        # PX4's land detector and navigator announce these events in STATUSTEXT.
        if state.landed != self._was_landed:
            self._was_landed = state.landed
            self.statustext.append(
                (Severity.INFO, "Landing detected" if state.landed else "Takeoff detected")
            )
        mstate = self.navigator.executor.state
        if mstate is MissionState.COMPLETE and self._mission_state_seen is not mstate:
            self.statustext.append((Severity.INFO, "Mission finished"))
        self._mission_state_seen = mstate
        for seq in out.mission.reached:
            self.reached.append(seq)
        # BAT1_CAPACITY takes effect when set, as in PX4 (a PARAM_SET before a long flight).
        self.battery.capacity_mah = max(self.params.real("BAT1_CAPACITY"), 1.0)
        if self.battery.depleted and self.track.motors_on:
            # An empty pack cannot power the motors: they stop, whatever the mode says (the
            # battery failsafe exists to land before this).
            self.track = SetpointTrack(None)
            if not self._depletion_announced:
                self._depletion_announced = True
                self.statustext.append((Severity.EMERGENCY, "Battery depleted: motors stopped"))
        self.battery.step(dt_s, state.thrust_newton, self.track.motors_on)
        return rebuild

    def fallback_hold(self, state: Any, vehicle: Any) -> None:
        """After a navigator error: hold where the vehicle is (in the air), in HOLD."""
        if self.commander.armed and not state.landed:
            _, _, yaw = euler_from_q(state.attitude_q_wxyz)
            vec = vehicle.setpoint_vector(Setpoint.hold(state.position_ned_m, yaw))
            self.track = SetpointTrack(vec, state.t_s)
            self.track.moving = False
            self.commander.force_mode(FlightMode.HOLD, state.t_s)

    def physics_failure(self, err: Exception, t_s: float) -> None:
        """The physics model failed (and was rebuilt on the ground): announce, force disarm."""
        self.statustext.append((Severity.EMERGENCY, f"Physics failure: {err}"[:50]))
        self.commander.request_disarm(Conditions(landed=True), t_s, force=True)

    # ------------------------------------------------------------------ outputs
    def snapshot(self, state: Any, thrust_max_newton: float) -> Snapshot:
        """The vehicle as the emitters see it now."""
        roll, pitch, yaw = euler_from_q(state.attitude_q_wxyz)
        b = self.battery.reading()
        ex = self.navigator.executor
        vec = self.track.vector
        home_valid = self.navigator.home_valid
        level = battery_level(b.remaining_fraction, self.params)
        prearm = level < BatteryWarning.CRITICAL and home_valid
        return Snapshot(
            t_s=state.t_s,
            position_ned_m=state.position_ned_m,
            velocity_ned_m_s=state.velocity_ned_m_s,
            acceleration_ned_m_s2=state.acceleration_ned_m_s2,
            attitude_q_wxyz=state.attitude_q_wxyz,
            angular_velocity_frd_rad_s=state.angular_velocity_frd_rad_s,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            thrust_newton=state.thrust_newton,
            thrust_fraction=max(0.0, min(1.0, state.thrust_newton / thrust_max_newton)),
            landed=state.landed,
            landed_state=self.landed_state,
            armed=self.commander.armed,
            mode=self.commander.mode,
            failsafe=self.commander.in_failsafe,
            battery_voltage_v=b.voltage_v,
            battery_cell_v=b.cell_voltage_v,
            battery_cells=b.n_cells,
            battery_current_a=b.current_a,
            battery_consumed_mah=b.consumed_mah,
            battery_fraction=b.remaining_fraction,
            battery_time_remaining_s=b.time_remaining_s,
            battery_warning=int(level),
            home_ned_m=self.navigator.home_ned_m.copy(),
            setpoint_position_ned_m=None if vec is None else vec[0:3].copy(),
            mission_seq=ex.current_seq,
            mission_total=len(ex.items),
            mission_state=ex.state,
            prearm_ok=prearm,
            origin=self.origin,
            system_id=self.system_id,
        )

    def truth_sample(self, state: Any) -> TruthSample:
        """One ground-truth sample for ``--log``."""
        lla = ned_to_geodetic(self.origin, state.position_ned_m)
        vec = self.track.vector
        return TruthSample(
            state.t_s,
            state.position_ned_m,
            state.velocity_ned_m_s,
            state.attitude_q_wxyz,
            self.commander.mode.name,
            self.commander.armed,
            state.thrust_newton,
            100.0 * self.battery.remaining_fraction,
            None if vec is None else vec[0:3].copy(),
            (float(lla[0]), float(lla[1]), float(lla[2])),
        )

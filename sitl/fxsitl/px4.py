"""PX4 multicopter behaviour as seen over MAVLink: modes, OFFBOARD rules, failsafes. Sans-IO.

What is modelled (PX4 v1.14-like):
  * HEARTBEAT: autopilot MAV_AUTOPILOT_PX4 (12), type QUADROTOR, custom_mode =
    main_mode << 16 | sub_mode << 24, base_mode = CUSTOM_MODE_ENABLED | SAFETY_ARMED when armed
    | PX4's mode flags (POSCTL: MANUAL_INPUT|STABILIZE|GUIDED, AUTO/OFFBOARD:
    AUTO|STABILIZE|GUIDED); system_status STANDBY disarmed, ACTIVE armed.
  * Modes: POSCTL (3/0) and Hold = AUTO.LOITER (4/3) brake and hold position; AUTO.TAKEOFF
    (4/2) climbs to MIS_TAKEOFF_ALT (parameter, default 2.5 m; latched when the mode is
    entered, NAV_TAKEOFF's param7 is ignored) at 1.5 m/s then switches to Hold; AUTO.LAND (4/6)
    descends at 0.7 m/s and disarms on touchdown; OFFBOARD (6/x) follows external setpoints.
    On the point mass an acceleration-only setpoint is answered as PX4 SIH answers it
    (``RESPONSE_*`` below: horizontal dead time 0.12 s then lag 0.06 s, vertical lag 0.06 s;
    the stub's own modes fly without it). The rigid body flies PX4's attitude and rate loops
    itself, which make most of that response; the personality adds only the rest there, a
    horizontal dead time of ``RIGID_RESPONSE_DELAY`` (0.025 s). SIH's airframe adds a linear
    drag (``SIH_DRAG``, ``--drag 1``); the paper's scenarios fly the paper's airframe
    (Pi = 0.01).
    Other modes are answered DENIED (the stub has no RC and no mission).
  * OFFBOARD entry needs accepted setpoints streamed for >= 1 s (no gap > 0.5 s), else
    TEMPORARILY_REJECTED with a STATUSTEXT; ``reject_offboard`` rejects the first N requests.
  * Offboard loss: no accepted setpoint for COM_OF_LOSS_T -> COM_OBL_RC_ACT (0 Position,
    4 Land, 5 Hold). Never re-enters OFFBOARD by itself.
  * Arming: param1 = 1 (preflight check: no failsafe latched, not OFFBOARD without a live
    stream, armable mode); 21196 in param2 only forces a disarm in the air. Auto-disarm
    COM_DISARM_PRFLT s after arming if it never took off, COM_DISARM_LAND s after landing.
"""

from __future__ import annotations

import math

from .autopilot import (ACCEPTED, DENIED, MODE_FLAG_ARMED, MODE_FLAG_AUTO, MODE_FLAG_CUSTOM,
                        MODE_FLAG_GUIDED, MODE_FLAG_MANUAL, MODE_FLAG_STABILIZE, SEV_CRITICAL,
                        SEV_INFO, SEV_WARNING, STATE_ACTIVE, STATE_STANDBY,
                        TEMPORARILY_REJECTED, TYPE_QUADROTOR, LAND_DETECT_S, Autopilot, Estimate,
                        StartState, Target)
from .dynamics import ActuationResponse, ActuatorCommand
from .params import BYTEWISE, INT32, REAL32, ParamSpec, ParamTable
from .poscontrol import Limits, PosVelGains, Targets

AUTOPILOT_PX4 = 12

#: Mode name -> (main_mode, sub_mode).
MODES: dict[str, tuple[int, int]] = {
    "POSCTL": (3, 0),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "LAND": (4, 6),
    "OFFBOARD": (6, 0),
}

TAKEOFF_ALT = 2.5      # MIS_TAKEOFF_ALT, m above the ground
TAKEOFF_SPEED = 1.5    # MPC_TKO_SPEED, m/s
TAKEOFF_ACCEPT = 0.15  # m: altitude reached
LAND_SPEED = 0.7       # MPC_LAND_SPEED, m/s
# How the personality answers an acceleration-only setpoint on the point mass, fitted to PX4
# SITL with SIH (v1.14-like, OFFBOARD, hovering) recorded answering steps and chirps on one
# axis at a time: tests/fixtures/real-traces/px4/{step,chirp}-{x,y,z}.csv (applied = central
# difference of SIH's 50 Hz true velocity). A grid search of dead time x lag x drag over the
# model "applied = command delayed by RESPONSE_DELAY, through a first-order lag, minus
# SIH_DRAG v" puts the horizontal optimum at 0.12 s / 0.06 s / 1.0 per s (residual 17-18 %
# of the signal RMS on the steps, 25-29 % on the chirps; 0.11/0.07 and 0.13/0.05 s fit as
# well, so the delay is known to about +-0.01 s; a single 0.15 s lag with the same drag
# leaves 20-34 %). Vertically (thrust only, no tilt to build up) the optimum has no dead time
# (0-0.02 s) and a 0.04-0.06 s lag, same drag: residual 27 % (step) and 38 % (chirp), which
# is the traces' own noise (their residual to a 9-sample moving average is 27 % and 38 %:
# the vertical commands are small, 0.3-0.5 m/s^2). The dead time is PX4's attitude and rate
# loops tilting the airframe, the lags SIH's motor and thrust response.
# ``tests/test_conformance.py`` replays the traces and holds the stub to them.
# ``vehicle.build_plant`` takes the point mass's default 0.05 s out of its own lag for both
# personalities (``--lag`` beyond it still adds). The tilt limit is the point mass's
# MPC_TILTMAX_AIR (``--tilt-max``).
#: s: dead time of the horizontal response (the attitude and rate loops).
RESPONSE_DELAY = 0.12
#: s: first-order lag of the horizontal response after the dead time.
RESPONSE_LAG = 0.06
#: s: first-order lag of the vertical response (no dead time: thrust acts directly).
RESPONSE_LAG_Z = 0.06
# On the rigid body (``--model rigidbody``, SIH's airframe and PX4's default attitude and rate
# gains, see dynamics.RigidBody) the response above is mostly the body's own: its step
# response alone fits a 0.08 s dead time then a 0.08 s lag (63 % at 0.172 s; SIH's 0.12 s +
# 0.06 s reach it at 0.18 s), and it meets the point mass's tolerances on the traces without
# anything added (horizontal step 17.1/18.5 %, chirp 27.8/31.6 %). Replaying the same traces
# on it through a horizontal dead time d (no lag), d = 0, 0.01, ... 0.12 s: the optimum is
# 0.02-0.03 s (step 14.9/16.7 %, chirp 24.8/28.9 % at 0.025 s), 0.06 s is back to 18-35 %,
# and SIH's whole 0.12 s on top of the loops misses by far (33-60 %). Raising or lowering
# MC_ROLL_P/MC_PITCH_P (4-12 instead of 6.5) with any d fits no better, so the gains stay
# PX4's. Vertically the optimum adds nothing (26.6 % / 38.0 %, as on the point mass: the
# traces' noise). The 0.025 s is the part of PX4's response the body's loops do not make,
# presumably the setpoint's way to the attitude controller (MAVLink receiver, position
# controller; not measured apart). With it the body reaches 63 % of a step 0.20 s after it.
#: s: dead time the personality adds to the horizontal acceleration setpoint on the rigid
#: body, before its attitude loop.
RIGID_RESPONSE_DELAY = 0.025
#: 1/s: the linear drag Pi (-Pi v) of PX4 SIH's airframe: SIH_KDV = 1 N/(m/s) on SIH's 1 kg,
#: as fitted above on every axis (0.9-1.1 fit within a percent). A property of the airframe,
#: not of the autopilot: ``--drag 1`` flies it; the stub's default is the paper's Pi = 0.01.
SIH_DRAG = 1.0

OBL_ACTIONS = {0: "POSCTL", 4: "LAND", 5: "HOLD"}


def custom_mode_of(mode: str) -> int:
    """HEARTBEAT custom_mode of a mode name."""
    main, sub = MODES[mode]
    return main << 16 | sub << 24


def mode_of(main: int, sub: int) -> str | None:
    """Mode name for a (main, sub) request, None if the stub does not simulate it."""
    if main == 3:
        return "POSCTL"
    if main == 6:
        return "OFFBOARD"
    if main == 4:
        return {2: "TAKEOFF", 3: "HOLD", 6: "LAND"}.get(sub)
    return None


def px4_params() -> ParamTable:
    """PX4's parameters served by the stub (component 1, INT32 encoded byte-wise)."""
    specs = [
        ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "s", "Offboard loss timeout"),
        ParamSpec("COM_OBL_RC_ACT", INT32, 5, 0, 5, "",
                  "Offboard loss action: 0 Position, 4 Land, 5 Hold", allowed=(0, 4, 5)),
        ParamSpec("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 20.0, "s",
                  "Auto-disarm if not taken off (<0 disables)"),
        ParamSpec("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "s",
                  "Auto-disarm after landing (<0 disables)"),
        ParamSpec("MPC_XY_P", REAL32, 0.95, 0.0, 2.0, "1/s", "Horizontal position P"),
        ParamSpec("MPC_Z_P", REAL32, 1.0, 0.0, 1.5, "1/s", "Vertical position P"),
        ParamSpec("MPC_XY_VEL_P_ACC", REAL32, 1.8, 1.2, 5.0, "1/s", "Horizontal velocity P"),
        ParamSpec("MPC_XY_VEL_I_ACC", REAL32, 0.4, 0.0, 60.0, "1/s^2", "Horizontal velocity I"),
        ParamSpec("MPC_XY_VEL_D_ACC", REAL32, 0.2, 0.1, 2.0, "", "Horizontal velocity D"),
        ParamSpec("MPC_Z_VEL_P_ACC", REAL32, 4.0, 2.0, 15.0, "1/s", "Vertical velocity P"),
        ParamSpec("MPC_Z_VEL_I_ACC", REAL32, 2.0, 0.2, 3.0, "1/s^2", "Vertical velocity I"),
        ParamSpec("MPC_Z_VEL_D_ACC", REAL32, 0.0, 0.0, 2.0, "", "Vertical velocity D"),
        # Last, so the indices above stay as they were. MAVSDK's Action::set_takeoff_altitude
        # sets it on PX4 (src/mavsdk/plugins/action/action_impl.cpp); PX4 declares it in
        # src/modules/navigator/mission_params.c (m above home, 0..80; the stub needs >= 0.5 m).
        ParamSpec("MIS_TAKEOFF_ALT", REAL32, TAKEOFF_ALT, 0.5, 80.0, "m",
                  "Takeoff altitude above home (AUTO.TAKEOFF)"),
        # Served only (the stub has no RTL mode): MAVSDK's get/set_return_to_launch_altitude
        # read and write it (action_impl.h RTL_RETURN_ALTITUDE_PARAM); PX4 declares it in
        # src/modules/navigator/rtl_params.c (m above home, 0..150, default 60).
        ParamSpec("RTL_RETURN_ALT", REAL32, 60.0, 0.0, 150.0, "m",
                  "Return altitude above home (RTL; not simulated)"),
        # Served for fxtrack, which reads them at connect (PX4's defaults and ranges from
        # src/modules/mc_pos_control/multicopter_*_params.c; the stub's own tilt is its
        # --tilt-max option, not this).
        ParamSpec("MPC_TILTMAX_AIR", REAL32, 45.0, 20.0, 89.0, "deg", "Largest tilt in air"),
        ParamSpec("MPC_ACC_HOR", REAL32, 3.0, 2.0, 15.0, "m/s^2",
                  "Horizontal acceleration of PX4's own position control"),
        ParamSpec("MPC_ACC_UP_MAX", REAL32, 4.0, 2.0, 15.0, "m/s^2", "Largest upward acceleration"),
        ParamSpec("MPC_ACC_DOWN_MAX", REAL32, 3.0, 2.0, 15.0, "m/s^2",
                  "Largest downward acceleration"),
        ParamSpec("MPC_JERK_MAX", REAL32, 8.0, 0.5, 500.0, "m/s^3",
                  "Jerk limit of PX4's own position modes"),
    ]
    return ParamTable(specs, BYTEWISE)


def gains_from(params: ParamTable) -> PosVelGains:
    """Typed gains snapshot from the MPC_* parameters."""
    return PosVelGains(
        xy_p=params["MPC_XY_P"], z_p=params["MPC_Z_P"],
        xy_vel_p=params["MPC_XY_VEL_P_ACC"], xy_vel_i=params["MPC_XY_VEL_I_ACC"],
        xy_vel_d=params["MPC_XY_VEL_D_ACC"], z_vel_p=params["MPC_Z_VEL_P_ACC"],
        z_vel_i=params["MPC_Z_VEL_I_ACC"], z_vel_d=params["MPC_Z_VEL_D_ACC"])


class Px4(Autopilot):
    """PX4 multicopter (see the module docstring)."""

    name = "px4"
    group_rule = False
    autopilot_type = AUTOPILOT_PX4
    force_arm_values = ()
    force_disarm_values = (21196.0,)
    arm_reject_result = TEMPORARILY_REJECTED

    def __init__(self, start: StartState, reject_offboard: int = 0) -> None:
        params = px4_params()
        super().__init__(start, params, gains_from(params), reject_offboard)
        self.takeoff_xy: tuple[float, float] | None = None
        self.takeoff_alt = TAKEOFF_ALT
        #: The response to an acceleration setpoint, off until ``use_airframe`` picks the
        #: part of PX4 SIH's response the airframe model does not make itself
        #: (``build_autopilot`` calls it).
        self.attitude = ActuationResponse()
        self.attitude_enabled = False
        #: Whether this control step flies an acceleration-only setpoint (set by ``track``).
        self.accel_path = False

    def use_airframe(self, model: str) -> None:
        """Answer acceleration-only setpoints as PX4 SIH does on the airframe ``model``:
        ``pointmass`` (no attitude loops of its own) the whole response, ``RESPONSE_*``;
        ``rigidbody`` (PX4's attitude and rate loops, see ``RIGID_RESPONSE_DELAY``) only the
        horizontal dead time its loops do not make."""
        if model == "pointmass":
            self.attitude = ActuationResponse(
                delay=(RESPONSE_DELAY, RESPONSE_DELAY, 0.0),
                tc=(RESPONSE_LAG, RESPONSE_LAG, RESPONSE_LAG_Z))
        elif model == "rigidbody":
            self.attitude = ActuationResponse(
                delay=(RIGID_RESPONSE_DELAY, RIGID_RESPONSE_DELAY, 0.0))
        else:
            raise ValueError(f"unknown airframe model {model!r} (pointmass, rigidbody)")
        self.attitude_enabled = True

    def control(self, now: float, est: Estimate, dt: float) -> ActuatorCommand:
        """The base command, then PX4 SIH's response (``use_airframe``; while flying an
        acceleration-only setpoint: the stub's own modes were tuned without it)."""
        self.accel_path = False
        base = super().control(now, est, dt)
        self.attitude.active = self.attitude_enabled and self.accel_path
        cmd = self.attitude.apply(base, dt)
        self.last_cmd = cmd
        return cmd

    def track(self, target: Target, est: Estimate, dt: float) -> ActuatorCommand:
        """Follow an external setpoint (see ``Autopilot.track``), noting an acceleration-only
        one for the response."""
        self.accel_path = target.accel_only
        return super().track(target, est, dt)

    def start_mode(self) -> str:
        return "HOLD" if self.start.airborne else "POSCTL"

    def takeover_mode(self) -> str:
        return "POSCTL"

    def param_changed(self, name: str) -> None:
        if name.startswith("MPC_"):
            self.pos_ctl.gains = gains_from(self.params)

    # -- heartbeat --------------------------------------------------------------------------

    def heartbeat(self) -> tuple[int, int, int, int, int]:
        base = MODE_FLAG_CUSTOM
        if self.mode == "POSCTL":
            base |= MODE_FLAG_MANUAL | MODE_FLAG_STABILIZE | MODE_FLAG_GUIDED
        else:
            base |= MODE_FLAG_AUTO | MODE_FLAG_STABILIZE | MODE_FLAG_GUIDED
        if self.armed:
            base |= MODE_FLAG_ARMED
        status = STATE_ACTIVE if self.armed else STATE_STANDBY
        return (TYPE_QUADROTOR, AUTOPILOT_PX4, base, custom_mode_of(self.mode), status)

    def offboard_active(self, now: float) -> bool:
        return self.mode == "OFFBOARD"

    def taking_off(self) -> bool:
        return self.mode == "TAKEOFF"

    def armable(self) -> bool:
        return self.mode in ("POSCTL", "HOLD", "TAKEOFF", "OFFBOARD")

    # -- commands ---------------------------------------------------------------------------

    def _handle_mode_cmd(self, p: tuple[float, ...], now: float, est: Estimate) -> int:
        if not all(math.isfinite(x) and 0 <= x < 2 ** 31 for x in p[:3]):
            return DENIED
        if int(p[0]) & MODE_FLAG_CUSTOM == 0:
            return DENIED
        return self._request(int(p[1]), int(p[2]), now, est)

    def request_custom_mode(self, base_mode: int, custom_mode: int, now: float,
                            est: Estimate) -> int:
        if base_mode & MODE_FLAG_CUSTOM == 0:
            return DENIED
        return self._request((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF, now, est)

    def _request(self, main: int, sub: int, now: float, est: Estimate) -> int:
        mode = mode_of(main, sub)
        if mode is None:
            self.text(SEV_WARNING, f"Mode {main}/{sub} not available in SITL stub")
            return DENIED
        if mode == "OFFBOARD" and self.mode != "OFFBOARD":
            if self.reject_offboard > 0:
                self.reject_offboard -= 1
                self.text(SEV_CRITICAL, "Switching to Offboard rejected (injected)")
                self.event(now, "offboard_rejected", reason="injected")
                return TEMPORARILY_REJECTED
            if self.stream_age(now) < 1.0:
                self.text(SEV_CRITICAL, "Switching to Offboard is currently not available")
                self.event(now, "offboard_rejected", reason="no_stream",
                           stream_age=round(self.stream_age(now), 6))
                return TEMPORARILY_REJECTED
        self.failsafe = False
        self.set_mode(mode, now, est, "command")
        return ACCEPTED

    def _takeoff_cmd(self, p: tuple[float, ...], now: float, est: Estimate) -> int:
        self.set_mode("TAKEOFF", now, est, "command")
        return ACCEPTED

    def _arm_denied(self, now: float, est: Estimate, forced: bool) -> str | None:
        if self.failsafe:
            return "failsafe active"
        if self.mode == "OFFBOARD" and self.stream_age(now) <= 0.0:
            return "no offboard signal"
        return super()._arm_denied(now, est, forced)

    # -- periodic ---------------------------------------------------------------------------

    def _enter_mode(self, mode: str, now: float, est: Estimate) -> None:
        if mode == "TAKEOFF":
            self.takeoff_xy = (est.pos[0], est.pos[1])
            self.takeoff_alt = self.params["MIS_TAKEOFF_ALT"]
        if mode == "LAND":
            self.text(SEV_INFO, "Landing at current position")

    def _tick_mode(self, now: float, est: Estimate) -> None:
        if self.mode == "OFFBOARD":
            timeout = self.params["COM_OF_LOSS_T"]
            if self.last_sp_time is None or now - self.last_sp_time > timeout:
                action = OBL_ACTIONS.get(int(self.params["COM_OBL_RC_ACT"]), "HOLD")
                names = {"POSCTL": "Position", "LAND": "Land", "HOLD": "Hold"}
                self.text(SEV_CRITICAL, f"Failsafe: offboard lost, activating {names[action]}")
                since = None if self.last_sp_time is None else round(now - self.last_sp_time, 6)
                self.event(now, "failsafe", kind="offboard_loss", action=action,
                           since_last_setpoint=since)
                self.failsafe = True
                self.set_mode(action, now, est, "offboard_loss")
        if self.mode == "TAKEOFF" and self.armed and not est.on_ground:
            if abs(est.pos[2] - (-self.takeoff_alt)) < TAKEOFF_ACCEPT:
                xy = self.takeoff_xy or (est.pos[0], est.pos[1])
                self.set_mode("HOLD", now, est, "takeoff_complete")
                self.hold.latch((xy[0], xy[1], -self.takeoff_alt))
        if not self.armed:
            return
        if self.mode == "LAND" and self.ground_since is not None and self.taken_off:
            if now - self.ground_since >= LAND_DETECT_S:
                self.text(SEV_INFO, "Landing detected")
                self.disarm(now, "landed")
                return
        prflt = self.params["COM_DISARM_PRFLT"]
        if (not self.taken_off and prflt > 0 and self.arm_time is not None
                and now - self.arm_time >= prflt):
            self.text(SEV_INFO, "Disarmed: not taken off (COM_DISARM_PRFLT)")
            self.disarm(now, "auto_disarm")
            return
        land = self.params["COM_DISARM_LAND"]
        if (self.taken_off and land > 0 and self.ground_since is not None
                and now - self.ground_since >= land + LAND_DETECT_S):
            self.disarm(now, "auto_disarm")

    def _mode_control(self, now: float, est: Estimate, dt: float) -> ActuatorCommand:
        mode = self.mode
        if mode == "OFFBOARD" and self.target is not None:
            return self.track(self.target, est, dt)
        if mode == "TAKEOFF":
            xy = self.takeoff_xy or (est.pos[0], est.pos[1])
            tg = Targets(pos=(xy[0], xy[1], -self.takeoff_alt))
            return self.fly(tg, est, dt, Limits(up_vel_max=TAKEOFF_SPEED))
        if est.on_ground:
            return self.idle(est)
        if mode == "LAND":
            t = self.hold.targets(est.pos, est.vel, dt)
            tg = Targets(pos=(t.pos[0], t.pos[1], None), vel=(t.vel[0], t.vel[1], LAND_SPEED))
            return self.fly(tg, est, dt)
        return self.hold_position(est, dt)

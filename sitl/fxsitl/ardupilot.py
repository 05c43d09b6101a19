"""ArduPilot Copter behaviour as seen over MAVLink: modes, GUIDED rules, timeouts. Sans-IO.

What is modelled (ArduCopter 4.5-like):
  * HEARTBEAT: autopilot MAV_AUTOPILOT_ARDUPILOTMEGA (3), type QUADROTOR, custom_mode = mode
    number; base_mode = CUSTOM_MODE_ENABLED | STABILIZE_ENABLED | MANUAL_INPUT_ENABLED
    | GUIDED_ENABLED while the horizontal position controller runs (GUIDED, LOITER, BRAKE, LAND)
    | SAFETY_ARMED when armed (as GCS_MAVLINK_Copter::base_mode); STANDBY / ACTIVE.
  * Modes: 0 STABILIZE and 2 ALT_HOLD (centred sticks: level, altitude held, drifts with the
    wind), 4 GUIDED, 5 LOITER and 17 BRAKE (brake, then hold position), 9 LAND (0.5 m/s,
    disarm on touchdown). RTL and the others are refused (FAILED).
  * GUIDED: SET_POSITION_TARGET_LOCAL_NED used only in GUIDED; a group (position, velocity,
    acceleration) counts only if all three of its bits are clear. Acceleration-only targets are
    shaped as AC_PosControl::input_accel_NE_m / input_accel_U_m do (the desired acceleration
    moves towards the command at most PSC_JERK_XY (2-D vector) / PSC_JERK_Z m/s^3, once per
    400 Hz loop) and the desired path is integrated from the shaped acceleration; the position
    controller keeps stabilising that path (horizontal position/velocity stabilisation off
    with GUID_OPTIONS bits 4 (16) / 5 (32)); vertical always stabilised. The horizontal output
    is limited to the lean angle ANGLE_MAX (30 deg) and, on the point mass, lags by the
    attitude controller's input shaping ATC_INPUT_TC (0.15 s) (only on this path: the stub's
    own brake/hold and position modes fly without that lag, as their loops were tuned). GUID_TIMEOUT without a new velocity/acceleration setpoint:
    brake and hold, no mode change. On the ground setpoints do nothing: arm (force 2989 or
    21196), then NAV_TAKEOFF param7 = altitude (m) climbs there and holds.
  * Auto-disarm DISARM_DELAY s after being armed on the ground (also after a landing).
"""

from __future__ import annotations

import math

from .autopilot import (ACCEPTED, DENIED, FAILED, MODE_FLAG_ARMED, MODE_FLAG_CUSTOM,
                        MODE_FLAG_GUIDED, MODE_FLAG_MANUAL, MODE_FLAG_STABILIZE, SEV_CRITICAL,
                        SEV_INFO, SEV_WARNING, STATE_ACTIVE, STATE_STANDBY,
                        TEMPORARILY_REJECTED, TYPE_QUADROTOR, LAND_DETECT_S, Autopilot, Estimate,
                        StartState, Target)
from .dynamics import G, MOTORS_ACCEL, ActuatorCommand, AttitudeResponse, Vec3
from .params import C_CAST, INT16, INT32, REAL32, ParamSpec, ParamTable
from .poscontrol import ARDUPILOT_GAINS, AccelShaper, Limits, Targets

AUTOPILOT_ARDUPILOTMEGA = 3

MODES: dict[int, str] = {0: "STABILIZE", 2: "ALT_HOLD", 4: "GUIDED", 5: "LOITER", 9: "LAND",
                         17: "BRAKE"}
NUMBERS: dict[str, int] = {v: k for k, v in MODES.items()}
ARMABLE = ("STABILIZE", "ALT_HOLD", "GUIDED", "LOITER")
POS_XY_MODES = ("GUIDED", "LOITER", "BRAKE", "LAND")

LAND_SPEED = 0.5          # LAND_SPEED, m/s
TAKEOFF_SPEED = 2.5       # WPNAV_SPEED_UP, m/s
TAKEOFF_ACCEPT = 0.1      # m
GUIDED_LIMITS = Limits(xy_vel_max=10.0, up_vel_max=2.5, down_vel_max=1.5)
REF_LEASH_POS = 2.0       # m, largest reference-to-vehicle position error kept
REF_LEASH_VEL = 2.0       # m/s
OPT_NO_POS_XY = 16        # GUID_OPTIONS bit 4: do not stabilise position XY
OPT_NO_VEL_XY = 32        # GUID_OPTIONS bit 5: do not stabilise velocity XY

#: ArduCopter's defaults of the parameters the shaping reads (AC_PosControl.h
#: POSCONTROL_JERK_NE_MSSS / POSCONTROL_JERK_U_MSSS, both 5 m/s^3; ANGLE_MAX 3000 cdeg;
#: ATC_INPUT_TC 0.15 s), used while the stub's parameter table does not serve them.
SHAPING_DEFAULTS: dict[str, float] = {"PSC_JERK_XY": 5.0, "PSC_JERK_Z": 5.0,
                                      "ANGLE_MAX": 3000.0, "ATC_INPUT_TC": 0.15}


def ardupilot_params() -> ParamTable:
    """ArduCopter parameters served by the stub (integers C-cast into param_value)."""
    specs = [
        ParamSpec("GUID_TIMEOUT", REAL32, 3.0, 0.1, 5.0, "s",
                  "Guided velocity/acceleration setpoint timeout"),
        ParamSpec("GUID_OPTIONS", INT32, 0, 0, 65535, "", "Guided mode options bitmask"),
        ParamSpec("DISARM_DELAY", INT16, 10, 0, 127, "s", "Auto-disarm delay on the ground"),
        # Served for ground stations (ArduCopter Parameters.cpp, PILOT_TKOFF_ALT, cm, float):
        # the stub has no throttle-stick takeoff, so it only matters to clients that read it.
        # MAVSDK's set_takeoff_altitude on ArduPilot keeps the altitude itself and sends it
        # as NAV_TAKEOFF param7 (src/mavsdk/plugins/action/action_impl.cpp), used below.
        ParamSpec("PILOT_TKOFF_ALT", REAL32, 0.0, 0.0, 1000.0, "cm",
                  "Pilot takeoff altitude (throttle-stick takeoff)"),
        # Served for fxtrack, which reads them at connect (ArduCopter's defaults and ranges;
        # the stub's own shaping and tilt are its command-line options, not these).
        ParamSpec("PSC_JERK_XY", REAL32, 5.0, 1.0, 20.0, "m/s^3",
                  "Jerk limit of the horizontal position controller"),
        ParamSpec("PSC_JERK_Z", REAL32, 5.0, 5.0, 50.0, "m/s^3",
                  "Jerk limit of the vertical position controller"),
        ParamSpec("ANGLE_MAX", INT16, 3000, 1000, 8000, "cdeg", "Largest lean angle"),
    ]
    return ParamTable(specs, C_CAST)


def _leash(ref: Vec3, actual: Vec3, radius: float) -> Vec3:
    """Pull ``ref`` to within ``radius`` (per axis) of ``actual``."""
    return (min(max(ref[0], actual[0] - radius), actual[0] + radius),
            min(max(ref[1], actual[1] - radius), actual[1] + radius),
            min(max(ref[2], actual[2] - radius), actual[2] + radius))


class ArduCopter(Autopilot):
    """ArduPilot Copter (see the module docstring)."""

    name = "ardupilot"
    group_rule = True
    autopilot_type = AUTOPILOT_ARDUPILOTMEGA
    force_arm_values = (2989.0, 21196.0)
    force_disarm_values = (2989.0, 21196.0)
    arm_reject_result = FAILED

    def __init__(self, start: StartState, reject_offboard: int = 0) -> None:
        super().__init__(start, ardupilot_params(), ARDUPILOT_GAINS, reject_offboard)
        self.takeoff_target: Vec3 | None = None
        self.guid_timed_out = False
        self.ref_p: Vec3 | None = None
        self.ref_v: Vec3 | None = None
        self.ignored_noted = False
        #: The acceleration-only path's shaper (None until an acceleration setpoint is flown).
        self.shaper: AccelShaper | None = None
        #: The attitude response (ATC_INPUT_TC); on only where the airframe model has no
        #: attitude loops of its own (the point mass: ``build_autopilot`` sets this).
        self.attitude = AttitudeResponse(0.0)
        self.attitude_enabled = False
        #: Whether this control step flies an acceleration-only setpoint (set by ``_guided``).
        self.accel_path = False

    def param(self, name: str) -> float:
        """A parameter's value: from the table when it serves ``name``, else ArduCopter's
        default (``SHAPING_DEFAULTS``)."""
        if self.params.spec(name) is not None:
            return float(self.params[name])
        return SHAPING_DEFAULTS[name]

    def attitude_tc(self) -> float:
        """The lag the personality adds on the point mass, s: ATC_INPUT_TC. Measured on
        ArduCopter SITL, the achieved acceleration follows the shaped target with a single
        lag of 0.15 s, so ``vehicle.build_plant`` takes the point mass's default 0.05 s out
        of its lag for this personality (``--lag`` beyond the default still adds). Closed
        loop on the figure-8 r 2 m T 20 s, fxtrack's default with FXT_LIM_JERK=4: 0.050 m on
        ArduCopter, 0.058 m on the stub with this single 0.15 s lag, 0.52 m with 0.10 + 0.05 s
        and divergence with 0.15 + 0.05 s: the closed loop is that sensitive to the lag."""
        return self.param("ATC_INPUT_TC")

    def shaped_accel(self) -> Vec3 | None:
        """The jerk-limited desired acceleration of the acceleration-only path (NED m/s^2),
        PSCN/PSCE/PSCD.DA* in ArduCopter's log; None when that path is not flying."""
        return self.shaper.acc if self.shaper is not None and self.ref_p is not None else None

    def control(self, now: float, est: Estimate, dt: float) -> ActuatorCommand:
        """The base command, then the attitude response lag (point mass, while flying an
        acceleration-only setpoint: the stub's own hold and position modes were tuned
        without it and keep flying without it)."""
        self.accel_path = False
        base = super().control(now, est, dt)
        on = self.attitude_enabled and self.accel_path
        self.attitude.tc = self.attitude_tc() if on else 0.0
        cmd = self.attitude.apply(base, dt)
        self.last_cmd = cmd
        return cmd

    def start_mode(self) -> str:
        return "LOITER" if self.start.airborne else "STABILIZE"

    def takeover_mode(self) -> str:
        return "LOITER"

    # -- heartbeat --------------------------------------------------------------------------

    def heartbeat(self) -> tuple[int, int, int, int, int]:
        base = MODE_FLAG_CUSTOM | MODE_FLAG_STABILIZE | MODE_FLAG_MANUAL
        if self.mode in POS_XY_MODES:
            base |= MODE_FLAG_GUIDED
        if self.armed:
            base |= MODE_FLAG_ARMED
        status = STATE_ACTIVE if self.armed else STATE_STANDBY
        return (TYPE_QUADROTOR, AUTOPILOT_ARDUPILOTMEGA, base, NUMBERS[self.mode], status)

    def offboard_active(self, now: float) -> bool:
        return (self.mode == "GUIDED" and self.takeoff_target is None
                and not self.guid_timed_out and self.last_sp_time is not None
                and now - self.last_sp_time <= self.params["GUID_TIMEOUT"])

    def armable(self) -> bool:
        return self.mode in ARMABLE

    def taking_off(self) -> bool:
        return self.takeoff_target is not None

    # -- commands ---------------------------------------------------------------------------

    def _handle_mode_cmd(self, p: tuple[float, ...], now: float, est: Estimate) -> int:
        if not all(math.isfinite(x) and 0 <= x < 2 ** 31 for x in p[:3]):
            return DENIED
        if int(p[0]) & MODE_FLAG_CUSTOM == 0:
            return DENIED
        return self._request(int(p[1]), now, est)

    def request_custom_mode(self, base_mode: int, custom_mode: int, now: float,
                            est: Estimate) -> int:
        if base_mode & MODE_FLAG_CUSTOM == 0:
            return DENIED
        return self._request(custom_mode, now, est)

    def _request(self, number: int, now: float, est: Estimate) -> int:
        mode = MODES.get(number)
        if mode is None:
            self.text(SEV_WARNING, f"Mode change to {number} failed: not in SITL stub")
            return FAILED
        if mode == "GUIDED" and self.mode != "GUIDED" and self.reject_offboard > 0:
            self.reject_offboard -= 1
            self.text(SEV_CRITICAL, "Mode change to GUIDED failed (injected)")
            self.event(now, "offboard_rejected", reason="injected")
            return TEMPORARILY_REJECTED
        self.set_mode(mode, now, est, "command")
        return ACCEPTED

    def _takeoff_cmd(self, p: tuple[float, ...], now: float, est: Estimate) -> int:
        alt = p[6]
        if self.mode != "GUIDED" or not self.armed or not est.on_ground:
            self.text(SEV_WARNING, "Takeoff refused: needs GUIDED, armed, landed")
            return FAILED
        if not math.isfinite(alt) or alt <= 0.0:
            return FAILED
        self.takeoff_target = (est.pos[0], est.pos[1], -alt)
        self.event(now, "takeoff", altitude=alt)
        return ACCEPTED

    # -- setpoints --------------------------------------------------------------------------

    def _accept_setpoint_in_mode(self, now: float) -> bool:
        ok = self.mode == "GUIDED" and self.takeoff_target is None
        if not ok and not self.ignored_noted:
            self.ignored_noted = True
            self.event(now, "setpoint_ignored", reason="not_guided" if self.mode != "GUIDED"
                       else "takeoff", mode=self.mode)
        return ok

    def _setpoint_taken(self, target: Target, now: float, est: Estimate) -> None:
        if self.guid_timed_out:
            self.guid_timed_out = False
            self.ref_p = None
        if not target.accel_only:
            self.ref_p = None

    # -- periodic ---------------------------------------------------------------------------

    def _enter_mode(self, mode: str, now: float, est: Estimate) -> None:
        self.ignored_noted = False
        self.takeoff_target = None
        self.guid_timed_out = False
        self.ref_p = None
        if mode == "GUIDED":
            # A new GUIDED session starts from "hold here" until a setpoint arrives.
            self.target = None
            self.last_sp_time = None

    def _tick_mode(self, now: float, est: Estimate) -> None:
        if self.mode == "GUIDED":
            tgt = self.target
            if (tgt is not None and tgt.uses_vel_or_acc and not self.guid_timed_out
                    and self.last_sp_time is not None
                    and now - self.last_sp_time > self.params["GUID_TIMEOUT"]):
                self.guid_timed_out = True
                self.hold.reset()
                self.pos_ctl.reset()
                self.ref_p = None
                self.text(SEV_WARNING, "Guided: setpoint timeout, braking")
                self.event(now, "guid_timeout", action="brake_hold",
                           since_last_setpoint=round(now - self.last_sp_time, 6))
            if self.takeoff_target is not None and not est.on_ground:
                if abs(est.pos[2] - self.takeoff_target[2]) < TAKEOFF_ACCEPT:
                    self.hold.latch(self.takeoff_target)
                    self.event(now, "takeoff_complete", altitude=-self.takeoff_target[2])
                    self.takeoff_target = None
        if not self.armed:
            return
        if self.mode == "LAND" and self.ground_since is not None and self.taken_off:
            if now - self.ground_since >= LAND_DETECT_S:
                self.text(SEV_INFO, "Land complete, disarming")
                self.disarm(now, "landed")
                return
        delay = self.params["DISARM_DELAY"]
        if (delay > 0 and self.ground_since is not None and self.takeoff_target is None
                and now - self.ground_since >= delay):
            self.text(SEV_INFO, "Auto disarmed")
            self.disarm(now, "auto_disarm")

    def _mode_control(self, now: float, est: Estimate, dt: float) -> ActuatorCommand:
        mode = self.mode
        if mode == "GUIDED" and self.takeoff_target is not None:
            tg = Targets(pos=self.takeoff_target)
            return self.fly(tg, est, dt, Limits(up_vel_max=TAKEOFF_SPEED))
        if est.on_ground:
            return self.idle(est)
        if mode == "GUIDED":
            tgt = self.target
            if tgt is None or self.guid_timed_out:
                return self.hold_position(est, dt)
            return self._guided(tgt, est, dt)
        if mode in ("STABILIZE", "ALT_HOLD"):
            t = self.hold.targets(est.pos, est.vel, dt)
            tg = Targets(pos=(None, None, t.pos[2]), vel=(None, None, t.vel[2]),
                         acc=(0.0, 0.0, None))
            return self.fly(tg, est, dt)
        if mode == "LAND":
            t = self.hold.targets(est.pos, est.vel, dt)
            tg = Targets(pos=(t.pos[0], t.pos[1], None), vel=(t.vel[0], t.vel[1], LAND_SPEED))
            return self.fly(tg, est, dt)
        return self.hold_position(est, dt)

    def _guided(self, tgt: Target, est: Estimate, dt: float) -> ActuatorCommand:
        yaw, rate = self._yaw_for(tgt, dt)
        if not tgt.accel_only:
            tg = Targets(pos=tgt.pos, vel=tgt.vel, acc=tgt.acc)
            return self.fly(tg, est, dt, GUIDED_LIMITS, yaw=yaw, yaw_rate=rate)
        cmd = tgt.accel_or_zero()
        if self.ref_p is None or self.ref_v is None or self.shaper is None:
            # init_NE/U_controller: the path starts at the vehicle, the desired acceleration
            # at what the vehicle was last asked to fly.
            last = self.last_cmd.accel if self.last_cmd.motors == MOTORS_ACCEL else (0.0, 0.0, 0.0)
            self.ref_p, self.ref_v = est.pos, est.vel
            self.shaper = AccelShaper(est.pos, est.vel, last)
        sh = self.shaper
        self.accel_path = True
        sh.pos, sh.vel = self.ref_p, self.ref_v
        sh.advance(cmd, self.param("PSC_JERK_XY"), self.param("PSC_JERK_Z"), dt)
        a = sh.acc
        self.ref_p = _leash(sh.pos, est.pos, REF_LEASH_POS)
        self.ref_v = _leash(sh.vel, est.vel, REF_LEASH_VEL)
        opts = int(self.params["GUID_OPTIONS"])
        stab_vel = not opts & OPT_NO_VEL_XY
        stab_pos = stab_vel and not opts & OPT_NO_POS_XY
        rp, rv = self.ref_p, self.ref_v
        pos = (rp[0] if stab_pos else None, rp[1] if stab_pos else None, rp[2])
        vel = (rv[0] if stab_vel else None, rv[1] if stab_vel else None, rv[2])
        if not stab_pos:
            self.ref_p = (est.pos[0], est.pos[1], rp[2])
        if not stab_vel:
            self.ref_v = (est.vel[0], est.vel[1], rv[2])
        tg = Targets(pos=pos, vel=vel, acc=a)
        return self.fly(tg, est, dt, self._guided_limits(), yaw=yaw, yaw_rate=rate)

    def _guided_limits(self) -> Limits:
        """GUIDED's limits with the horizontal acceleration at the lean angle ANGLE_MAX
        (AC_PosControl: accel_max = g tan(lean_angle_max))."""
        angle = math.radians(min(max(self.param("ANGLE_MAX"), 1000.0), 8000.0) / 100.0)
        return Limits(xy_vel_max=GUIDED_LIMITS.xy_vel_max, up_vel_max=GUIDED_LIMITS.up_vel_max,
                      down_vel_max=GUIDED_LIMITS.down_vel_max, acc_xy_max=G * math.tan(angle))

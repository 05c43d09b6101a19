"""What PX4 and ArduPilot have in common: the sans-IO autopilot core of the stub.

An autopilot here is a state machine fed with decoded messages and the simulation time
(``now``, seconds) and asked for an ``ActuatorCommand`` once per estimate period. It never
touches sockets or clocks; what it wants to say goes into its outbox (events, STATUSTEXTs, an
immediate HEARTBEAT) which ``vehicle.py`` drains after every call.

This file holds the message types (``SetpointMsg``, ``CommandMsg``), the decoding of
SET_POSITION_TARGET_LOCAL_NED into NED targets, arming/disarming, mode-change plumbing, the
offboard stream bookkeeping and target tracking with the position controller. ``px4.py`` and
``ardupilot.py`` add each autopilot's modes, rules and failsafes.

Frames: local NED, SI units. The autopilot's own loops use the true vehicle state (a perfect
estimator); estimate noise is only added to what is published.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from .dynamics import (MOTORS_ACCEL, MOTORS_IDLE, MOTORS_OFF, ActuatorCommand, Vec3, ZERO3,
                       _wrap_pi)
from .params import ParamTable
from .poscontrol import NONE3, BrakeHold, Limits, Opt3, PositionController, PosVelGains, Targets

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_CMD
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
# MAV_MODE_FLAG
MODE_FLAG_CUSTOM = 1
MODE_FLAG_AUTO = 4
MODE_FLAG_GUIDED = 8
MODE_FLAG_STABILIZE = 16
MODE_FLAG_MANUAL = 64
MODE_FLAG_ARMED = 128
# MAV_STATE
STATE_STANDBY, STATE_ACTIVE = 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
# MAV_TYPE, MAV_AUTOPILOT
TYPE_QUADROTOR = 2
# MAV_FRAME
FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9
SUPPORTED_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED,
                    FRAME_BODY_OFFSET_NED)
# POSITION_TARGET_TYPEMASK (a set bit = field ignored)
MASK_POS = (1, 2, 4)
MASK_VEL = (8, 16, 32)
MASK_ACC = (64, 128, 256)
MASK_FORCE_SET = 512
MASK_YAW = 1024
MASK_YAW_RATE = 2048

#: Time on the ground (s) after which a landing is confirmed (land detector).
LAND_DETECT_S = 0.5
#: Gap (s) that ends a setpoint stream.
STREAM_GAP_S = 0.5


@dataclass(frozen=True)
class SetpointMsg:
    """SET_POSITION_TARGET_LOCAL_NED as received (frame-dependent units: m, m/s, m/s^2, rad)."""

    target_system: int
    target_component: int
    coordinate_frame: int
    type_mask: int
    pos: Vec3
    vel: Vec3
    acc: Vec3
    yaw: float
    yaw_rate: float


@dataclass(frozen=True)
class CommandMsg:
    """COMMAND_LONG (or COMMAND_INT mapped onto it) addressed to the vehicle."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


@dataclass(frozen=True)
class Target:
    """A decoded setpoint in local NED: per-axis position, velocity, acceleration (None = not
    used), optional yaw (rad) and yaw rate (rad/s)."""

    pos: Opt3 = NONE3
    vel: Opt3 = NONE3
    acc: Opt3 = NONE3
    yaw: float | None = None
    yaw_rate: float | None = None

    @property
    def accel_only(self) -> bool:
        return (all(p is None for p in self.pos) and all(v is None for v in self.vel))

    @property
    def uses_vel_or_acc(self) -> bool:
        return any(v is not None for v in self.vel) or any(a is not None for a in self.acc)

    def accel_or_zero(self) -> Vec3:
        a = self.acc
        return (a[0] or 0.0, a[1] or 0.0, a[2] or 0.0)


@dataclass(frozen=True)
class Estimate:
    """What the autopilot knows of the vehicle: NED position (m), velocity (m/s), measured
    acceleration (m/s^2), heading (rad), and whether it rests on the ground."""

    pos: Vec3
    vel: Vec3
    acc: Vec3
    yaw: float
    on_ground: bool


@dataclass(frozen=True)
class StartState:
    """``airborne`` (hovering, armed) or ``landed`` (on the ground, disarmed) at ``pos`` NED."""

    kind: str
    pos: Vec3

    @staticmethod
    def parse(text: str) -> "StartState":
        """``airborne:N,E,D`` or ``landed:N,E`` (metres, NED)."""
        kind, _, rest = text.partition(":")
        parts = [p for p in rest.split(",") if p != ""]
        try:
            vals = [float(p) for p in parts]
        except ValueError as e:
            raise ValueError(f"bad start {text!r}: {e}") from None
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("start coordinates must be finite")
        if kind == "airborne" and len(vals) == 3:
            if vals[2] >= 0.0:
                raise ValueError("airborne start needs D < 0 (above ground, NED)")
            return StartState("airborne", (vals[0], vals[1], vals[2]))
        if kind == "landed" and len(vals) == 2:
            return StartState("landed", (vals[0], vals[1], 0.0))
        raise ValueError(f"bad start {text!r}: use airborne:N,E,D or landed:N,E")

    @property
    def airborne(self) -> bool:
        return self.kind == "airborne"


@dataclass
class Counters:
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    setpoints_ignored: int = 0
    mode_changes: int = 0


def decode_setpoint(msg: SetpointMsg, est: Estimate, group_rule: bool) -> Target | str:
    """Decode a setpoint into NED targets, or return the rejection reason.

    ``group_rule`` False (PX4): each field is used when its own bit is clear, each axis must be
    controlled. True (ArduPilot): a group (position, velocity, acceleration) is used only if
    all three of its bits are clear. Rejected: unsupported frame (``frame``), nothing usable
    (``all_ignored``), FORCE_SET with acceleration (``force_set``), a non-finite used value
    (``nan``), an uncontrolled axis (``axis_unset``).
    Frames: LOCAL_NED as is; LOCAL_OFFSET_NED positions relative to the current position;
    BODY_NED velocity/acceleration in the heading frame (rotated by yaw), positions as
    LOCAL_NED; BODY_OFFSET_NED both in the heading frame, positions relative to the vehicle.
    """
    frame = msg.coordinate_frame
    if frame not in SUPPORTED_FRAMES:
        return "frame"
    mask = msg.type_mask
    if group_rule:
        pu = [mask & 7 == 0] * 3
        vu = [mask & 56 == 0] * 3
        au = [mask & 448 == 0] * 3
    else:
        pu = [mask & b == 0 for b in MASK_POS]
        vu = [mask & b == 0 for b in MASK_VEL]
        au = [mask & b == 0 for b in MASK_ACC]
    if not any(pu) and not any(vu) and not any(au):
        return "all_ignored"
    if mask & MASK_FORCE_SET and any(au):
        return "force_set"
    used = ([v for v, u in zip(msg.pos, pu) if u] + [v for v, u in zip(msg.vel, vu) if u]
            + [v for v, u in zip(msg.acc, au) if u])
    yaw_used = mask & MASK_YAW == 0
    rate_used = mask & MASK_YAW_RATE == 0
    if yaw_used:
        used.append(msg.yaw)
    if rate_used:
        used.append(msg.yaw_rate)
    if not all(math.isfinite(v) for v in used):
        return "nan"
    if not group_rule and not all(pu[i] or vu[i] or au[i] for i in range(3)):
        return "axis_unset"
    pos: list[float | None] = [msg.pos[i] if pu[i] else None for i in range(3)]
    vel: list[float | None] = [msg.vel[i] if vu[i] else None for i in range(3)]
    acc: list[float | None] = [msg.acc[i] if au[i] else None for i in range(3)]
    if frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
        groups = [vel, acc] + ([pos] if frame == FRAME_BODY_OFFSET_NED else [])
        for grp in groups:
            if (grp[0] is None) != (grp[1] is None):
                return "frame"
            if grp[0] is not None and grp[1] is not None:
                c, s = math.cos(est.yaw), math.sin(est.yaw)
                x, y = grp[0], grp[1]
                grp[0], grp[1] = c * x - s * y, s * x + c * y
    if frame in (FRAME_LOCAL_OFFSET_NED, FRAME_BODY_OFFSET_NED):
        pos = [None if p is None else p + est.pos[i] for i, p in enumerate(pos)]
    return Target(pos=(pos[0], pos[1], pos[2]), vel=(vel[0], vel[1], vel[2]),
                  acc=(acc[0], acc[1], acc[2]),
                  yaw=msg.yaw if yaw_used else None,
                  yaw_rate=msg.yaw_rate if rate_used else None)


@dataclass
class Outbox:
    """What the autopilot wants said: events (dicts with ``t`` and ``event``), STATUSTEXTs
    (severity, text) and whether a HEARTBEAT should go out now (mode or arming changed)."""

    events: list[dict[str, Any]] = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)
    heartbeat_now: bool = False


class Autopilot:
    """Base of ``Px4`` and ``ArduCopter``: arming, modes, setpoints, target tracking.

    Subclasses define: ``mode_names``, ``start_mode``, ``group_rule``, ``_handle_mode_cmd``,
    ``_mode_control``, ``_tick_mode``, ``heartbeat``, ``armable``, ``takeover_mode``, and
    the parameter table (``params``).
    """

    name = "generic"
    group_rule = False
    autopilot_type = 0
    force_arm_values: tuple[float, ...] = ()
    force_disarm_values: tuple[float, ...] = (21196.0,)
    arm_reject_result = TEMPORARILY_REJECTED

    def __init__(self, start: StartState, params: ParamTable, gains: PosVelGains,
                 reject_offboard: int = 0) -> None:
        self.start = start
        self.params = params
        self.reject_offboard = reject_offboard
        self.out = Outbox()
        self.counters = Counters()
        self.armed = start.airborne
        self.mode = self.start_mode()
        self.arm_time: float | None = 0.0 if self.armed else None
        self.taken_off = start.airborne
        self.ground_since: float | None = None
        self.failsafe = False
        self.target: Target | None = None
        self.last_sp_time: float | None = None
        self.stream_start: float | None = None
        self.pos_ctl = PositionController(gains=gains)
        self.hold = BrakeHold()
        self.yaw_hold = 0.0
        self.last_cmd = ActuatorCommand()

    # -- to be provided by subclasses -------------------------------------------------------

    def start_mode(self) -> str:
        raise NotImplementedError

    def takeover_mode(self) -> str:
        raise NotImplementedError

    def heartbeat(self) -> tuple[int, int, int, int, int]:
        """(type, autopilot, base_mode, custom_mode, system_status) of the next HEARTBEAT."""
        raise NotImplementedError

    def armable(self) -> bool:
        raise NotImplementedError

    def offboard_active(self, now: float) -> bool:
        raise NotImplementedError

    def _handle_mode_cmd(self, p: tuple[float, ...], now: float, est: Estimate) -> int:
        raise NotImplementedError

    def request_custom_mode(self, base_mode: int, custom_mode: int, now: float,
                            est: Estimate) -> int:
        """SET_MODE (message 11); returns the MAV_RESULT it would have had."""
        raise NotImplementedError

    def _takeoff_cmd(self, p: tuple[float, ...], now: float, est: Estimate) -> int:
        raise NotImplementedError

    def _mode_control(self, now: float, est: Estimate, dt: float) -> ActuatorCommand:
        raise NotImplementedError

    def _tick_mode(self, now: float, est: Estimate) -> None:
        raise NotImplementedError

    def _accept_setpoint_in_mode(self, now: float) -> bool:
        """Whether a valid setpoint is taken in the current state (else counted as ignored)."""
        return True

    def param_changed(self, name: str) -> None:
        """Apply a parameter change (gains snapshot etc.)."""

    def taking_off(self) -> bool:
        """Whether an automatic takeoff is climbing (EXTENDED_SYS_STATE TAKEOFF)."""
        return False

    # -- status for telemetry.py ------------------------------------------------------------

    def landed_state(self, est: Estimate) -> int:
        """MAV_LANDED_STATE: ON_GROUND (1) resting, TAKEOFF (3) climbing in an automatic
        takeoff, LANDING (4) in LAND, else IN_AIR (2). PX4: src/modules/mavlink/streams/
        EXTENDED_SYS_STATE.hpp; ArduCopter: GCS_Mavlink.cpp GCS_MAVLINK_Copter::landed_state."""
        if est.on_ground:
            return 1
        if self.taking_off():
            return 3
        if self.mode == "LAND":
            return 4
        return 2

    def prearm_ok(self, now: float, est: Estimate) -> bool:
        """Whether an arm request would pass the preflight check now (SYS_STATUS
        PREARM_CHECK health, which MAVSDK reports as is_armable)."""
        return self._arm_denied(now, est, False) is None

    # -- outbox helpers ---------------------------------------------------------------------

    def event(self, now: float, event_name: str, **fields: Any) -> None:
        self.out.events.append({"t": round(now, 6), "event": event_name, **fields})

    def text(self, severity: int, text: str) -> None:
        self.out.texts.append((severity, text[:50]))

    def drain(self) -> Outbox:
        out, self.out = self.out, Outbox()
        return out

    # -- state changes ----------------------------------------------------------------------

    def set_mode(self, mode: str, now: float, est: Estimate, reason: str) -> None:
        """Switch mode (no checks), reset the mode's controllers, announce it."""
        if mode == self.mode:
            return
        self.event(now, "mode", **{"from": self.mode, "to": mode, "reason": reason})
        self.mode = mode
        self.counters.mode_changes += 1
        self.out.heartbeat_now = True
        self.hold.reset()
        self.pos_ctl.reset()
        self.yaw_hold = est.yaw
        self._enter_mode(mode, now, est)

    def _enter_mode(self, mode: str, now: float, est: Estimate) -> None:
        """Hook for mode-entry actions."""

    def arm(self, now: float, est: Estimate, reason: str) -> None:
        if self.armed:
            return
        self.armed = True
        self.arm_time = now
        self.taken_off = not est.on_ground
        self.ground_since = now if est.on_ground else None
        self.hold.reset()
        self.pos_ctl.reset()
        self.yaw_hold = est.yaw
        self.event(now, "arm", reason=reason)
        self.out.heartbeat_now = True

    def disarm(self, now: float, reason: str) -> None:
        if not self.armed:
            return
        self.armed = False
        self.arm_time = None
        self.event(now, "disarm", reason=reason)
        self.out.heartbeat_now = True

    # -- inputs -----------------------------------------------------------------------------

    def handle_command(self, cmd: CommandMsg, now: float, est: Estimate) -> int:
        """Commands the autopilot itself implements; returns a MAV_RESULT."""
        p = cmd.params
        if cmd.command == CMD_DO_SET_MODE:
            return self._handle_mode_cmd(p, now, est)
        if cmd.command == CMD_COMPONENT_ARM_DISARM:
            return self._arm_cmd(p, now, est)
        if cmd.command == CMD_NAV_TAKEOFF:
            return self._takeoff_cmd(p, now, est)
        if cmd.command == CMD_NAV_LAND:
            self.set_mode("LAND", now, est, "command")
            return ACCEPTED
        return UNSUPPORTED

    def _arm_cmd(self, p: tuple[float, ...], now: float, est: Estimate) -> int:
        if p[0] == 1.0:
            if self.armed:
                return ACCEPTED
            forced = p[1] in self.force_arm_values
            reason = self._arm_denied(now, est, forced)
            if reason is not None:
                self.text(SEV_CRITICAL, f"Arming denied: {reason}")
                self.event(now, "arm_denied", reason=reason)
                return self.arm_reject_result
            self.arm(now, est, "command")
            return ACCEPTED
        if p[0] == 0.0:
            if not self.armed:
                return ACCEPTED
            if not est.on_ground and p[1] not in self.force_disarm_values:
                self.text(SEV_CRITICAL, "Disarming denied: not landed")
                return self.arm_reject_result
            self.disarm(now, "command")
            return ACCEPTED
        return DENIED

    def _arm_denied(self, now: float, est: Estimate, forced: bool) -> str | None:
        """Preflight check; a reason string when arming must be refused."""
        if not self.armable():
            return "mode not armable"
        return None

    def handle_setpoint(self, msg: SetpointMsg, now: float, est: Estimate) -> tuple[str, str]:
        """Take a setpoint. Returns (``accepted``|``rejected``|``ignored``, reason)."""
        decoded = decode_setpoint(msg, est, self.group_rule)
        if isinstance(decoded, str):
            self.counters.setpoints_rejected += 1
            self.event(now, "setpoint_rejected", reason=decoded,
                       frame=msg.coordinate_frame, type_mask=msg.type_mask)
            return "rejected", decoded
        if not self._accept_setpoint_in_mode(now):
            self.counters.setpoints_ignored += 1
            return "ignored", "mode"
        self.counters.setpoints_accepted += 1
        if self.last_sp_time is None or now - self.last_sp_time > STREAM_GAP_S:
            self.stream_start = now
        self.last_sp_time = now
        self.target = decoded
        self._setpoint_taken(decoded, now, est)
        return "accepted", ""

    def _setpoint_taken(self, target: Target, now: float, est: Estimate) -> None:
        """Hook after a setpoint was accepted."""

    def stream_age(self, now: float) -> float:
        """How long accepted setpoints have streamed without a gap > 0.5 s (s), 0 if none."""
        if self.last_sp_time is None or self.stream_start is None:
            return 0.0
        if now - self.last_sp_time > STREAM_GAP_S:
            return 0.0
        return now - self.stream_start

    def last_accel_setpoint(self) -> Vec3:
        """Acceleration of the last accepted setpoint (NED m/s^2; unused fields 0)."""
        return self.target.accel_or_zero() if self.target is not None else ZERO3

    # -- periodic ---------------------------------------------------------------------------

    def tick(self, now: float, est: Estimate) -> None:
        """Timeouts and failsafes, called once per estimate period before ``control``."""
        if self.armed:
            if est.on_ground:
                if self.ground_since is None:
                    self.ground_since = now
            else:
                self.ground_since = None
                self.taken_off = True
        else:
            self.ground_since = now if est.on_ground else None
        self._tick_mode(now, est)

    def control(self, now: float, est: Estimate, dt: float) -> ActuatorCommand:
        """Actuator command for the next ``dt`` s."""
        if not self.armed:
            self.pos_ctl.reset()
            cmd = ActuatorCommand(MOTORS_OFF, yaw=est.yaw)
        else:
            cmd = self._mode_control(now, est, dt)
        self.last_cmd = cmd
        return cmd

    # -- control helpers --------------------------------------------------------------------

    def idle(self, est: Estimate) -> ActuatorCommand:
        """Armed on the ground, not taking off: minimum thrust, controllers reset."""
        self.pos_ctl.reset()
        self.hold.reset()
        self.yaw_hold = est.yaw
        return ActuatorCommand(MOTORS_IDLE, yaw=est.yaw)

    def fly(self, tg: Targets, est: Estimate, dt: float, limits: Limits | None = None,
            yaw: float | None = None, yaw_rate: float = 0.0) -> ActuatorCommand:
        """Track ``tg`` with the position controller."""
        a = self.pos_ctl.update(est.pos, est.vel, est.acc, tg, dt, limits)
        return ActuatorCommand(MOTORS_ACCEL, a, self.yaw_hold if yaw is None else yaw, yaw_rate)

    def hold_position(self, est: Estimate, dt: float) -> ActuatorCommand:
        return self.fly(self.hold.targets(est.pos, est.vel, dt), est, dt)

    def track(self, target: Target, est: Estimate, dt: float) -> ActuatorCommand:
        """Follow an external setpoint: acceleration-only axes directly, others with the
        position controller and the given acceleration as feed-forward."""
        yaw, rate = self._yaw_for(target, dt)
        if target.accel_only:
            self.pos_ctl.reset()
            return ActuatorCommand(MOTORS_ACCEL, target.accel_or_zero(), yaw, rate)
        tg = Targets(pos=target.pos, vel=target.vel, acc=target.acc)
        return self.fly(tg, est, dt, yaw=yaw, yaw_rate=rate)

    def _yaw_for(self, target: Target, dt: float) -> tuple[float, float]:
        if target.yaw is not None:
            self.yaw_hold = target.yaw
            return target.yaw, 0.0
        if target.yaw_rate is not None:
            self.yaw_hold = _wrap_pi(self.yaw_hold + target.yaw_rate * dt)
            return self.yaw_hold, target.yaw_rate
        return self.yaw_hold, 0.0

    # -- faults -----------------------------------------------------------------------------

    def takeover(self, now: float, est: Estimate) -> None:
        """The pilot takes over (RC switch)."""
        self.set_mode(self.takeover_mode(), now, est, "takeover")

    def restart(self, now: float, est: Estimate) -> None:
        """Reboot: mode back to the start mode, setpoint stream and failsafes forgotten."""
        self.set_mode(self.start_mode(), now, est, "restart")
        self.target = None
        self.last_sp_time = None
        self.stream_start = None
        self.failsafe = False
        self.hold.reset()
        self.pos_ctl.reset()

"""The stub's main loop: physics, autopilot and links tied together, lockstep or free running.

One iteration = one estimate period ``step`` (1/--rate, or the offboard link's
LOCAL_POSITION_NED interval set by SET_MESSAGE_INTERVAL):

  1. read the sockets, handle due messages (commands, setpoints, parameters, forwarding);
  2. scheduled faults (takeover, restart, NaN estimate), autopilot timeouts and failsafes;
  3. publish HEARTBEAT (1 Hz sim), LOCAL_POSITION_NED stamped t_k and ATTITUDE;
  4. lockstep: wait (wall time, up to --lockstep-timeout) for a SET_POSITION_TARGET_LOCAL_NED
     received after that publication; free running: sleep until t_k+1 / --speed of wall time;
  5. the autopilot turns its mode and setpoint into an actuator command, a truth row is
     written, the physics advance by ``step`` with that command held.

Lockstep falls back to free running before the first setpoint and after 3 consecutive misses,
and steps whose estimate did not reach the wire (blackout, dropped, still in the delay line)
are paced as free running too. Simulated time is kept in integer microseconds. With
--lockstep it stands still during every wait (link delays are then rounded up to whole
estimate periods); free running it is interpolated across the wait, so delayed datagrams come
out at their own due time.
"""

from __future__ import annotations

import math
import os
import random
import select
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from .ardupilot import ArduCopter
from .autopilot import (ACCEPTED, CMD_REQUEST_AUTOPILOT_CAPABILITIES, CMD_REQUEST_MESSAGE,
                        CMD_SET_MESSAGE_INTERVAL, SEV_INFO, UNSUPPORTED, Autopilot, CommandMsg,
                        Estimate, SetpointMsg, StartState)
from .autopilot import DENIED
from .dynamics import (ActuatorCommand, Disturbance, Plant, PointMass, PointMassParams,
                       RigidBody, RigidBodyParams, ThrustLimits)
from .errors import EstimateErrors
from .link import Link, LinkFaults, mavlink
from .px4 import Px4
from .geo import DEFAULT_HOME  # noqa: I001  (kept apart: small merge surface)
from .telemetry import ESTIMATE_STREAMS, STATUS_STREAMS, Telemetry
from .truth import EventLog, TruthWriter, clean
from .wind import Wind

MSG_HEARTBEAT = 0
MSG_SET_MODE = 11
MSG_PARAM_REQUEST_READ = 20
MSG_PARAM_REQUEST_LIST = 21
MSG_PARAM_SET = 23
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_COMMAND_INT = 75
MSG_COMMAND_LONG = 76
MSG_SET_POSITION_TARGET_LOCAL_NED = 84
MSG_AUTOPILOT_VERSION = 148
MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_GLOBAL_POSITION_INT = 1, 24, 33
MSG_BATTERY_STATUS, MSG_HOME_POSITION, MSG_EXTENDED_SYS_STATE = 147, 242, 245
STREAMED = ESTIMATE_STREAMS  # at the estimate period; telemetry.STATUS_STREAMS at their own

CRASH_SPEED = 3.0          # m/s: touchdown faster than this while armed and not landing
RESTART_SILENCE_US = 2_000_000
MISSES_TO_FREE = 3
MIN_INTERVAL_US = 1000

EXIT_OK, EXIT_ERROR, EXIT_CRASH = 0, 1, 3


@dataclass
class Config:
    """Everything the command line sets (see cli.py and README.md for units and meaning)."""

    autopilot: str = "px4"
    model: str = "pointmass"
    lag: float = 0.05
    mass: float | None = None
    #: Point mass's linear drag Pi, 1/s; None: the paper's airframe (``plant_drag``).
    drag: float | None = None
    tilt_max_deg: float = 45.0
    max_thrust: float = 2.0
    disturbance: Disturbance = field(default_factory=Disturbance)
    pos_noise: float = 0.0
    vel_noise: float = 0.0
    seed: int = 1
    drop: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    rate: float = 50.0
    lockstep: bool = False
    lockstep_timeout: float = 0.2
    speed: float = 1.0
    start: StartState = field(default_factory=lambda: StartState("airborne", (0.0, 0.0, -10.0)))
    duration: float = 0.0
    truth: str | None = None
    events: str | None = None
    connection: str = "udpout:127.0.0.1:14540"
    gcs: str | None = "udpout:127.0.0.1:14550"
    sysid: int = 1
    compid: int = 1
    takeover_at: float | None = None
    blackout: tuple[float, float] | None = None
    hold_file: str | None = None
    nan_estimate_at: float | None = None
    reject_offboard: int = 0
    restart_at: float | None = None
    signing_key: bytes | None = None
    allow_unsigned: bool = False
    # Estimate errors and wind (sitl/README.md "Estimate errors and wind"; all off by default).
    pos_gm: tuple[float, float] | None = None
    vel_gm: tuple[float, float] | None = None
    pos_drift: float = 0.0
    est_delay: float = 0.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust: float = 0.0
    wind_drag: float = 0.5
    home: tuple[float, float, float] = DEFAULT_HOME


def build_wind(cfg: Config, rng: random.Random) -> Wind | None:
    """Mean wind and gusts of ``cfg`` (None when both are off); Dryden altitude = start's."""
    if cfg.gust <= 0.0 and not any(cfg.wind):
        return None
    return Wind(cfg.wind, cfg.gust, -cfg.start.pos[2], rng)


def plant_drag(cfg: Config) -> float:
    """The point mass's linear drag Pi (1/s): ``--drag``, else the paper's Table 2 airframe
    (Pi = 0.01) whichever autopilot flies it. Drag belongs to the airframe, not to the
    autopilot: PX4 SITL's SIH airframe has ``px4.SIH_DRAG`` = 1.0 (fitted to the recorded PX4
    SIH traces; ``--drag 1`` flies it, and the conformance test replays those traces with it),
    while the paper's scenarios fly the paper's quadrotor."""
    if cfg.drag is not None:
        return cfg.drag
    return PointMassParams().drag


def build_plant(cfg: Config, wind: Wind | None = None) -> Plant:
    """The airframe model selected by ``cfg`` at the start position."""
    airborne = cfg.start.airborne
    if cfg.model == "rigidbody":
        rp = RigidBodyParams(mass=cfg.mass if cfg.mass is not None else 1.0,
                             tilt_max=math.radians(cfg.tilt_max_deg))
        return RigidBody(rp, cfg.disturbance, cfg.start.pos, on_ground=not airborne,
                         wind=wind)
    limits = ThrustLimits(hover=1.0 / cfg.max_thrust, max=1.0, min=0.12,
                          tilt_max=math.radians(cfg.tilt_max_deg))
    # Both personalities answer an acceleration setpoint with their own response (ArduCopter's
    # ATC_INPUT_TC lag, PX4 SIH's dead time and lags: px4.RESPONSE_*, as measured on their
    # SITL); the point mass's default lag is part of it, more (``--lag``) still adds. The
    # stub's own modes fly without that response, and so without the default 0.05 s.
    lag = max(cfg.lag - PointMassParams().lag, 0.0)
    pp = PointMassParams(mass=cfg.mass if cfg.mass is not None else 2.0, lag=lag,
                         drag=plant_drag(cfg), limits=limits)
    return PointMass(pp, cfg.disturbance, cfg.start.pos, on_ground=not airborne, wind=wind,
                     wind_drag=cfg.wind_drag)


def build_autopilot(cfg: Config) -> Autopilot:
    """The personality of ``cfg`` with its response to an acceleration setpoint switched on
    where the airframe model does not make it: ArduCopter's ATC_INPUT_TC lag on the point
    mass only (the rigid body's attitude loops are the lag); PX4 SIH's response on both, the
    rigid body getting only the dead time its loops do not make (``Px4.use_airframe``)."""
    if cfg.autopilot == "ardupilot":
        ardu = ArduCopter(cfg.start, cfg.reject_offboard)
        ardu.attitude_enabled = cfg.model == "pointmass"
        return ardu
    px4 = Px4(cfg.start, cfg.reject_offboard)
    px4.use_airframe(cfg.model)
    return px4


@dataclass
class LinkState:
    """Per-link stream settings: interval (us, -1 disabled) and next due time per message."""

    link: Link
    interval: dict[int, int]
    next_due: dict[int, int]


class Vehicle:
    """The running stub. ``run()`` returns the process exit code (0 normal, 3 crash)."""

    def __init__(self, cfg: Config, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.clock = clock
        self.wall0 = clock()
        master = random.Random(cfg.seed)
        # Independent streams from the one seed, so unrelated traffic never shifts the noise.
        self.noise_rng = random.Random(master.getrandbits(64))
        seeds = [master.getrandbits(64) for _ in range(4)]
        # One more stream per estimate-error/wind model (drawn after the ones above, always,
        # so the existing streams and each other's draws never move): pos GM, vel GM, drift,
        # gusts.
        model_rngs = [random.Random(master.getrandbits(64)) for _ in range(4)]
        faults = LinkFaults(drop=cfg.drop, latency=cfg.latency_ms / 1000.0,
                            jitter=cfg.jitter_ms / 1000.0)
        self.default_interval_us = int(round(1e6 / cfg.rate))
        self.links: list[LinkState] = []
        off = Link("offboard", cfg.connection, cfg.sysid, cfg.compid, faults,
                   random.Random(seeds[0]), random.Random(seeds[1]), cfg.signing_key,
                   cfg.allow_unsigned, link_id=0)
        self.offboard = self._add_link(off)
        self.gcs: LinkState | None = None
        if cfg.gcs:
            gcs = Link("gcs", cfg.gcs, cfg.sysid, cfg.compid, LinkFaults(),
                       random.Random(seeds[2]), random.Random(seeds[3]), cfg.signing_key,
                       cfg.allow_unsigned, link_id=1)
            self.gcs = self._add_link(gcs)
        self.plant = build_plant(cfg, build_wind(cfg, model_rngs[3]))
        min_step_us = max(1, min(MIN_INTERVAL_US, self.default_interval_us))
        self.est_errors = EstimateErrors(cfg.pos_gm, cfg.vel_gm, cfg.pos_drift, cfg.est_delay,
                                         min_step_us / 1e6, model_rngs[:3])
        self.ap = build_autopilot(cfg)
        self.truth = TruthWriter(cfg.truth) if cfg.truth else None
        self.events = EventLog(cfg.events)
        # Clock and schedule (integer microseconds of simulated time).
        self.t_us = 0
        self.step_us = self.default_interval_us
        self.boot_us = 0
        self.next_hb_us = 0
        self.silent_until_us: int | None = None
        self.now_s = 0.0
        self.stop = False
        # Lockstep.
        self.engaged = False
        self.consecutive_misses = 0
        self.sp_seen = False
        self.estimate_flushed = False
        self.anchor: tuple[float, float] = (self.wall0, 0.0)
        # Faults fired.
        self.takeover_done = cfg.takeover_at is None
        self.restart_done = cfg.restart_at is None
        self.nan_done = cfg.nan_estimate_at is None
        # --hold-estimates-until: estimates wait for a file (an event, not a time); the held
        # steps outside any blackout extend --duration so the flight after it is unchanged.
        self.hold_released = cfg.hold_file is None
        self.hold_extra_us = 0
        # Counters.
        self.stats: dict[str, int] = {"lockstep_misses": 0, "commands": 0, "forwarded": 0,
                                      "ignored_while_rebooting": 0, "touchdowns": 0,
                                      "malformed": 0}
        self.crashed = False
        self.crash_speed: float | None = None
        self.version_uid = 0x4658534954_4C0000 + cfg.sysid
        self.telem = Telemetry(cfg.home, (cfg.start.pos[0], cfg.start.pos[1]),
                               cfg.autopilot == "ardupilot")

    def _default_intervals(self) -> dict[int, int]:
        """Every stream's default interval (us, -1 off): estimate streams at the estimate
        period, status streams at their own rate (telemetry.STATUS_STREAMS)."""
        out = {m: self.default_interval_us for m in STREAMED}
        out.update(STATUS_STREAMS)
        return out

    def _add_link(self, link: Link) -> LinkState:
        iv = self._default_intervals()
        ls = LinkState(link, iv, {m: 0 for m in iv})
        self.links.append(ls)
        return ls

    # -- helpers ----------------------------------------------------------------------------

    @property
    def link_port(self) -> int | None:
        return self.offboard.link.local_port

    @property
    def gcs_port(self) -> int | None:
        return self.gcs.link.local_port if self.gcs else None

    def wall(self) -> float:
        return self.clock() - self.wall0

    def silent(self) -> bool:
        return self.silent_until_us is not None

    def time_boot_ms(self) -> int:
        return max(0, (self.t_us - self.boot_us) // 1000)

    def estimate(self) -> Estimate:
        st = self.plant.state()
        a = self.plant.applied_accel(self.ap.last_cmd)
        d = self.plant.disturbance_accel()
        return Estimate(st.pos, st.vel, (a[0] + d[0], a[1] + d[1], a[2] + d[2]), st.euler[2],
                        st.on_ground)

    def log(self, event: dict[str, Any]) -> None:
        self.events.write(event, self.wall())

    def log_now(self, kind: str, **fields: Any) -> None:
        self.log({"t": round(self.now_s, 6), "event": kind, **fields})

    # -- main loop --------------------------------------------------------------------------

    def run(self) -> int:
        cfg = self.cfg
        duration_us = int(round(cfg.duration * 1e6)) if cfg.duration > 0 else None
        self.anchor = (self.clock(), 0.0)
        while True:
            now = self.t_us / 1e6
            self.now_s = now
            # Did an estimate reach the offboard wire at t_k (new, or out of the delay line)?
            self.estimate_flushed = False
            self._io(now)
            self._scheduled_faults(now)
            est = self.estimate()
            self.ap.tick(now, est)
            self._drain_autopilot(now)
            delivered = self._publish(now)
            step_s = self.step_us / 1e6
            if self.stop or (duration_us is not None
                             and self.t_us >= duration_us + self.hold_extra_us):
                cmd = self.ap.control(now, self.estimate(), step_s)
                self._truth_row(now, cmd)
                return EXIT_OK
            self._wait(delivered, now, now + step_s)
            if self.stop:
                cmd = self.ap.control(now, self.estimate(), step_s)
                self._truth_row(now, cmd)
                return EXIT_OK
            self.now_s = now
            cmd = self.ap.control(now, self.estimate(), step_s)
            self._drain_autopilot(now)
            self._truth_row(now, cmd)
            self.plant.advance(step_s, cmd)
            self.t_us += self.step_us
            self.plant.t = self.t_us / 1e6  # no float drift against the integer clock
            if self._check_touchdown():
                return EXIT_CRASH
            # The offboard link's LOCAL_POSITION_NED interval is the estimate period.
            iv = self.offboard.interval[MSG_LOCAL_POSITION_NED]
            if iv > 0:
                self.step_us = iv

    def _check_touchdown(self) -> bool:
        speed = self.plant.impact_speed
        if speed is None:
            return False
        self.plant.impact_speed = None
        self.stats["touchdowns"] += 1
        t = self.t_us / 1e6
        self.log({"t": round(t, 6), "event": "touchdown", "speed": round(speed, 6),
                  "armed": self.ap.armed, "mode": self.ap.mode})
        if speed > CRASH_SPEED and self.ap.armed and self.ap.mode != "LAND":
            self.crashed = True
            self.crash_speed = speed
            self.log({"t": round(t, 6), "event": "crash", "speed": round(speed, 6),
                      "mode": self.ap.mode})
            return True
        return False

    def _truth_row(self, now: float, cmd: ActuatorCommand) -> None:
        if self.truth is None:
            return
        st = self.plant.state()
        self.truth.row(st, self.ap.last_accel_setpoint(), self.plant.applied_accel(cmd),
                       self.plant.disturbance_accel(), self.ap.mode, self.ap.armed,
                       self.ap.offboard_active(now))

    # -- waiting and pacing -----------------------------------------------------------------

    def _wait(self, delivered: bool, t_now: float, t_next: float) -> None:
        """Lockstep wait for a setpoint, or pace to real time x --speed."""
        cfg = self.cfg
        self.sp_seen = False
        if cfg.lockstep and self.engaged and delivered:
            got = self._io_until(self.clock() + cfg.lockstep_timeout, stop_on_setpoint=True,
                                 sim_span=None)
            if got:
                self.consecutive_misses = 0
            else:
                self.stats["lockstep_misses"] += 1
                self.consecutive_misses += 1
                self.log_now("lockstep_miss", consecutive=self.consecutive_misses,
                             timeout=cfg.lockstep_timeout)
                if self.consecutive_misses >= MISSES_TO_FREE:
                    self.engaged = False
                    self.log_now("lockstep_free", reason="misses")
            self.anchor = (self.clock(), t_next)
            return
        wall_now = self.clock()
        aw, at = self.anchor
        target = aw + (t_next - at) / cfg.speed
        if target < wall_now - 0.1:
            # Fell behind (slow host): re-anchor instead of bursting to catch up.
            self.anchor = (wall_now, t_now)
            target = wall_now + (t_next - t_now) / cfg.speed
        stop = cfg.lockstep and delivered
        # With --lockstep simulated time stays on the step grid even while pacing, so delays
        # come out at step boundaries in every phase of the run (deterministic).
        span = None if cfg.lockstep else (t_now, t_next)
        got = self._io_until(target, stop_on_setpoint=stop, sim_span=span)
        if got and stop:
            self.engaged = True
            self.consecutive_misses = 0
            self.log_now("lockstep_engaged")
            self.anchor = (self.clock(), t_next)

    def _io_until(self, deadline: float, stop_on_setpoint: bool,
                  sim_span: tuple[float, float] | None) -> bool:
        """Serve the links until ``deadline`` (wall); True if stopped by a setpoint.

        ``sim_span`` (free running): simulated time is interpolated across the wait so that
        delayed datagrams come out at their due time; None (lockstep): time stands still."""
        fds = [ls.link.fileno() for ls in self.links]
        rlist = [fd for fd in fds if fd is not None]
        while True:
            if self.stop:
                return False
            wall = self.clock()
            if sim_span is not None:
                t0, t1 = sim_span
                aw, at = self.anchor
                self.now_s = min(t1, max(t0, at + (wall - aw) * self.cfg.speed))
            self._io(self.now_s)
            if stop_on_setpoint and self.sp_seen:
                return True
            remaining = deadline - wall
            if remaining <= 0:
                return False
            timeout = remaining
            if sim_span is not None:
                due = [d for d in (ls.link.next_due() for ls in self.links) if d is not None]
                if due:
                    timeout = min(timeout, max(0.0, (min(due) - self.now_s) / self.cfg.speed))
            timeout = min(timeout, 0.05)
            if rlist:
                try:
                    select.select(rlist, [], [], timeout)
                except InterruptedError:
                    pass
            else:
                time.sleep(timeout)

    # -- IO ---------------------------------------------------------------------------------

    def _io(self, now: float) -> None:
        """Read sockets, handle due inbound datagrams, flush due outbound ones."""
        for ls in self.links:
            seen = ls.link.poll(now)
            if ls is self.offboard and MSG_SET_POSITION_TARGET_LOCAL_NED in seen:
                self.sp_seen = True
        for ls in self.links:
            for data in ls.link.due(now):
                if self.silent():
                    self.stats["ignored_while_rebooting"] += 1
                    continue
                for msg in ls.link.parse(data):
                    self._handle(ls, msg, now)
        for ls in self.links:
            self._flush(ls, now)

    def _flush(self, ls: LinkState, now: float) -> None:
        tags = ls.link.flush(now)
        if ls is self.offboard and "estimate" in tags:
            self.estimate_flushed = True

    def _send(self, ls: LinkState, msg: Any, now: float, tag: str | None = None) -> None:
        if self.silent():
            return
        ls.link.send(msg, now, tag)

    def _send_all(self, msg_factory: Callable[[], Any], now: float,
                  tag: str | None = None) -> None:
        for ls in self.links:
            self._send(ls, msg_factory(), now, tag)

    def _handle(self, ls: LinkState, msg: Any, now: float) -> None:
        """Route one received message: handle it, forward it, or both."""
        sysid, compid = self.cfg.sysid, self.cfg.compid
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if ts is None:
            handle, forward = True, True
        elif ts != 0 and ts != sysid:
            handle, forward = False, True
        elif ts == sysid and (tc is None or tc == compid):
            handle, forward = True, False
        elif tc is not None and tc not in (0, compid):
            handle, forward = False, True
        else:
            handle, forward = True, True
        if forward and src != (sysid, compid):
            for other in self.links:
                if other is not ls:
                    other.link.send_raw(msg.get_msgbuf(), now)
                    self.stats["forwarded"] += 1
        if handle:
            try:
                self._dispatch(ls, msg, now)
            except (ValueError, TypeError, OverflowError, AttributeError) as e:
                # A well-framed message with unusable content: counted, logged, ignored.
                self.stats["malformed"] += 1
                self.log_now("malformed", msg=msg.get_type(), error=str(e)[:120])

    def _dispatch(self, ls: LinkState, msg: Any, now: float) -> None:
        mid = msg.get_msgId()
        if mid == MSG_SET_POSITION_TARGET_LOCAL_NED:
            sp = SetpointMsg(msg.target_system, msg.target_component, msg.coordinate_frame,
                             msg.type_mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
                             (msg.afx, msg.afy, msg.afz), msg.yaw, msg.yaw_rate)
            self.ap.handle_setpoint(sp, now, self.estimate())
            self._drain_autopilot(now)
        elif mid in (MSG_COMMAND_LONG, MSG_COMMAND_INT):
            if mid == MSG_COMMAND_LONG:
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                          msg.param6, msg.param7)
            else:
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                          float(msg.y), msg.z)
            cmd = CommandMsg(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent())
            self._on_command(ls, cmd, now)
        elif mid == MSG_SET_MODE:
            result = self.ap.request_custom_mode(msg.base_mode, msg.custom_mode, now,
                                                 self.estimate())
            self.log_now("set_mode", base_mode=msg.base_mode, custom_mode=msg.custom_mode,
                         result=result, source_system=msg.get_srcSystem(),
                         source_component=msg.get_srcComponent())
            self._drain_autopilot(now)
        elif mid == MSG_PARAM_REQUEST_LIST:
            for name in self.ap.params.names():
                self._send(ls, self._param_value(name), now)
        elif mid == MSG_PARAM_REQUEST_READ:
            names = self.ap.params.names()
            if msg.param_index >= 0:
                if msg.param_index < len(names):
                    self._send(ls, self._param_value(names[msg.param_index]), now)
            else:
                name = _param_name(msg.param_id)
                if self.ap.params.index(name) is not None:
                    self._send(ls, self._param_value(name), now)
        elif mid == MSG_PARAM_SET:
            self._on_param_set(msg, now)

    def _on_command(self, ls: LinkState, cmd: CommandMsg, now: float) -> None:
        self.stats["commands"] += 1
        after: list[Any] = []
        c, p = cmd.command, cmd.params
        if c == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(ls, p[0], p[1])
        elif c == CMD_REQUEST_MESSAGE:
            # Any message the stub publishes, once, after the ACK (PX4 mavlink_receiver.cpp
            # handle_message_command_both / ArduPilot GCS_Common.cpp
            # handle_command_request_message); anything else UNSUPPORTED.
            mid = int(p[0]) if math.isfinite(p[0]) and abs(p[0]) < 2 ** 24 else -1
            one = self._one_shot(mid, now)
            result = ACCEPTED if one is not None else UNSUPPORTED
            if one is not None:
                after.append(one)
        elif c == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = ACCEPTED
            after.append(self._autopilot_version())
        else:
            result = self.ap.handle_command(cmd, now, self.estimate())
        self.log_now("command", command=c, params=list(p), source_system=cmd.source_system,
                     source_component=cmd.source_component, result=result)
        self._send(ls, mavlink.MAVLink_command_ack_message(
            c, result, 0, 0, cmd.source_system, cmd.source_component), now)
        for m in after:
            self._send(ls, m, now)
        self._drain_autopilot(now)

    def _set_interval(self, ls: LinkState, msg_id: float, interval: float) -> int:
        """SET_MESSAGE_INTERVAL per link: interval us, -1 (any negative) off, 0 default
        (PX4 mavlink_receiver.cpp set_message_interval, ArduPilot GCS_Common.cpp
        handle_command_set_message_interval). UNSUPPORTED for ids the stub does not stream;
        HEARTBEAT is fixed at 1 Hz (PX4 refuses it too): DENIED."""
        if not math.isfinite(msg_id) or not math.isfinite(interval):
            return UNSUPPORTED
        mid = int(msg_id)
        if mid != msg_id:
            return UNSUPPORTED
        if mid == MSG_HEARTBEAT:
            return DENIED
        if mid not in ls.interval:
            return UNSUPPORTED
        if interval < 0:
            ls.interval[mid] = -1
        elif interval == 0:
            ls.interval[mid] = self._default_intervals()[mid]
        else:
            ls.interval[mid] = max(MIN_INTERVAL_US, int(interval))
        ls.next_due[mid] = self.t_us
        return ACCEPTED

    def _on_param_set(self, msg: Any, now: float) -> None:
        name = _param_name(msg.param_id)
        table = self.ap.params
        if table.index(name) is None:
            self.log_now("param_set", name=name, accepted=False, reason="unknown")
            return
        value = table.decode(msg.param_value, msg.param_type)
        ok = value is not None and table.set(name, value)
        if ok:
            self.ap.param_changed(name)
        self.log_now("param_set", name=name, value=value, accepted=ok,
                     current=table[name], source_system=msg.get_srcSystem(),
                     source_component=msg.get_srcComponent())
        for ls in self.links:
            self._send(ls, self._param_value(name), now)

    # -- outgoing messages ------------------------------------------------------------------

    def _param_value(self, name: str) -> Any:
        table = self.ap.params
        value, ptype = table.encode(name)
        idx = table.index(name)
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), value, ptype,
                                                   len(table), idx if idx is not None else -1)

    def _heartbeat(self) -> Any:
        typ, ap, base, custom, status = self.ap.heartbeat()
        return mavlink.MAVLink_heartbeat_message(typ, ap, base, custom, status, 3)

    def _autopilot_version(self) -> Any:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        if self.cfg.autopilot == "ardupilot":
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = 4 << 24 | 5 << 16 | 0 << 8 | 255
        else:
            caps |= mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = 1 << 24 | 14 << 16 | 0 << 8 | 255
        return mavlink.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.version_uid)

    def _one_shot(self, mid: int, now: float) -> Any | None:
        """One copy of message ``mid`` as published now, None if the stub has no such
        message to send on request."""
        if mid == MSG_HEARTBEAT:
            return self._heartbeat()
        if mid == MSG_AUTOPILOT_VERSION:
            return self._autopilot_version()
        st = self.plant.state()
        tb = self.time_boot_ms()
        if mid == MSG_LOCAL_POSITION_NED:
            return mavlink.MAVLink_local_position_ned_message(tb, *st.pos, *st.vel)
        if mid == MSG_ATTITUDE:
            return mavlink.MAVLink_attitude_message(tb, *st.euler, *st.rates)
        return self._status_msg(mid, now)

    def _status_msg(self, mid: int, now: float) -> Any | None:
        """A telemetry.STATUS_STREAMS message from the current state (None: not one)."""
        telem = self.telem
        st = self.plant.state()
        t_us = max(0, self.t_us - self.boot_us)
        if mid == MSG_SYS_STATUS:
            return telem.sys_status(self.ap.prearm_ok(now, self.estimate()))
        if mid == MSG_EXTENDED_SYS_STATE:
            return telem.extended_sys_state(self.ap.landed_state(self.estimate()))
        if mid == MSG_GLOBAL_POSITION_INT:
            return telem.global_position_int(self.time_boot_ms(), st.pos, st.vel, st.euler[2])
        if mid == MSG_GPS_RAW_INT:
            return telem.gps_raw_int(t_us, st.pos, st.vel)
        if mid == MSG_HOME_POSITION:
            return telem.home_position(t_us)
        if mid == MSG_BATTERY_STATUS:
            return telem.battery_status()
        if mid == MSG_AUTOPILOT_VERSION:
            return self._autopilot_version()
        return None

    def _publish_status(self, now: float) -> None:
        """The status streams due at t_k, scheduled on simulated time like the estimate
        streams (so lockstep runs are not paced by them)."""
        t_us = self.t_us
        self.telem.advance(now, self.ap.armed)
        for ls in self.links:
            for mid in STATUS_STREAMS:
                iv = ls.interval[mid]
                if iv < 0 or t_us < ls.next_due[mid]:
                    continue
                ls.next_due[mid] = max(ls.next_due[mid] + iv, t_us + 1)
                msg = self._status_msg(mid, now)
                if msg is not None:
                    self._send(ls, msg, now)

    def _drain_autopilot(self, now: float) -> None:
        out = self.ap.drain()
        for ev in out.events:
            self.log(ev)
        for severity, text in out.texts:
            self._send_all(lambda: mavlink.MAVLink_statustext_message(
                severity, text.encode("ascii", "replace")), now)
        if out.heartbeat_now:
            self._send_all(self._heartbeat, now)

    def _held(self, blackout: bool) -> bool:
        """Whether --hold-estimates-until still withholds estimates (its file is missing);
        counts the steps it alone withholds."""
        if self.hold_released:
            return False
        assert self.cfg.hold_file is not None
        if os.path.exists(self.cfg.hold_file):
            self.hold_released = True
            self.log_now("hold_released", held_s=self.hold_extra_us / 1e6)
            return False
        if not blackout:
            self.hold_extra_us += self.step_us
        return True

    def _publish(self, now: float) -> bool:
        """Heartbeat and telemetry due at t_k; True if an estimate reached the offboard wire
        during this step so far (published now, or released by the delay line)."""
        st = self.plant.state()
        self.est_errors.record(now, st.pos, st.vel)
        if self.silent():
            return False
        t_us = self.t_us
        if t_us >= self.next_hb_us:
            self._send_all(self._heartbeat, now)
            self.next_hb_us += 1_000_000
            if self.next_hb_us <= t_us:
                self.next_hb_us = t_us + 1_000_000
        pos, vel = self.est_errors.truth(now, st.pos, st.vel)
        cfg = self.cfg
        if cfg.pos_noise > 0.0 or cfg.vel_noise > 0.0:
            g, sp, sv = self.noise_rng.gauss, cfg.pos_noise, cfg.vel_noise
            # Always six draws per period (x, y, z, vx, vy, vz), in this order.
            pos = (pos[0] + g(0.0, sp), pos[1] + g(0.0, sp), pos[2] + g(0.0, sp))
            vel = (vel[0] + g(0.0, sv), vel[1] + g(0.0, sv), vel[2] + g(0.0, sv))
        pos, vel = self.est_errors.add(now, pos, vel)
        want_nan = (not self.nan_done and cfg.nan_estimate_at is not None
                    and now >= cfg.nan_estimate_at)
        blackout = cfg.blackout is not None and cfg.blackout[0] <= now < cfg.blackout[1]
        if self._held(blackout):
            blackout = True
        tb = self.time_boot_ms()
        for ls in self.links:
            for mid in STREAMED:
                iv = ls.interval[mid]
                if iv < 0 or t_us < ls.next_due[mid]:
                    continue
                ls.next_due[mid] = max(ls.next_due[mid] + iv, t_us + 1)
                if mid == MSG_LOCAL_POSITION_NED:
                    if blackout:
                        continue
                    x, vx = (math.nan, math.nan) if want_nan else (pos[0], vel[0])
                    msg = mavlink.MAVLink_local_position_ned_message(
                        tb, x, pos[1], pos[2], vx, vel[1], vel[2])
                    self._send(ls, msg, now, "estimate")
                    if want_nan and ls is self.offboard:
                        self.nan_done = True
                        self.log_now("nan_estimate")
                else:
                    r, p, y = st.euler
                    msg = mavlink.MAVLink_attitude_message(tb, r, p, y, *st.rates)
                    self._send(ls, msg, now)
        self._publish_status(now)
        for ls in self.links:
            self._flush(ls, now)
        return self.estimate_flushed

    # -- scheduled faults -------------------------------------------------------------------

    def _scheduled_faults(self, now: float) -> None:
        cfg = self.cfg
        est = self.estimate()
        if not self.takeover_done and cfg.takeover_at is not None and now >= cfg.takeover_at:
            self.takeover_done = True
            self.ap.takeover(now, est)
            self.ap.text(SEV_INFO, "Pilot took over (RC mode switch)")
            self._drain_autopilot(now)
        if not self.restart_done and cfg.restart_at is not None and now >= cfg.restart_at:
            self.restart_done = True
            self.log_now("restart", phase="down", silent_s=RESTART_SILENCE_US / 1e6)
            self.ap.restart(now, est)
            self.silent_until_us = self.t_us + RESTART_SILENCE_US
            for ls in self.links:
                ls.link.out.clear()
            self._drain_autopilot(now)
        if self.silent_until_us is not None and self.t_us >= self.silent_until_us:
            self.silent_until_us = None
            self.boot_us = self.t_us
            for ls in self.links:
                ls.interval = self._default_intervals()
                ls.next_due = {m: self.t_us for m in ls.interval}
            self.step_us = self.default_interval_us
            self.next_hb_us = self.t_us
            self.log_now("restart", phase="up")

    # -- summary ----------------------------------------------------------------------------

    def summary(self, exit_code: int) -> dict[str, Any]:
        c = self.ap.counters
        st = self.plant.state()
        dropped_out = sum(ls.link.out.dropped for ls in self.links)
        dropped_in = sum(ls.link.inb.dropped for ls in self.links)
        return clean({
            "event": "summary",
            "exit_code": exit_code,
            "autopilot": self.cfg.autopilot,
            "model": self.cfg.model,
            "sim_time": round(self.t_us / 1e6, 6),
            "wall_time": round(self.wall(), 6),
            "setpoints_accepted": c.setpoints_accepted,
            "setpoints_rejected": c.setpoints_rejected,
            "setpoints_ignored": c.setpoints_ignored,
            "lockstep_misses": self.stats["lockstep_misses"],
            "mode_changes": c.mode_changes,
            "commands": self.stats["commands"],
            "forwarded": self.stats["forwarded"],
            "bad_frames": sum(ls.link.bad_frames for ls in self.links),
            "bad_signatures": sum(ls.link.bad_signatures for ls in self.links),
            "malformed": self.stats["malformed"],
            "io_errors": sum(ls.link.io_errors for ls in self.links),
            "dropped_out": dropped_out,
            "dropped_in": dropped_in,
            "ignored_while_rebooting": self.stats["ignored_while_rebooting"],
            "events": self.events.count,
            "truth_rows": self.truth.rows if self.truth else 0,
            "crash": self.crashed,
            "crash_speed": self.crash_speed,
            "final": {"t": round(st.t, 6), "x": st.pos[0], "y": st.pos[1], "z": st.pos[2],
                      "vx": st.vel[0], "vy": st.vel[1], "vz": st.vel[2],
                      "mode": self.ap.mode, "armed": self.ap.armed,
                      "on_ground": st.on_ground},
        })

    def close(self) -> None:
        if self.truth is not None:
            self.truth.close()
        self.events.close()
        for ls in self.links:
            try:
                ls.link.flush(math.inf)
            except OSError:
                pass
            ls.link.close()


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]




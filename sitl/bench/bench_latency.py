"""End-to-end latency bench of an offboard controller: estimate out, setpoint back.

    python sitl/bench/bench_latency.py [--controller-cmd "CMD ... udpin:127.0.0.1:{port} ..."]
        [--rate 50,250,1000] [--background 0,10000] [--duration 60] [--json FILE]
        [--warmup-timeout 20] [--grace 0.5] [--wind N,E,D] [--log-dir DIR]

The bench plays a PX4 vehicle itself (no fxsitl, so the only Python in the measured path is
this loop): it starts the controller with ``--controller-cmd`` (``{port}`` becomes a free
loopback UDP port the controller must listen on, ``{duration}`` a run length that outlasts
the bench), and from its own socket sends HEARTBEAT at 1 Hz (sysid 1, compid 1, autopilot
PX4 12, type QUADROTOR 2, base_mode 129, custom_mode Hold 0x03040000, OFFBOARD 0x00060000
once switched) and LOCAL_POSITION_NED at ``--rate`` Hz (time_boot_ms = vehicle ms, one
distinct value per estimate). A point mass integrates the accelerations of accepted
setpoints (frame LOCAL_NED, acceleration fields used, finite) in OFFBOARD and holds still
in Hold, so a working controller keeps the hover bounded. DO_SET_MODE (176) with param1
bit 0 and param2 = 6 is ACCEPTED once setpoints have streamed for 1 s (TEMPORARILY_REJECTED
before, like PX4), then the heartbeat switches at once; Hold (4/3) and Land (4/6, flown as
Hold) are ACCEPTED too, other modes DENIED. ARM (400, param1 1) is ACCEPTED (the vehicle
is armed), SET_MESSAGE_INTERVAL (511) ACCEPTED without changing ``--rate``; other commands
are UNSUPPORTED. Every command id received is counted (``commands``).

The measured window starts at the first estimate after the switch to OFFBOARD and lasts
``--duration`` s. Each estimate is stamped just before ``sendto`` and each setpoint whose
time_boot_ms matches is stamped by the kernel on arrival (``SO_TIMESTAMPNS``, so the
bench's own wake-up from ``select`` is not counted; ``latency_user_us`` is the same measured
in user space after ``recvmsg``). Per rate and background level: estimates, setpoints, lost
(estimates of the window without a setpoint by the end of ``--grace``), duplicates,
latency p50/p90/p99/max in microseconds, the same over the first and the last 10 s of the
window (growth shows as a difference), the longest gap between setpoints, and the
controller's CPU time per setpoint (utime + stime of ``/proc/<pid>/stat`` between the
window's start and end, all threads, divided by the setpoints received; 10 ms ticks, so
``cpu.sched_per_step_us`` gives the same from the per-thread ``schedstat`` run time in ns).
``max_send_gap_ms`` is the longest silence of the bench's own estimate stream in the window
(the bench's scheduling on a loaded machine: a silence past a controller's stale timeout
fails a correct controller safe). ``rss_kb_start`` / ``rss_kb_end``: the controller's resident memory at the window's start
and end (growth over a long window shows there). A controller that exits after the window
(fxtrack fails safe on the stale estimates once the bench stops streaming) is recorded in
``controller_exit_after_window``, not as a death.

``--background N`` sends N unrelated valid frames per second (ATTITUDE, SYS_STATUS,
GLOBAL_POSITION_INT, LOCAL_POSITION_NED of another vehicle, sysid 2, and a ground station
HEARTBEAT, sysid 255) to the controller's port from a second socket, paced in 1 ms
batches, from the first setpoint on. Setpoints that arrive on that second socket are
counted as ``misdirected`` (a controller that answers the last sender), answers to the other
vehicle's estimates as ``foreign_answered``.

The bench stays cheap: frames are built with ``struct`` and a C CRC, received frames are
matched on the raw message id and time field, never parsed by pymavlink. Its own CPU share
is reported (``bench_core_percent``); run it with ``tools/echo_controller.py`` as the
controller to see its floor.

Every run starts a fresh controller, waits (bounded) until its port shows up bound in
``/proc/net/udp`` so the first heartbeat is not lost, and kills it at the end (SIGTERM, then
SIGKILL after 3 s). ``--wind`` adds a constant acceleration to the point mass (the
observer's job). Prints a markdown table; ``--json FILE`` writes every figure. Exit code 0
when every run got setpoints in its window (lost estimates are reported, not fatal), 1 when
a controller died, never got the vehicle into OFFBOARD within ``--warmup-timeout`` s or
answered nothing in its window, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import select
import shlex
import socket
import struct
import subprocess
import sys
import tempfile
import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from tools import mavframe as mf  # noqa: E402

PX4_HOLD = 0x03040000
PX4_OFFBOARD = 0x00060000
PX4_LAND = 0x06040000
BOOT_MS0 = 5000  # the vehicle "booted" 5 s before the bench's first estimate
FOREIGN_MS0 = 0xF0000000  # time_boot_ms of the other vehicle's estimates (never ours)
ACCEL_BITS = 64 | 128 | 256
BATCH_NS = 1_000_000  # background pacing granularity
MAX_RATE = 1000  # time_boot_ms must stay distinct per estimate
SKIP_AFTER_NS = 20_000_000  # behind schedule by more than this: skip instead of catching up

_LPN = mf.message_class("LOCAL_POSITION_NED")
_HB = mf.message_class("HEARTBEAT")
_ACK = mf.message_class("COMMAND_ACK")
_SP_TIME = struct.Struct("<I")
_SP_ACC = struct.Struct("<fff")
_SP_MASK = struct.Struct("<HBBB")
_CMD = struct.Struct("<fffffffHBB")
_HB_IN = struct.Struct("<IBBBBB")
_TIMESPEC = struct.Struct("@qq")
# Linux: SO_TIMESTAMPNS = SCM_TIMESTAMPNS = 35 (the socket module does not export it).
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
ANC_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def default_controller_cmd() -> str:
    return (f"{shlex.quote(sys.executable)} {shlex.quote(str(HERE / 'baseline_controller.py'))}"
            " --connection udpin:127.0.0.1:{port} --duration {duration}")


@dataclass
class RunConfig:
    """One bench run: one controller process, one rate, one background level."""

    rate: int
    background: int
    duration: float
    controller_cmd: str
    warmup_timeout: float = 20.0
    grace: float = 0.5
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    log_dir: Path | None = None


@dataclass
class Vehicle:
    """The bench's PX4: point mass in NED, Hold or OFFBOARD."""

    p: list[float] = field(default_factory=lambda: [0.0, 0.0, -10.0])
    v: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    a: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    mode: int = PX4_HOLD
    seq: int = 0

    def advance(self, dt: float, wind: tuple[float, float, float]) -> None:
        if self.mode != PX4_OFFBOARD:
            self.v = [0.0, 0.0, 0.0]
            return
        for i in range(3):
            self.v[i] += (self.a[i] + wind[i]) * dt
            self.p[i] += self.v[i] * dt

    def frame(self, cls: Any, payload: bytes) -> bytes:
        out = mf.frame_v2(cls.id, cls.crc_extra, payload, self.seq, 1, 1)
        self.seq += 1
        return out

    def heartbeat(self) -> bytes:
        return self.frame(_HB, _HB.unpacker.pack(self.mode, 2, 12, 129, 4, 3))

    def estimate(self, time_boot_ms: int) -> bytes:
        return self.frame(_LPN, _LPN.unpacker.pack(time_boot_ms, *self.p, *self.v))

    def ack(self, command: int, result: int, target: tuple[int, int]) -> bytes:
        return self.frame(_ACK, _ACK.unpacker.pack(command, result, 0, 0, *target))


def background_pool(size: int = 1024) -> list[bytes]:
    """Pre-encoded unrelated traffic: another vehicle (sysid 2) and a ground station (255)."""
    pool = []
    for i in range(size):
        kind = i % 5
        seq = i & 0xFF
        if kind == 0:
            pool.append(mf.encode("ATTITUDE", {"time_boot_ms": i, "roll": 0.01 * (i % 7),
                                               "pitch": -0.02, "yaw": 1.0}, seq, 2, 1))
        elif kind == 1:
            pool.append(mf.encode("SYS_STATUS", {"load": 500, "voltage_battery": 12000,
                                                 "battery_remaining": 80}, seq, 2, 1))
        elif kind == 2:
            pool.append(mf.encode("GLOBAL_POSITION_INT", {
                "time_boot_ms": i, "lat": 473977420, "lon": 85455940, "alt": 488000,
                "relative_alt": 10000}, seq, 2, 1))
        elif kind == 3:
            pool.append(mf.encode("LOCAL_POSITION_NED", {
                "time_boot_ms": FOREIGN_MS0 + i, "x": 3.0, "y": -1.0, "z": -5.0}, seq, 2, 1))
        else:
            pool.append(mf.encode("HEARTBEAT", {"type": 6, "autopilot": 8, "base_mode": 0,
                                                "custom_mode": 0, "system_status": 4,
                                                "mavlink_version": 3}, seq, 255, 190))
    return pool


def kernel_arrival(anc: list[tuple[int, int, bytes]]) -> int:
    """The SCM_TIMESTAMPNS arrival time of a datagram (CLOCK_REALTIME ns), 0 if absent."""
    for level, kind, cdata in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(cdata)
            return sec * 1_000_000_000 + nsec
    return 0


def px4_mode_of(param1: float, param2: float, param3: float) -> int | None:
    """The custom_mode a DO_SET_MODE asks for, if the bench's vehicle flies it (OFFBOARD,
    Hold, or Land, flown as Hold); None otherwise (non-finite values included)."""
    if not all(math.isfinite(x) for x in (param1, param2, param3)) or not int(param1) & 1:
        return None
    main, sub = int(param2), int(param3)
    if main == 6:
        return PX4_OFFBOARD
    if main == 4 and sub in (3, 6):
        return PX4_HOLD if sub == 3 else PX4_LAND
    return None


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def proc_sched_ns(pid: int) -> int | None:
    """CPU time of every live thread of a process, ns (the first field of
    ``/proc/<pid>/task/<tid>/schedstat``); None when the kernel does not provide it or the
    process is gone. Nanosecond resolution, where ``/proc/<pid>/stat`` counts 10 ms ticks,
    so that short windows still give a usable CPU time per step."""
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    total = 0
    for tid in tids:
        try:
            total += int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue  # a thread that ended meanwhile
    return total or None


def proc_rss_kb(pid: int) -> int | None:
    """Resident set size of a process (``VmRSS`` of ``/proc/<pid>/status``), KiB."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def proc_cpu_ticks(pid: int) -> tuple[int, int] | None:
    """(utime, stime) of a process (all its threads), clock ticks; None once it is gone."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = raw[raw.rindex(")") + 2:].split()
    return int(rest[11]), int(rest[12])  # fields 14 and 15 of proc(5)


def percentiles(values: list[int]) -> dict[str, float | None]:
    """Nearest-rank percentiles of latencies in ns, reported in microseconds."""
    if not values:
        return {"n": 0, "p50": None, "p90": None, "p99": None, "max": None, "mean": None}
    s = sorted(values)

    def rank(q: float) -> float:
        return round(s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))] / 1000.0, 1)

    return {"n": len(s), "p50": rank(0.50), "p90": rank(0.90), "p99": rank(0.99),
            "max": round(s[-1] / 1000.0, 1), "mean": round(sum(s) / len(s) / 1000.0, 1)}


def max_send_gap(send_ns: Any, a: int, b: int) -> int:
    """Longest silence of the bench's own estimate stream over slots ``[a, b)``, ns: the
    bench's scheduling, not the controller's. A silence longer than a controller's stale
    timeout (fxtrack: 0.2 s) makes a correct controller fail safe."""
    gap, last = 0, None
    for k in range(a, b):
        if send_ns[k]:
            if last is not None:
                gap = max(gap, send_ns[k] - last)
            last = send_ns[k]
    return gap


def slot_ms(slot: int, rate: int) -> int:
    return BOOT_MS0 + slot * 1000 // rate


def slot_of(ms: int, rate: int) -> int:
    """Inverse of :func:`slot_ms` (exact for rate <= 1000 Hz); -1 if ``ms`` is no slot."""
    m = ms - BOOT_MS0
    if m < 0:
        return -1
    k = -(-(m * rate) // 1000)
    return k if slot_ms(k, rate) == ms else -1


def udp_port_bound(port: int) -> bool | None:
    """Whether some socket is bound to loopback UDP ``port`` (None: cannot tell)."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        if len(fields) > 1 and int(fields[1].rpartition(":")[2], 16) == port:
            return True
    return False


def wait_bound(port: int, proc: subprocess.Popen[bytes], timeout: float) -> None:
    """Waits (bounded) until the controller has bound its port, so that the first heartbeat
    is not lost to a socket that does not exist yet."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        bound = udp_port_bound(port)
        if bound is None or bound:
            return
        time.sleep(0.01)


def start_controller(cfg: RunConfig, port: int, log: Any) -> subprocess.Popen[bytes]:
    total = math.ceil(cfg.warmup_timeout + cfg.duration + cfg.grace + 30)
    cmd = cfg.controller_cmd.replace("{port}", str(port)).replace("{duration}", str(total))
    return subprocess.Popen(shlex.split(cmd), stdin=subprocess.DEVNULL, stdout=log,
                            stderr=subprocess.STDOUT)


def stop_controller(proc: subprocess.Popen[bytes]) -> int | None:
    """Ends the controller this bench started; returns its exit code (None if it was still
    running and had to be stopped)."""
    rc = proc.poll()
    if rc is not None:
        return rc
    proc.terminate()
    try:
        proc.wait(timeout=3)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=3)
    return None


def run_one(cfg: RunConfig) -> dict[str, Any]:
    """One run: starts the controller, flies the warm-up and the window, stops it, and
    returns every figure (``ok`` and ``error`` say whether the run counts)."""
    if not 1 <= cfg.rate <= MAX_RATE:
        raise ValueError(f"rate must be 1..{MAX_RATE} Hz")
    period_ns = 1_000_000_000 // cfg.rate
    dt = 1.0 / cfg.rate
    max_slots = int((cfg.warmup_timeout + cfg.duration + 2.0) * cfg.rate) + 2
    send_ns = array("q", bytes(8 * max_slots))  # perf_counter_ns before sendto
    recv_ns = array("q", bytes(8 * max_slots))  # perf_counter_ns after recv
    send_rt = array("q", bytes(8 * max_slots))  # CLOCK_REALTIME ns before sendto
    recv_rt = array("q", bytes(8 * max_slots))  # kernel arrival stamp, CLOCK_REALTIME ns

    port = free_udp_port()
    target = ("127.0.0.1", port)
    log_dir = cfg.log_dir or Path(tempfile.mkdtemp(prefix="bench_latency_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    log_path = log_dir / f"controller_{cfg.rate}hz_bg{cfg.background}.log"
    veh_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    bg_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    kernel_stamps = True
    try:
        veh_sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        kernel_stamps = False
    for s in (veh_sock, bg_sock):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
    pool = background_pool() if cfg.background > 0 else []
    veh = Vehicle()
    start_pos = list(veh.p)

    res: dict[str, Any] = {
        "rate_hz": cfg.rate, "background_hz": cfg.background, "duration_s": cfg.duration,
        "ok": False, "error": None, "controller_log": str(log_path),
        "loadavg_start": list(os.getloadavg())}
    counts: dict[str, int] = {"duplicates": 0, "unmatched": 0, "foreign_answered": 0,
                              "misdirected": 0, "rejected_setpoints": 0, "mode_requests": 0,
                              "mode_rejected": 0, "bench_skipped_slots": 0,
                              "background_sent": 0, "background_shortfall": 0}
    by_msgid: dict[int, int] = {}
    commands: dict[int, int] = {}
    masks: dict[str, int] = {}
    statustext: list[str] = []
    ctrl_hb: dict[str, int] | None = None

    try:
        with open(log_path, "wb") as log:
            proc = start_controller(cfg, port, log)
    except (OSError, ValueError) as e:  # no such program, bad quoting
        veh_sock.close()
        bg_sock.close()
        res["error"] = f"cannot start the controller: {e}"
        return res
    t_start = time.perf_counter_ns()
    wait_bound(port, proc, cfg.warmup_timeout)
    t0 = time.perf_counter_ns()
    deadline = t0 + int((cfg.warmup_timeout + cfg.duration + cfg.grace + 5) * 1e9)
    next_slot_ns = t0
    next_hb_ns = t0
    next_poll_ns = t0
    slot = 0
    first_sp_ns: int | None = None
    bg_start: int | None = None
    w0 = w1 = -1  # window slots [w0, w1)
    window_end_ns: int | None = None
    offboard_ns: int | None = None
    cpu0 = cpu1 = None
    sched0 = sched1 = None
    rss0 = rss1 = None
    bench0 = bench1 = 0.0
    wall0 = wall1 = 0
    last_sp_in_window: int | None = None
    max_gap = 0
    max_dev = 0.0
    died: int | None = None
    exited_after_window: int | None = None

    def handle_datagram(data: bytes, now: int, arrived_rt: int) -> None:
        nonlocal first_sp_ns, ctrl_hb, offboard_ns, last_sp_in_window, max_gap, w0, bg_start
        for msgid, sysid, compid, payload in mf.iter_frames(data):
            by_msgid[msgid] = by_msgid.get(msgid, 0) + 1
            if msgid == 84:
                (tb,) = mf.field(payload, _SP_TIME, 0)
                k = slot_of(tb, cfg.rate)
                if 0 <= k < slot and send_ns[k]:
                    if recv_ns[k]:
                        counts["duplicates"] += 1
                    else:
                        recv_ns[k] = now
                        recv_rt[k] = arrived_rt
                        if w0 <= k < w1:
                            if last_sp_in_window is not None:
                                max_gap = max(max_gap, now - last_sp_in_window)
                            last_sp_in_window = now
                elif tb >= FOREIGN_MS0:
                    counts["foreign_answered"] += 1
                else:
                    counts["unmatched"] += 1
                if first_sp_ns is None:
                    first_sp_ns = now
                    if pool:
                        bg_start = now
                mask, _ts, _tc, frame = mf.field(payload, _SP_MASK, 48)
                key = f"0x{mask:04X}/frame{frame}"
                masks[key] = masks.get(key, 0) + 1
                acc = mf.field(payload, _SP_ACC, 28)
                if frame == 1 and not mask & ACCEL_BITS and all(math.isfinite(x) for x in acc):
                    if veh.mode == PX4_OFFBOARD:
                        veh.a = list(acc)
                else:
                    counts["rejected_setpoints"] += 1
            elif msgid == 76:
                p = mf.field(payload, _CMD, 0)
                command = p[7]
                commands[command] = commands.get(command, 0) + 1
                new_mode = None
                if command == 176:
                    counts["mode_requests"] += 1
                    new_mode = px4_mode_of(p[0], p[1], p[2])
                    if new_mode is None:
                        result = 2  # DENIED: not a mode this vehicle flies
                    elif new_mode == PX4_OFFBOARD:
                        streamed = first_sp_ns is not None and now - first_sp_ns >= 1_000_000_000
                        result = 0 if streamed else 1  # TEMPORARILY_REJECTED without a stream
                    else:
                        result = 0
                    if result:
                        counts["mode_rejected"] += 1
                elif command == 400 and p[0] == 1.0:
                    result = 0  # already armed
                elif command == 511:
                    result = 0  # acknowledged; the bench keeps its own --rate
                else:
                    result = 3  # UNSUPPORTED
                veh_sock.sendto(veh.ack(command, result, (sysid, compid)), target)
                if result == 0 and new_mode is not None and new_mode != veh.mode:
                    veh.mode = new_mode
                    if new_mode == PX4_OFFBOARD and offboard_ns is None:
                        offboard_ns = now
                    veh_sock.sendto(veh.heartbeat(), target)
            elif msgid == 0 and ctrl_hb is None:
                custom, typ, autopilot, base, status, _v = mf.field(payload, _HB_IN, 0)
                ctrl_hb = {"type": typ, "autopilot": autopilot, "compid": compid,
                           "base_mode": base, "system_status": status}
            elif msgid == 253 and len(statustext) < 50:
                statustext.append(payload[1:51].split(b"\0")[0].decode("utf-8", "replace"))

    try:
        while True:
            now = time.perf_counter_ns()
            if now >= deadline:
                res["error"] = "bench deadline reached"
                break
            if window_end_ns is not None and now >= window_end_ns + int(cfg.grace * 1e9):
                break
            if now >= next_poll_ns:
                next_poll_ns = now + 100_000_000
                rc = proc.poll()
                if rc is not None and window_end_ns is not None:
                    # The window is over and the bench has stopped streaming: a controller
                    # that now fails safe on stale estimates and exits (fxtrack commands
                    # Hold and exits 1) has done its job; it did not die. Its last setpoints
                    # are still read until the grace period ends.
                    exited_after_window = rc
                elif rc is not None:
                    died = rc
                    res["error"] = f"controller exited with code {rc}"
                    break
                if offboard_ns is None and now - t_start > cfg.warmup_timeout * 1e9:
                    res["error"] = (f"no OFFBOARD within {cfg.warmup_timeout} s "
                                    f"({'no setpoint' if first_sp_ns is None else 'setpoints'}"
                                    " received)")
                    break
            if window_end_ns is None and now >= next_hb_ns:
                veh_sock.sendto(veh.heartbeat(), target)
                next_hb_ns += 1_000_000_000
            if window_end_ns is None and now >= next_slot_ns:
                # A late wake-up sends the missed estimates back to back (each stamped when
                # it really leaves); only when the bench fell far behind does it skip slots,
                # so that it never bursts a backlog into the controller.
                late = (now - next_slot_ns) // period_ns
                if late * period_ns > max(2 * period_ns, SKIP_AFTER_NS):
                    counts["bench_skipped_slots"] += late
                    slot += late
                    next_slot_ns += late * period_ns
                if slot >= max_slots:
                    res["error"] = "slot table full"
                    break
                if offboard_ns is not None and w0 < 0:
                    w0, w1 = slot, slot + round(cfg.duration * cfg.rate)
                    cpu0 = proc_cpu_ticks(proc.pid)
                    sched0 = proc_sched_ns(proc.pid)
                    rss0 = proc_rss_kb(proc.pid)
                    r = resource.getrusage(resource.RUSAGE_SELF)
                    bench0, wall0 = r.ru_utime + r.ru_stime, now
                if 0 <= w1 <= slot:
                    window_end_ns = now
                    # The controller's CPU is read here, with the wall clock, so that the
                    # grace period (and a controller's shutdown) is not counted.
                    cpu1 = proc_cpu_ticks(proc.pid)
                    sched1 = proc_sched_ns(proc.pid)
                    rss1 = proc_rss_kb(proc.pid)
                    r = resource.getrusage(resource.RUSAGE_SELF)
                    bench1, wall1 = r.ru_utime + r.ru_stime, now
                else:
                    veh.advance(dt, cfg.wind)
                    if w0 >= 0:
                        max_dev = max(max_dev, math.dist(veh.p, start_pos))
                    data = veh.estimate(slot_ms(slot, cfg.rate))
                    t_send = time.perf_counter_ns()
                    rt_send = time.time_ns()
                    veh_sock.sendto(data, target)
                    send_ns[slot] = t_send
                    send_rt[slot] = rt_send
                    slot += 1
                    next_slot_ns += period_ns
            if bg_start is not None and window_end_ns is None:
                due = (now - bg_start) * cfg.background // 1_000_000_000 - counts["background_sent"]
                if due > 4 * cfg.background // 1000 + 10:  # fell behind: do not burst
                    counts["background_shortfall"] += due
                    counts["background_sent"] += due
                    due = 0
                for _ in range(due):
                    bg_sock.sendto(pool[counts["background_sent"] % len(pool)], target)
                    counts["background_sent"] += 1
            # Sleep until the next due event, waking at once for an arriving datagram.
            wake = next_poll_ns
            if window_end_ns is None:
                wake = min(wake, next_slot_ns, next_hb_ns)
                if bg_start is not None:
                    wake = min(wake, now + BATCH_NS)
            else:
                wake = min(wake, window_end_ns + int(cfg.grace * 1e9))
            timeout = max(0.0, (wake - time.perf_counter_ns()) / 1e9)
            readable, _, _ = select.select([veh_sock, bg_sock], [], [], timeout)
            for s in readable:
                while True:
                    try:
                        data, anc, _flags, _addr = s.recvmsg(65535, ANC_SPACE)
                    except BlockingIOError:
                        break
                    t_recv = time.perf_counter_ns()
                    if s is veh_sock:
                        handle_datagram(data, t_recv, kernel_arrival(anc))
                    else:
                        counts["misdirected"] += sum(
                            1 for f in mf.iter_frames(data) if f[0] == 84)
    finally:
        rc = stop_controller(proc)
        veh_sock.close()
        bg_sock.close()
    if died is None and rc is not None and window_end_ns is None:
        died = rc

    res.update(counts)
    res["loadavg_end"] = list(os.getloadavg())
    res["controller_rc"] = died if died is not None else rc
    res["controller_exit_after_window"] = exited_after_window
    res["rss_kb_start"], res["rss_kb_end"] = rss0, rss1
    res["bound_after_s"] = round((t0 - t_start) / 1e9, 3)
    res["offboard_after_s"] = (round((offboard_ns - t0) / 1e9, 3)
                               if offboard_ns is not None else None)
    res["received_by_msgid"] = {str(k): v for k, v in sorted(by_msgid.items())}
    res["setpoint_masks"] = masks
    res["commands"] = {str(k): v for k, v in sorted(commands.items())}
    res["final_mode"] = f"0x{veh.mode:08X}"
    res["statustext"] = statustext
    res["controller_heartbeat"] = ctrl_hb
    res["estimates_sent_total"] = sum(1 for k in range(slot) if send_ns[k])
    res["setpoints_total"] = by_msgid.get(84, 0)
    if w0 >= 0:
        end = min(w1, slot)
        # Primary figure: kernel arrival of the setpoint minus the estimate's send, so the
        # bench's own wake-up after select does not count; the user-space figure (after
        # recv, perf_counter) is kept beside it. Without kernel stamps both are user-space.
        use_kernel = kernel_stamps and all(recv_rt[k] for k in range(w0, end) if recv_ns[k])

        def latency(k: int) -> int:
            return recv_rt[k] - send_rt[k] if use_kernel else recv_ns[k] - send_ns[k]

        lat = [latency(k) for k in range(w0, end) if send_ns[k] and recv_ns[k]]
        lat_user = [recv_ns[k] - send_ns[k] for k in range(w0, end) if send_ns[k] and recv_ns[k]]
        sent = sum(1 for k in range(w0, end) if send_ns[k])
        span = int(min(10.0, cfg.duration / 2) * cfg.rate)

        def part(a: int, b: int) -> dict[str, float | None]:
            return percentiles([latency(k) for k in range(a, b) if send_ns[k] and recv_ns[k]])

        first, last = part(w0, w0 + span), part(end - span, end)
        res.update({
            "estimates": sent, "setpoints": len(lat), "lost": sent - len(lat),
            "latency_source": "kernel_rx_timestamp" if use_kernel else "user_space",
            "latency_us": percentiles(lat), "latency_user_us": percentiles(lat_user),
            "first_10s_us": first, "last_10s_us": last,
            "growth_p50_us": (round(last["p50"] - first["p50"], 1)
                              if first["p50"] is not None and last["p50"] is not None
                              else None),
            "send_lateness_us": percentiles([send_ns[k] - (t0 + k * period_ns)
                                             for k in range(w0, end) if send_ns[k]]),
            "max_gap_ms": round(max_gap / 1e6, 3),
            "max_send_gap_ms": round(max_send_gap(send_ns, w0, slot) / 1e6, 3),
            "hover_max_dev_m": round(max_dev, 4),
            "hover_final_dev_m": round(math.dist(veh.p, start_pos), 4)})
        window_s = (wall1 - wall0) / 1e9 if wall1 else None
        if cpu0 is not None and cpu1 is not None and lat and window_s:
            tick = os.sysconf("SC_CLK_TCK")
            user_s, sys_s = (cpu1[0] - cpu0[0]) / tick, (cpu1[1] - cpu0[1]) / tick
            cpu_s = user_s + sys_s
            res["cpu"] = {
                "controller_s": round(cpu_s, 3), "user_s": round(user_s, 3),
                "system_s": round(sys_s, 3), "tick_s": round(1.0 / tick, 4),
                "per_step_us": round(cpu_s / len(lat) * 1e6, 1),
                "core_percent": round(100.0 * cpu_s / window_s, 1),
                "bench_core_percent": round(100.0 * (bench1 - bench0) / window_s, 1)}
            if sched0 is not None and sched1 is not None:
                sched_s = (sched1 - sched0) / 1e9
                res["cpu"].update({
                    "sched_s": round(sched_s, 6),
                    "sched_per_step_us": round(sched_s / len(lat) * 1e6, 2),
                    "sched_core_percent": round(100.0 * sched_s / window_s, 2)})
        if cfg.background and window_s:
            res["background_achieved_hz"] = round(
                (counts["background_sent"] - counts["background_shortfall"])
                / ((wall1 - (bg_start or wall0)) / 1e9), 1)
        if res["error"] is None:
            if not lat:
                res["error"] = "no setpoint in the measured window"
            elif died is not None:
                res["error"] = f"controller exited with code {died}"
            else:
                res["ok"] = True
    elif res["error"] is None:
        res["error"] = "the measured window never started"
    return res


def fmt(v: Any) -> str:
    return "-" if v is None else (f"{v:g}" if isinstance(v, float) else str(v))


def table(runs: list[dict[str, Any]]) -> str:
    head = ("| rate Hz | bg msg/s | estimates | lost | p50 us | p99 us | max us "
            "| first 10 s p50/p99 | last 10 s p50/p99 | max gap ms | CPU us/step "
            "| ctrl core % | bench core % | ok |")
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]
    for r in runs:
        lat = r.get("latency_us") or {}
        f, la = r.get("first_10s_us") or {}, r.get("last_10s_us") or {}
        cpu = r.get("cpu") or {}
        lines.append("| " + " | ".join([
            fmt(r["rate_hz"]), fmt(r["background_hz"]), fmt(r.get("estimates")),
            fmt(r.get("lost")), fmt(lat.get("p50")), fmt(lat.get("p99")), fmt(lat.get("max")),
            f"{fmt(f.get('p50'))} / {fmt(f.get('p99'))}",
            f"{fmt(la.get('p50'))} / {fmt(la.get('p99'))}", fmt(r.get("max_gap_ms")),
            fmt(cpu.get("per_step_us")), fmt(cpu.get("core_percent")),
            fmt(cpu.get("bench_core_percent")),
            "yes" if r["ok"] else f"no: {r['error']}"]) + " |")
    return "\n".join(lines)


def int_list(s: str) -> list[int]:
    try:
        out = [int(x) for x in s.split(",") if x.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e
    if not out or any(x < 0 for x in out):
        raise argparse.ArgumentTypeError("a comma list of non-negative integers")
    return out


def vec3(s: str) -> tuple[float, float, float]:
    parts = [float(x) for x in s.split(",")]
    if len(parts) != 3 or not all(math.isfinite(x) for x in parts):
        raise argparse.ArgumentTypeError("N,E,D")
    return parts[0], parts[1], parts[2]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller-cmd", default=None,
                   help="controller command line with {port} (and optionally {duration}); "
                        "default: the numpy baseline of this directory")
    p.add_argument("--rate", type=int_list, default=[50, 250, 1000],
                   help="estimate rates, Hz, comma list (1..1000)")
    p.add_argument("--background", type=int_list, default=[0, 10000],
                   help="background frames per second, comma list")
    p.add_argument("--duration", type=float, default=60.0, help="measured window per run, s")
    p.add_argument("--warmup-timeout", type=float, default=20.0,
                   help="time allowed from start to OFFBOARD, s")
    p.add_argument("--grace", type=float, default=0.5,
                   help="wait for late setpoints after the window, s")
    p.add_argument("--wind", type=vec3, default=(0.0, 0.0, 0.0),
                   help="constant disturbance acceleration on the point mass, N,E,D m/s^2")
    p.add_argument("--json", type=Path, default=None, help="write all figures here")
    p.add_argument("--log-dir", type=Path, default=None,
                   help="controller output logs (default: a temporary directory)")
    ns = p.parse_args(argv)
    if any(not 1 <= r <= MAX_RATE for r in ns.rate):
        p.error(f"--rate must be within 1..{MAX_RATE} Hz")
    if not (0 < ns.duration <= 3600 and 0 < ns.warmup_timeout <= 600 and 0 <= ns.grace <= 10):
        p.error("--duration (0, 3600], --warmup-timeout (0, 600], --grace [0, 10]")
    cmd = ns.controller_cmd or default_controller_cmd()
    if "{port}" not in cmd:
        p.error("--controller-cmd must contain {port}")

    runs = []
    for rate in ns.rate:
        for bg in ns.background:
            cfg = RunConfig(rate=rate, background=bg, duration=ns.duration,
                            controller_cmd=cmd, warmup_timeout=ns.warmup_timeout,
                            grace=ns.grace, wind=ns.wind, log_dir=ns.log_dir)
            r = run_one(cfg)
            runs.append(r)
            print(f"# {rate} Hz, background {bg}/s: "
                  f"{'ok' if r['ok'] else 'FAILED: ' + str(r['error'])}", file=sys.stderr,
                  flush=True)
    out = {"bench": "latency", "controller_cmd": cmd, "runs": runs,
           "host": {"cpus": os.cpu_count(), "loadavg_end": list(os.getloadavg()),
                    "clk_tck": os.sysconf("SC_CLK_TCK")}}
    print(table(runs))
    if ns.json:
        ns.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0 if all(r["ok"] for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())

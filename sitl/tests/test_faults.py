"""Fault injection the flight tests rely on: pilot takeover, estimate blackout and NaN, injected
OFFBOARD rejections, autopilot restart, crash detection, link drop/latency/jitter, signing."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any, Callable

import pytest

from conftest import Flight
from mavclient import Client, Script

OFFBOARD, HOLD, POSCTL = 0x00060000, 0x03040000, 0x00030000
Fly = Callable[..., Flight]


def vehicle_heartbeats(f: Flight) -> list[Any]:
    return [m for m in f.msgs("HEARTBEAT") if m.get_srcComponent() == 1]


@pytest.mark.parametrize("autopilot,start_mode,after", [
    ("px4", "OFFBOARD", "POSCTL"), ("ardupilot", "GUIDED", "LOITER")])
def test_takeover_switches_to_pilot_mode(fly: Fly, autopilot: str, start_mode: str,
                                         after: str) -> None:
    mode = (lambda c: c.set_mode_px4(6)) if autopilot == "px4" else \
        (lambda c: c.set_mode_ardupilot(4))
    f = fly(["--autopilot", autopilot, "--takeover-at", "2.0", "--duration", "3"],
            Script([(1.2, mode)]))
    modes = [(e["to"], e["reason"], e["t"]) for e in f.of("mode")]
    assert modes == [(start_mode, "command", 1.2), (after, "takeover", 2.0)]
    assert f.truth[-1]["mode"] == after and f.truth[-1]["offboard"] == 0


def test_blackout_publishes_no_estimates(fly: Fly) -> None:
    f = fly(["--blackout", "1.0:1.5", "--duration", "2.5", "--speed", "5"], Script())
    stamps = [m.time_boot_ms for m in f.msgs("LOCAL_POSITION_NED")]
    assert not [t for t in stamps if 1000 <= t < 1500]
    assert 980 in stamps and 1500 in stamps and stamps[-1] == 2500
    # Everything else continues: heartbeats and attitude inside the window.
    assert [m for m in f.msgs("ATTITUDE") if 1000 <= m.time_boot_ms < 1500]
    assert len(vehicle_heartbeats(f)) == 3
    assert f.summary["lockstep_misses"] == 0


def test_hold_withholds_estimates_until_its_file_exists(fly: Fly, tmp_path: Path) -> None:
    release = tmp_path / "release"
    # The file appears after 1.5 s of wall time (about 7 sim s at 5x, less the stub's start):
    # the client's script cannot do it, as it acts on estimates.
    timer = threading.Timer(1.5, release.touch)
    timer.start()
    try:
        f = fly(["--hold-estimates-until", str(release), "--duration", "2", "--speed", "5"],
                Script())
    finally:
        timer.cancel()
    stamps = [m.time_boot_ms for m in f.msgs("LOCAL_POSITION_NED")]
    (ev,) = f.of("hold_released")
    first = stamps[0]
    # Nothing until the file appeared, then every period.
    assert ev["t"] > 0 and first == round(ev["t"] * 1000)
    assert stamps == list(range(first, stamps[-1] + 1, 20))
    # The held time is added to the duration: 2 s of estimates after the release.
    assert stamps[-1] == first + 2000
    assert ev["held_s"] == pytest.approx(first / 1000, abs=1e-6)
    assert len(vehicle_heartbeats(f)) >= 2 and f.summary["lockstep_misses"] == 0


def test_nan_estimate_once(fly: Fly) -> None:
    f = fly(["--nan-estimate-at", "1.0", "--duration", "2"], Script())
    lpn = f.msgs("LOCAL_POSITION_NED")
    bad = [m for m in lpn if math.isnan(m.x)]
    assert len(bad) == 1 and bad[0].time_boot_ms == 1000
    assert math.isnan(bad[0].vx) and math.isfinite(bad[0].y) and math.isfinite(bad[0].vz)
    assert len(f.of("nan_estimate")) == 1


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_reject_offboard_first_n_requests(fly: Fly, autopilot: str) -> None:
    def req(c: Client) -> None:
        c.set_mode_px4(6) if autopilot == "px4" else c.set_mode_ardupilot(4)

    f = fly(["--autopilot", autopilot, "--reject-offboard", "2", "--duration", "2"],
            Script([(1.2, req), (1.4, req), (1.6, req)]))
    assert [m.result for m in f.msgs("COMMAND_ACK")] == [1, 1, 0]
    assert sum("injected" in m.text for m in f.msgs("STATUSTEXT")) == 2
    assert [e["t"] for e in f.of("mode")] == [1.6]


def test_restart_silence_and_time_reset(fly: Fly) -> None:
    f = fly(["--restart-at", "2.0", "--duration", "5", "--speed", "5"],
            Script([(1.2, lambda c: c.set_mode_px4(6))]))
    hb = vehicle_heartbeats(f)
    lpn = f.msgs("LOCAL_POSITION_NED")
    stamps = [m.time_boot_ms for m in lpn]
    i = stamps.index(0, 1)  # the second time_boot_ms == 0: after the reboot
    assert stamps[i - 1] == 1980 and stamps[-1] == 1000  # sim 5.0 s = 1.0 s after the reboot
    # Silence: between the last estimate before and the first after, only the boot heartbeat.
    seen = f.seen
    a, b = seen.index(lpn[i - 1]), seen.index(lpn[i])
    between = seen[a + 1:b]
    assert [m.get_type() for m in between] == ["ATTITUDE", "HEARTBEAT"]
    assert between[0].time_boot_ms == 1980  # sent with the last estimate before the reboot
    # Heartbeats: t = 0, 1, the OFFBOARD switch at 1.2, then 4.0 and 5.0 after the reboot.
    assert len(hb) == 5
    assert hb[-1].custom_mode == HOLD  # back to the start mode
    restarts = f.of("restart")
    assert [(e["phase"], e["t"]) for e in restarts] == [("down", 2.0), ("up", 4.0)]
    modes = [(e["to"], e["reason"]) for e in f.of("mode")]
    assert modes == [("OFFBOARD", "command"), ("HOLD", "restart")]
    # The vehicle itself kept flying where it was.
    assert f.truth[-1]["z"] == pytest.approx(-10.0, abs=0.05)


def test_crash_exit_code(fly: Fly) -> None:
    f = fly(["--start", "airborne:0,0,-5", "--duration", "10"],
            Script([(1.2, lambda c: c.set_mode_px4(6))],
                   setpoint=lambda t, c: c.accel((0.0, 0.0, 9.0 if t >= 1.2 else 0.0))))
    assert f.rc == 3
    assert f.summary["crash"] is True and f.summary["crash_speed"] > 3.0
    assert f.summary["exit_code"] == 3
    assert f.of("crash")[0]["mode"] == "OFFBOARD"


def test_landing_is_not_a_crash(fly: Fly) -> None:
    f = fly(["--start", "airborne:0,0,-2", "--duration", "5"],
            Script([(0.1, lambda c: c.command(21))]))
    assert f.rc == 0 and f.summary["crash"] is False
    td = f.of("touchdown")
    assert len(td) == 1 and td[0]["speed"] < 1.0
    assert [e["reason"] for e in f.of("disarm")] == ["landed"]
    assert f.truth[-1]["armed"] == 0 and f.truth[-1]["mode"] == "LAND"


# -- link faults -----------------------------------------------------------------------------


def test_drop_both_directions(fly: Fly) -> None:
    f = fly(["--drop", "0.2", "--duration", "3", "--speed", "20", "--seed", "7"], Script())
    s = f.summary
    assert s["dropped_out"] > 0 and s["dropped_in"] > 0
    sent_lpn = 151
    got = len(f.msgs("LOCAL_POSITION_NED"))
    assert 0.6 * sent_lpn < got < 0.95 * sent_lpn
    # Every answer that got through was accepted; the lost ones did not stall the lockstep.
    assert s["setpoints_accepted"] < got and s["lockstep_misses"] == 0


def test_latency_round_trip_in_simulated_time(fly: Fly) -> None:
    """The companion answers each estimate with a_x = t_estimate / 100: with 100 ms each way
    the command applied at t is the answer to the estimate of t - 0.2 s."""
    f = fly(["--latency-ms", "100", "--duration", "2"],
            Script(setpoint=lambda t, c: c.accel((t / 100.0, 0.0, 0.0))))
    rows = [r for r in f.truth if r["t"] >= 0.4]
    assert rows
    for r in rows:
        assert r["acmd_x"] == pytest.approx((r["t"] - 0.2) / 100.0, abs=1e-6)


def test_jitter_keeps_order(fly: Fly) -> None:
    f = fly(["--latency-ms", "10", "--jitter-ms", "60", "--duration", "2", "--speed", "5"],
            Script())
    stamps = [m.time_boot_ms for m in f.msgs("LOCAL_POSITION_NED")]
    assert len(stamps) == 101 and stamps == sorted(stamps)


# -- signing ---------------------------------------------------------------------------------


def _key(tmp_path: Path) -> tuple[Path, bytes]:
    key = bytes(range(32))
    p = tmp_path / "key.bin"
    p.write_bytes(key)
    return p, key


def test_signing_accepts_signed_rejects_unsigned(fly: Fly, tmp_path: Path) -> None:
    path, key = _key(tmp_path)
    signed = Client(signing_key=key)
    try:
        f = fly(["--signing-key", str(path), "--duration", "1"], Script(), client=signed)
        assert f.summary["setpoints_accepted"] == 50 and f.summary["bad_signatures"] == 0
        assert all(m._signed for m in f.msgs("LOCAL_POSITION_NED"))
    finally:
        signed.close()
    f2 = fly(["--signing-key", str(path), "--duration", "1"], Script())
    assert f2.summary["setpoints_accepted"] == 0
    assert f2.summary["bad_signatures"] >= 50


def test_allow_unsigned(fly: Fly, tmp_path: Path) -> None:
    path, _ = _key(tmp_path)
    f = fly(["--signing-key", str(path), "--allow-unsigned", "--duration", "1"], Script())
    assert f.summary["setpoints_accepted"] == 50 and f.summary["bad_signatures"] == 0


# -- malformed input -------------------------------------------------------------------------


def test_malformed_input_is_counted_never_fatal(fly: Fly) -> None:
    def garbage(c: Client) -> None:
        addr = next(iter(c.conn.clients))
        c.conn.port.sendto(b"\x00garbage\xfd\x09\x00", addr)              # not MAVLink
        frame = bytearray(c.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                          .pack(c.mav))
        frame[-1] ^= 0xFF                                                    # bad CRC
        c.conn.port.sendto(bytes(frame), addr)
        c.conn.port.sendto(bytes(frame[:7]), addr)                           # truncated
        c.command(176, math.nan, math.nan, math.nan)                         # NaN mode request
        c.command(511, math.inf, 1e30)                                       # absurd interval

    f = fly(["--duration", "1"], Script([(0.5, garbage)]))
    assert f.rc == 0 and f.summary["sim_time"] == 1.0
    assert f.summary["bad_frames"] >= 2
    assert [(m.command, m.result) for m in f.msgs("COMMAND_ACK")] == [(176, 2), (511, 3)]
    assert f.summary["final"]["armed"] is True and f.summary["final"]["mode"] == "HOLD"
    assert f.summary["malformed"] == 0  # the guards answered, nothing fell through

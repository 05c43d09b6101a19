"""What MAVSDK, MAVProxy and QGroundControl check, done with pymavlink in lockstep.

Runs without the interop venv (test_mavsdk.py runs MAVSDK itself, free running). Here the
companion answers every estimate at once, so these also show that the status streams are
scheduled on simulated time: their stamps are exact multiples of their intervals even though
a simulated second takes a few milliseconds of wall time.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import pytest

from conftest import Flight
from mavclient import Script, mavlink

Fly = Callable[..., Flight]
HOME = (47.397742, 8.545594, 488.0)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
           | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
ON_GROUND, IN_AIR, TAKEOFF, LANDING = 1, 2, 3, 4


def stamped(f: Flight, mtype: str) -> list[tuple[int, Any]]:
    """(time_boot_ms of the step that published it, message): the status streams go out right
    after that step's LOCAL_POSITION_NED."""
    out, t = [], -1
    for m in f.seen:
        if m.get_type() == "LOCAL_POSITION_NED":
            t = m.time_boot_ms
        elif m.get_type() == mtype and m.get_srcComponent() == 1:
            out.append((t, m))
    return out


def acks(f: Flight, command: int) -> list[int]:
    return [m.result for m in f.msgs("COMMAND_ACK") if m.command == command]


def dedup(xs: list[int]) -> list[int]:
    return [x for i, x in enumerate(xs) if i == 0 or xs[i - 1] != x]


def test_px4_connect_health_intervals_takeoff_land(fly: Fly) -> None:
    acts = [
        (0.1, lambda c: c.command(512, 242)),                 # HOME_POSITION
        (0.1, lambda c: c.command(512, 148)),                 # AUTOPILOT_VERSION
        (0.1, lambda c: c.command(512, 74)),                  # VFR_HUD: not published
        (0.1, lambda c: c.command(511, 245, 200_000)),        # EXTENDED_SYS_STATE 5 Hz
        (0.1, lambda c: c.command(511, 1, 500_000)),          # SYS_STATUS 2 Hz
        (0.1, lambda c: c.command(511, 147, -1)),             # BATTERY_STATUS off
        (0.1, lambda c: c.command(511, 0, 100_000)),          # HEARTBEAT: fixed
        (0.1, lambda c: c.command(511, 33, 0)),               # GLOBAL_POSITION_INT default
        (0.2, lambda c: c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)),
        (0.3, lambda c: c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 4.0, 9)),
        (0.5, lambda c: c.arm()),
        (0.6, lambda c: c.command(22)),                       # NAV_TAKEOFF (MAVSDK: NaNs)
        (7.0, lambda c: c.command(21)),                       # NAV_LAND
    ]
    f = fly(["--start", "landed:0,0", "--duration", "16"], Script(acts), timeout=60)
    assert f.rc == 0
    assert acks(f, 512) == [0, 0, 3]
    assert acks(f, 511) == [0, 0, 0, 2, 0]
    # Home (requested, and streamed at 0.5 Hz) at --home's default, on the ground.
    homes = stamped(f, "HOME_POSITION")
    assert [t for t, _ in homes][:3] == [0, 100, 2000]       # stream at 0, request at 0.1 s
    for _, h in homes:
        assert (h.latitude, h.longitude, h.altitude) == (473977420, 85455940, 488000)
        assert (h.x, h.y, h.z) == (0.0, 0.0, 0.0)
    av = f.msgs("AUTOPILOT_VERSION")
    assert len(av) == 1 and av[0].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    # MIS_TAKEOFF_ALT read (default 2.5) and set.
    pv = [(m.param_id, m.param_value) for m in f.msgs("PARAM_VALUE")]
    assert pv == [("MIS_TAKEOFF_ALT", 2.5), ("MIS_TAKEOFF_ALT", 4.0)]
    # SYS_STATUS: 1 Hz until 0.1 s, then 2 Hz on simulated time (a new interval takes effect
    # at the next step, 0.12 s, then on the grid of the request time); all sensors healthy and
    # PREARM_CHECK healthy (MAVSDK's health_all_ok), battery summary filled.
    ss = stamped(f, "SYS_STATUS")
    ts = [t for t, _ in ss]
    assert ts[:3] == [0, 120, 600] and all(b - a == 500 for a, b in zip(ts[2:], ts[3:]))
    for _, m in ss:
        assert m.onboard_control_sensors_present & SENSORS == SENSORS
        assert m.onboard_control_sensors_enabled & SENSORS == SENSORS
        assert m.onboard_control_sensors_health & SENSORS == SENSORS
        assert m.onboard_control_sensors_present & PREARM
        assert 16000 <= m.voltage_battery <= 16800 and 95 <= m.battery_remaining <= 100
    assert ss[0][1].onboard_control_sensors_health & PREARM   # POSCTL, landed: armable
    # BATTERY_STATUS: only the one at t = 0 (then switched off).
    bs = stamped(f, "BATTERY_STATUS")
    assert [t for t, _ in bs] == [0] and bs[0][1].voltages[:5] == [4200] * 4 + [65535]
    # EXTENDED_SYS_STATE at 5 Hz of simulated time: on the ground, taking off, in the air,
    # landing, on the ground (MAVSDK in_air: TAKEOFF/IN_AIR/LANDING).
    es = stamped(f, "EXTENDED_SYS_STATE")
    ts = [t for t, _ in es]
    assert ts[:3] == [0, 120, 300] and all(b - a == 200 for a, b in zip(ts[2:], ts[3:]))
    assert dedup([m.landed_state for _, m in es]) == [ON_GROUND, TAKEOFF, IN_AIR, LANDING,
                                                      ON_GROUND]
    assert {m.vtol_state for _, m in es} == {0}
    # GLOBAL_POSITION_INT at 5 Hz (sim; interval 0 = back to the default, re-anchored at the
    # request), lat/lon of home, climbs to the 4 m set above.
    gp = stamped(f, "GLOBAL_POSITION_INT")
    stamps = [m.time_boot_ms for _, m in gp]
    assert stamps[:3] == [0, 120, 300]
    assert all(b - a == 200 for a, b in zip(stamps[2:], stamps[3:]))
    top = max(m.relative_alt for _, m in gp)
    assert 3900 <= top <= 4100
    for _, m in gp:
        assert (m.lat, m.lon) == (473977420, 85455940)
        assert m.alt == 488000 + m.relative_alt
    # GPS_RAW_INT: 3D fix, 12 satellites, 1 Hz.
    gps = stamped(f, "GPS_RAW_INT")
    assert [t for t, _ in gps][:3] == [0, 1000, 2000]
    assert {(m.fix_type, m.satellites_visible) for _, m in gps} == {(3, 12)}
    assert f.summary["final"]["armed"] is False and f.summary["final"]["on_ground"] is True


def test_ardupilot_guided_takeoff_land_and_prearm(fly: Fly) -> None:
    acts = [
        (0.1, lambda c: c.command(520, 1)),                   # old capabilities request
        (0.1, lambda c: c.command(512, 242)),
        (0.1, lambda c: c.command(511, 245, 100_000)),        # EXTENDED_SYS_STATE 10 Hz
        (0.2, lambda c: c.mav.param_request_read_send(1, 1, b"PILOT_TKOFF_ALT", -1)),
        (0.3, lambda c: c.mav.param_set_send(1, 1, b"PILOT_TKOFF_ALT", 300.0, 9)),
        (0.5, lambda c: c.set_mode_ardupilot(4)),             # GUIDED
        (0.6, lambda c: c.arm()),
        (0.7, lambda c: c.command(22, 0, 0, 0, 0, 0, 0, 3.0)),  # NAV_TAKEOFF to 3 m
        (6.0, lambda c: c.command(21)),
    ]
    f = fly(["--autopilot", "ardupilot", "--start", "landed:0,0", "--duration", "14",
             "--home=-35.363261,149.165230,584"], Script(acts), timeout=60)
    assert f.rc == 0
    assert acks(f, 520) == [0] and acks(f, 512) == [0]
    av = f.msgs("AUTOPILOT_VERSION")
    assert av and av[0].flight_sw_version >> 24 == 4                # ArduCopter 4.x
    h = stamped(f, "HOME_POSITION")[0][1]
    assert (h.latitude, h.longitude, h.altitude) == (-353632610, 1491652300, 584000)
    pv = [(m.param_id, m.param_value, m.param_type) for m in f.msgs("PARAM_VALUE")]
    assert pv == [("PILOT_TKOFF_ALT", 0.0, 9), ("PILOT_TKOFF_ALT", 300.0, 9)]
    es = stamped(f, "EXTENDED_SYS_STATE")
    ts = [t for t, _ in es]
    assert ts[:3] == [0, 120, 200] and all(b - a == 100 for a, b in zip(ts[2:], ts[3:]))
    assert dedup([m.landed_state for _, m in es]) == [ON_GROUND, TAKEOFF, IN_AIR, LANDING,
                                                      ON_GROUND]
    top = max(m.relative_alt for _, m in stamped(f, "GLOBAL_POSITION_INT"))
    assert 2900 <= top <= 3300                              # climbs at 2.5 m/s, small overshoot
    # PREARM_CHECK health follows what arming would say: STABILIZE yes; LAND (after the
    # landing, disarmed) no, as ArduCopter refuses to arm in LAND.
    ss = stamped(f, "SYS_STATUS")
    assert ss[0][1].onboard_control_sensors_health & PREARM
    assert not ss[-1][1].onboard_control_sensors_health & PREARM
    assert f.summary["final"]["mode"] == "LAND" and f.summary["final"]["armed"] is False


def test_status_streams_do_not_change_estimate_traffic(fly: Fly) -> None:
    """The estimate stream and the heartbeat keep their rate; no status message is tagged as
    an estimate (lockstep waits only on LOCAL_POSITION_NED)."""
    f = fly(["--duration", "3"], Script())
    lpn = [m.time_boot_ms for m in f.msgs("LOCAL_POSITION_NED")]
    assert lpn == list(range(0, 3001, 20))
    assert len([m for m in f.msgs("HEARTBEAT") if m.get_srcComponent() == 1]) == 4
    assert len(f.msgs("ATTITUDE")) == len(lpn)
    assert f.summary["lockstep_misses"] == 0
    assert len(f.msgs("SYS_STATUS")) == 4 and len(f.msgs("GLOBAL_POSITION_INT")) == 16


def test_set_interval_and_request_reject_what_is_not_published(fly: Fly) -> None:
    acts = [
        (0.1, lambda c: c.command(511, 33.5, 100_000)),       # not an id
        (0.1, lambda c: c.command(511, 1e9, 100_000)),        # no such message
        (0.1, lambda c: c.command(512, 1e30)),                # absurd id
        (0.1, lambda c: c.command(512, 22)),                  # PARAM_VALUE: not on request
        (0.1, lambda c: c.command(512, 0)),                   # HEARTBEAT: yes
        (0.1, lambda c: c.command(512, 148)),
        (0.1, lambda c: c.command(511, 148, 500_000)),        # AUTOPILOT_VERSION streamable
    ]
    f = fly(["--duration", "1.2"], Script(acts))
    assert acks(f, 511) == [3, 3, 0]
    assert acks(f, 512) == [3, 3, 0, 0]
    av = [t for t, _ in stamped(f, "AUTOPILOT_VERSION")]
    assert av == [100, 120, 600, 1100]                      # request, then the stream
    assert f.summary["malformed"] == 0


@pytest.mark.parametrize("value,ok", [(0.4, False), (80.0, True), (81.0, False)])
def test_mis_takeoff_alt_range(fly: Fly, value: float, ok: bool) -> None:
    f = fly(["--start", "landed:0,0", "--duration", "0.5"],
            Script([(0.1, lambda c: c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", value, 9))]))
    echo = f.msgs("PARAM_VALUE")
    assert len(echo) == 1 and echo[0].param_value == (value if ok else 2.5)
    assert [e["accepted"] for e in f.of("param_set")] == [ok]


def test_point_mass_attitude_is_the_tilt_of_its_acceleration(fly: Fly) -> None:
    """ATTITUDE of the point mass (what a GCS horizon shows): roll/pitch of the thrust vector
    that produces the applied acceleration (dynamics.tilt_from_accel), here 2 m/s^2 north in
    OFFBOARD: nose down by atan(2 / g), no roll."""
    north = lambda t, c: c.accel((2.0, 0.0, 0.0) if t >= 1.5 else (0.0, 0.0, 0.0))  # noqa: E731
    f = fly(["--duration", "3"], Script([(1.1, lambda c: c.set_mode_px4(6))], north))
    assert f.summary["final"]["mode"] == "OFFBOARD"
    late = [m for m in f.msgs("ATTITUDE") if m.time_boot_ms >= 2500]
    assert late
    for m in late:
        assert m.pitch == pytest.approx(-math.atan2(2.0, 9.80665), abs=1e-3)
        assert abs(m.roll) < 1e-6
    level = [m for m in f.msgs("ATTITUDE") if m.time_boot_ms < 1000]
    assert level and all(abs(m.pitch) < 1e-6 and abs(m.roll) < 1e-6 for m in level)

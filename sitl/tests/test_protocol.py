"""Protocol over real loopback sockets: the stub as a subprocess, a pymavlink companion that
answers every estimate at once (lockstep, so simulated seconds take milliseconds)."""

from __future__ import annotations

import math
import struct
from typing import Any, Callable

import pytest

from conftest import Flight
from mavclient import Client, Script

OFFBOARD, HOLD, POSCTL, LAND = 0x00060000, 0x03040000, 0x00030000, 0x06040000
PERIOD = 0.02  # default estimate period, s
Fly = Callable[..., Flight]


def heartbeats(f: Flight) -> list[Any]:
    return [m for m in f.msgs("HEARTBEAT") if m.get_srcComponent() == 1]


def acks(f: Flight, command: int) -> list[int]:
    return [m.result for m in f.msgs("COMMAND_ACK") if m.command == command]


# -- heartbeat -------------------------------------------------------------------------------


@pytest.mark.parametrize("start,custom,armed,status", [
    ("airborne:0,0,-10", HOLD, True, 4),
    ("landed:0,0", POSCTL, False, 3),
])
def test_px4_heartbeat_encoding(fly: Fly, start: str, custom: int, armed: bool,
                                status: int) -> None:
    f = fly(["--start", start, "--duration", "2.5"], Script())
    hb = heartbeats(f)
    assert len(hb) == 3  # t = 0, 1, 2 s of simulated time
    for m in hb:
        assert (m.type, m.autopilot, m.custom_mode, m.system_status) == (2, 12, custom, status)
        assert m.base_mode & 1
        assert bool(m.base_mode & 128) == armed


@pytest.mark.parametrize("start,custom,armed,guided_flag", [
    ("airborne:0,0,-10", 5, True, True),    # LOITER
    ("landed:0,0", 0, False, False),        # STABILIZE
])
def test_ardupilot_heartbeat_encoding(fly: Fly, start: str, custom: int, armed: bool,
                                      guided_flag: bool) -> None:
    f = fly(["--autopilot", "ardupilot", "--start", start, "--duration", "1.5"], Script())
    hb = heartbeats(f)
    assert hb
    for m in hb:
        assert (m.type, m.autopilot, m.custom_mode) == (2, 3, custom)
        assert m.base_mode & (1 | 16 | 64) == 1 | 16 | 64
        assert bool(m.base_mode & 8) == guided_flag
        assert bool(m.base_mode & 128) == armed


# -- OFFBOARD entry --------------------------------------------------------------------------


def test_offboard_refused_without_stream_then_accepted_after_one_second(fly: Fly) -> None:
    script = Script([(0.3, lambda c: c.set_mode_px4(6)), (1.3, lambda c: c.set_mode_px4(6))])
    f = fly(["--duration", "3"], script)
    assert acks(f, 176) == [1, 0]  # TEMPORARILY_REJECTED at 0.3 s of stream, ACCEPTED at 1.3 s
    texts = [m.text for m in f.msgs("STATUSTEXT")]
    assert any("Offboard" in t for t in texts)
    modes = [e for e in f.of("mode")]
    assert [(e["to"], e["reason"], e["t"]) for e in modes] == [("OFFBOARD", "command", 1.3)]
    assert heartbeats(f)[-1].custom_mode == OFFBOARD
    rows = {round(r["t"], 3): r for r in f.truth}
    assert rows[1.28]["offboard"] == 0 and rows[1.3]["offboard"] == 1
    assert rows[1.3]["mode"] == "OFFBOARD"


def test_offboard_request_without_any_setpoint_is_rejected(fly: Fly) -> None:
    f = fly(["--duration", "1"], Script([(0.5, lambda c: c.set_mode_px4(6))],
                                         setpoint=lambda t, c: c.accel((0, 0, 0), frame=0)))
    assert acks(f, 176) == [1]
    assert f.summary["setpoints_accepted"] == 0 and f.summary["setpoints_rejected"] > 0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_set_mode_message(fly: Fly, autopilot: str) -> None:
    """SET_MODE (11): base_mode with CUSTOM_MODE_ENABLED, custom_mode as in the HEARTBEAT."""
    custom = OFFBOARD if autopilot == "px4" else 4
    f = fly(["--autopilot", autopilot, "--duration", "2"],
            Script([(1.2, lambda c: c.mav.set_mode_send(1, 1, custom))]))
    sm = f.of("set_mode")
    assert len(sm) == 1 and sm[0]["result"] == 0 and sm[0]["t"] == 1.2
    assert heartbeats(f)[-1].custom_mode == custom
    assert f.msgs("COMMAND_ACK") == []  # a message, not a command: no ACK


# -- offboard loss ---------------------------------------------------------------------------


BAD_ANSWERS: dict[str, Callable[[Client], None]] = {
    "frame": lambda c: c.accel((0.0, 0.0, 0.0), frame=0),
    "all_ignored": lambda c: c.accel((0.0, 0.0, 0.0), mask=0x0DFF),
    "force_set": lambda c: c.accel((0.0, 0.0, 0.0), mask=0x0C3F | 512),
    "nan": lambda c: c.accel((math.nan, 0.0, 0.0)),
}


@pytest.mark.parametrize("bad", sorted(BAD_ANSWERS))
def test_offboard_loss_fires_one_second_after_last_accepted_setpoint(fly: Fly,
                                                                      bad: str) -> None:
    """After 3.0 s the companion keeps answering, but only with setpoints PX4 rejects: they
    keep the lockstep going and must not keep offboard alive."""
    stop = 3.0

    def answer(t: float, c: Client) -> None:
        if t < stop - 1e-9:
            c.accel((0.0, 0.0, 0.0))
        else:
            BAD_ANSWERS[bad](c)

    f = fly(["--duration", "5"], Script([(1.2, lambda c: c.set_mode_px4(6))], answer))
    last_good = stop - PERIOD
    fs = f.of("failsafe")
    assert len(fs) == 1 and fs[0]["kind"] == "offboard_loss" and fs[0]["action"] == "HOLD"
    assert 1.0 < fs[0]["t"] - last_good <= 1.0 + PERIOD + 1e-6
    assert [e["reason"] for e in f.of("mode")] == ["command", "offboard_loss"]
    rejected = f.of("setpoint_rejected")
    assert rejected and {e["reason"] for e in rejected} == {bad}
    assert f.summary["setpoints_rejected"] == len(rejected)
    assert heartbeats(f)[-1].custom_mode == HOLD
    assert any("offboard lost" in m.text for m in f.msgs("STATUSTEXT"))
    assert f.summary["final"]["mode"] == "HOLD"


def test_valid_stream_keeps_offboard(fly: Fly) -> None:
    f = fly(["--duration", "5"], Script([(1.2, lambda c: c.set_mode_px4(6))]))
    assert f.of("failsafe") == []
    assert f.summary["final"]["mode"] == "OFFBOARD" and f.summary["lockstep_misses"] == 0


def test_com_of_loss_t_param_set_really_changes_the_failsafe(fly: Fly) -> None:
    def set_loss_t(c: Client) -> None:
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.4, 9)

    def answer(t: float, c: Client) -> None:
        BAD_ANSWERS["frame"](c) if t >= 2.0 - 1e-9 else c.accel((0.0, 0.0, 0.0))

    f = fly(["--duration", "3.5"],
            Script([(0.1, set_loss_t), (1.2, lambda c: c.set_mode_px4(6))], answer))
    assert [e["accepted"] for e in f.of("param_set")] == [True]
    fs = f.of("failsafe")
    assert len(fs) == 1 and 0.4 < fs[0]["t"] - (2.0 - PERIOD) <= 0.4 + PERIOD + 1e-6


# -- arming ----------------------------------------------------------------------------------


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_auto_disarm_ten_seconds_after_arming_on_the_ground(fly: Fly, autopilot: str) -> None:
    modes: list[tuple[float, Callable[[Client], None]]] = []
    if autopilot == "ardupilot":
        modes.append((0.2, lambda c: c.set_mode_ardupilot(4)))
    period = 0.1  # 10 Hz estimates: the 11 s flight takes few steps
    f = fly(["--autopilot", autopilot, "--start", "landed:0,0", "--duration", "11.5",
             "--rate", "10"], Script(modes + [(0.5, lambda c: c.arm())]))
    assert acks(f, 400) == [0]
    arm = f.of("arm")
    dis = f.of("disarm")
    assert len(arm) == 1 and arm[0]["t"] == 0.5
    assert len(dis) == 1 and dis[0]["reason"] == "auto_disarm"
    assert 10.0 - 1e-6 <= dis[0]["t"] - 0.5 <= 10.0 + period + 1e-6
    hb = heartbeats(f)
    armed_at = [m.base_mode & 128 != 0 for m in hb]
    assert armed_at[0] is False and True in armed_at and armed_at[-1] is False
    assert f.truth[-1]["armed"] == 0 and f.truth[-1]["z"] == 0.0


def test_command_ack_results(fly: Fly) -> None:
    acts = [
        (0.1, lambda c: c.command(31000)),               # unknown -> UNSUPPORTED
        (0.1, lambda c: c.set_mode_px4(6)),              # no stream -> TEMPORARILY_REJECTED
        (0.1, lambda c: c.set_mode_px4(2)),              # ALTCTL not simulated -> DENIED
        (0.2, lambda c: c.arm()),                         # -> ACCEPTED
        (0.3, lambda c: c.command(400, 0)),               # disarm on the ground -> ACCEPTED
    ]
    f = fly(["--start", "landed:0,0", "--duration", "0.5"], Script(acts))
    got = [(m.command, m.result, m.target_system, m.target_component)
           for m in f.msgs("COMMAND_ACK")]
    assert got == [(31000, 3, 1, 191), (176, 1, 1, 191), (176, 2, 1, 191), (400, 0, 1, 191),
                   (400, 0, 1, 191)]
    cmds = f.of("command")
    assert [(e["command"], e["result"]) for e in cmds] == [(31000, 3), (176, 1), (176, 2),
                                                           (400, 0), (400, 0)]
    assert cmds[0]["source_system"] == 1 and cmds[0]["source_component"] == 191
    assert [e["event"] for e in f.events if e["event"] in ("arm", "disarm")] == ["arm", "disarm"]


def test_ardupilot_takeoff_acks_and_climb(fly: Fly) -> None:
    acts = [
        (0.1, lambda c: c.command(22, 0, 0, 0, 0, 0, 0, 3.0)),  # not GUIDED/armed -> FAILED
        (0.2, lambda c: c.set_mode_ardupilot(4)),
        (0.3, lambda c: c.arm(2989)),
        (0.4, lambda c: c.command(22, 0, 0, 0, 0, 0, 0, 3.0)),  # -> ACCEPTED
    ]
    # Rejected setpoints keep the lockstep going without commanding anything.
    keepalive = Script(acts, setpoint=lambda t, c: c.accel((0.0, 0.0, 0.0), mask=0x0DFF))
    f = fly(["--autopilot", "ardupilot", "--start", "landed:0,0", "--duration", "8"],
            keepalive)
    assert acks(f, 22) == [4, 0]
    assert acks(f, 400) == [0]
    assert f.of("takeoff_complete")
    assert f.truth[-1]["z"] == pytest.approx(-3.0, abs=0.05)
    assert min(r["z"] for r in f.truth) > -3.2  # no large overshoot
    assert f.truth[-1]["mode"] == "GUIDED" and f.truth[-1]["armed"] == 1


# -- ArduPilot GUID_TIMEOUT ------------------------------------------------------------------


def test_guid_timeout_brakes_and_holds_without_mode_change(fly: Fly) -> None:
    stop = 2.0

    def answer(t: float, c: Client) -> None:
        if t < stop - 1e-9:
            c.accel((1.0, 0.0, 0.0))
        else:
            c.accel((0.0, 0.0, 0.0), mask=0x0DFF)  # rejected: keeps lockstep, not GUIDED

    period = 0.04  # 25 Hz estimates
    f = fly(["--autopilot", "ardupilot", "--duration", "10", "--rate", "25"],
            Script([(0.2, lambda c: c.set_mode_ardupilot(4))], answer))
    to = f.of("guid_timeout")
    assert len(to) == 1
    assert 3.0 < to[0]["t"] - (stop - period) <= 3.0 + period + 1e-6
    assert [e["to"] for e in f.of("mode")] == ["GUIDED"]
    assert heartbeats(f)[-1].custom_mode == 4
    rows = {round(r["t"], 3): r for r in f.truth}
    assert rows[1.0]["offboard"] == 1 and rows[1.0]["vx"] > 0.5
    assert rows[round(to[0]["t"] + period, 3)]["offboard"] == 0
    # It kept the last acceleration until the timeout (ArduPilot does), so it was fast then.
    assert rows[round(to[0]["t"], 3)]["vx"] > 4.0
    end, before = rows[10.0], rows[9.0]
    assert abs(end["vx"]) < 0.1 and abs(end["x"] - before["x"]) < 0.1
    assert end["mode"] == "GUIDED"


# -- parameters ------------------------------------------------------------------------------


def test_px4_parameter_list_read_and_set(fly: Fly) -> None:
    int3 = struct.unpack("<f", struct.pack("<i", 3))[0]
    acts = [
        (0.1, lambda c: c.mav.param_request_list_send(1, 1)),
        (0.2, lambda c: c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, 9)),
        (0.3, lambda c: c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", int3, 6)),  # not allowed
        (0.4, lambda c: c.mav.param_request_read_send(1, 1, b"", 0)),
        (0.5, lambda c: c.mav.param_request_read_send(1, 1, b"MPC_XY_P", -1)),
        (0.6, lambda c: c.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)),
    ]
    f = fly(["--duration", "1"], Script(acts))
    pv = [m for m in f.msgs("PARAM_VALUE") if m.get_srcComponent() == 1]
    listing = pv[:19]
    assert {m.param_count for m in listing} == {19}
    assert sorted(m.param_index for m in listing) == list(range(19))
    by_name = {m.param_id: m for m in listing}
    assert set(by_name) >= {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_PRFLT", "MPC_XY_P",
                            "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC",
                            "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC",
                            "MPC_Z_VEL_D_ACC", "MIS_TAKEOFF_ALT", "RTL_RETURN_ALT",
                            "MPC_TILTMAX_AIR", "MPC_ACC_HOR", "MPC_ACC_UP_MAX",
                            "MPC_ACC_DOWN_MAX", "MPC_JERK_MAX"}
    assert by_name["MIS_TAKEOFF_ALT"].param_index == 12                         # appended last
    act = by_name["COM_OBL_RC_ACT"]
    assert act.param_type == 6 and struct.unpack("<i", struct.pack("<f", act.param_value)) == (5,)
    assert by_name["COM_OF_LOSS_T"].param_type == 9 and by_name["COM_OF_LOSS_T"].param_value == 1.0
    rest = [(m.param_id, m.param_value) for m in pv[19:]]
    assert rest[0] == ("COM_OF_LOSS_T", 2.5)                                   # set echo
    assert rest[1][0] == "COM_OBL_RC_ACT"                                        # rejected echo
    assert struct.unpack("<i", struct.pack("<f", rest[1][1])) == (5,)
    assert rest[2] == ("COM_OF_LOSS_T", 2.5)                                     # read by index
    assert rest[3][0] == "MPC_XY_P" and rest[3][1] == pytest.approx(0.95)        # read by id
    assert len(rest) == 4                                                        # unknown: silent
    assert [(e["name"], e["accepted"]) for e in f.of("param_set")] == [
        ("COM_OF_LOSS_T", True), ("COM_OBL_RC_ACT", False), ("NO_SUCH_PARAM", False)]


def test_ardupilot_parameters_c_cast(fly: Fly) -> None:
    acts = [
        (0.1, lambda c: c.mav.param_request_list_send(1, 0)),
        (0.2, lambda c: c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 48.0, 6)),
    ]
    f = fly(["--autopilot", "ardupilot", "--duration", "0.5"], Script(acts))
    pv = [m for m in f.msgs("PARAM_VALUE")]
    names = {m.param_id: m for m in pv[:-1]}
    assert set(names) == {"GUID_TIMEOUT", "GUID_OPTIONS", "DISARM_DELAY", "PILOT_TKOFF_ALT",
                          "PSC_JERK_XY", "PSC_JERK_Z", "ANGLE_MAX"}
    assert names["ANGLE_MAX"].param_type == 4 and names["ANGLE_MAX"].param_value == 3000.0
    assert names["PILOT_TKOFF_ALT"].param_type == 9 and names["PILOT_TKOFF_ALT"].param_value == 0
    assert names["GUID_TIMEOUT"].param_value == 3.0
    assert names["GUID_OPTIONS"].param_type == 6 and names["GUID_OPTIONS"].param_value == 0.0
    assert (pv[-1].param_id, pv[-1].param_value) == ("GUID_OPTIONS", 48.0)


# -- message intervals and requests ----------------------------------------------------------


def test_set_message_interval_and_request_message(fly: Fly) -> None:
    acts = [
        (0.1, lambda c: c.command(511, 32, 100000)),   # LOCAL_POSITION_NED at 10 Hz
        (0.1, lambda c: c.command(511, 30, -1)),       # ATTITUDE off
        (0.1, lambda c: c.command(511, 74, 100000)),   # VFR_HUD: not streamed -> UNSUPPORTED
        (0.2, lambda c: c.command(512, 148)),          # AUTOPILOT_VERSION
        (0.3, lambda c: c.command(520, 1)),            # capabilities
    ]
    f = fly(["--duration", "2"], Script(acts))
    assert acks(f, 511) == [0, 0, 3]
    assert acks(f, 512) == [0] and acks(f, 520) == [0]
    av = f.msgs("AUTOPILOT_VERSION")
    assert len(av) == 2 and av[0].capabilities & 8192 and av[0].capabilities & 128
    stamps = [m.time_boot_ms for m in f.msgs("LOCAL_POSITION_NED")]
    late = [t for t in stamps if t > 300]
    assert late and all(b - a == 100 for a, b in zip(late, late[1:]))
    att_late = [m for m in f.msgs("ATTITUDE") if m.time_boot_ms > 120]
    assert att_late == []
    # The estimate period (and the truth log) follow the offboard link's interval.
    ts = [round(r["t"], 3) for r in f.truth if r["t"] > 0.5]
    assert all(round(b - a, 3) == 0.1 for a, b in zip(ts, ts[1:]))


# -- forwarding ------------------------------------------------------------------------------


def test_forwarding_between_gcs_and_companion(tmp_path: Any) -> None:
    from mavclient import Stub, read_events
    import time

    comp, gcs = Client(1, 191), Client(255, 190)
    events = tmp_path / "ev.jsonl"
    stub = Stub(["--connection", f"udpout:127.0.0.1:{comp.port}",
                 "--gcs", f"udpout:127.0.0.1:{gcs.port}", "--lockstep", "--duration", "2",
                 "--speed", "0.5", "--events", str(events)])
    try:
        assert stub.ready["gcs_port"] and stub.ready["link_port"] != stub.ready["gcs_port"]
        comp_seen: list[Any] = []
        gcs_seen: list[Any] = []
        sent = {"gcs": False}
        deadline = time.monotonic() + 20
        while stub.proc.poll() is None and time.monotonic() < deadline:
            for m in gcs.recv(0.0):
                gcs_seen.append(m)
                if m.get_type() == "HEARTBEAT" and not sent["gcs"]:
                    sent["gcs"] = True
                    gcs.mav.param_request_list_send(1, 191)   # for the companion only
                    gcs.mav.param_request_list_send(1, 0)     # broadcast: vehicle and companion
                    gcs.command(512, 148)                     # for the vehicle only
            for m in comp.recv(0.01):
                comp_seen.append(m)
                if m.get_type() == "LOCAL_POSITION_NED":
                    comp.mav.heartbeat_send(18, 8, 0, 0, 4)
                    comp.accel((0.0, 0.0, 0.0))
        assert stub.wait() == 0
    finally:
        stub.kill()
        comp.close()
        gcs.close()
    # GCS -> companion: the requests not addressed only to the vehicle got through, unchanged.
    prl = [m for m in comp_seen if m.get_type() == "PARAM_REQUEST_LIST"]
    assert [(m.get_srcSystem(), m.get_srcComponent(), m.target_component) for m in prl] == [
        (255, 190, 191), (255, 190, 0)]
    assert not [m for m in comp_seen if m.get_type() == "COMMAND_LONG"]
    # Companion -> GCS: its heartbeat, with its own source ids; its setpoints (to 1/1) not.
    comp_hb = [m for m in gcs_seen if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191]
    assert comp_hb and comp_hb[0].type == 18 and comp_hb[0].get_srcSystem() == 1
    assert not [m for m in gcs_seen if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    # The vehicle handled the broadcast list and the command itself, answering the GCS.
    pv = [m for m in gcs_seen if m.get_type() == "PARAM_VALUE" and m.get_srcComponent() == 1]
    assert len(pv) == 19
    assert [m.result for m in gcs_seen if m.get_type() == "COMMAND_ACK"] == [0]
    assert [m for m in gcs_seen if m.get_type() == "AUTOPILOT_VERSION"]
    # Telemetry goes to both links.
    assert [m for m in gcs_seen if m.get_type() == "LOCAL_POSITION_NED"]
    assert stub.summary is not None and stub.summary["forwarded"] >= 3
    assert [e["command"] for e in read_events(events) if e["event"] == "command"] == [512]

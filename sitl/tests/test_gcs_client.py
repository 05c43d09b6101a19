"""gcs_client.py: its pure helpers (integer encodings, echo matching, action parsing,
telemetry summaries), its CLI contract, and its protocol behaviour over loopback against a
small fake parameter server (which drops list items and refuses values on purpose) and
against the stub's own PX4 and ArduPilot parameters."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
import threading
import time
from typing import Any, Iterator

import pytest

from mavclient import SITL_DIR, Stub, mavutil

sys.path.insert(0, str(SITL_DIR))
from clients import gcs_client as gc  # noqa: E402

CLIENT = str(SITL_DIR / "clients" / "gcs_client.py")


# -- pure helpers ------------------------------------------------------------------------------


def test_chunked_statustexts_are_reassembled_like_a_ground_station() -> None:
    from types import SimpleNamespace as M
    session = gc.Session.__new__(gc.Session)
    session.texts, session.chunks, session.vehicle_time = [], {}, 1.5
    session.completed = None
    session.record_text(0.1, M(id=0, chunk_seq=0, severity=6, text="whole"))
    long = "".join(chr(ord("a") + i % 26) for i in range(120))
    for seq, part in enumerate([long[:50], long[50:100], long[100:]]):
        session.record_text(0.2, M(id=42, chunk_seq=seq, severity=4, text=part))
    # A text of exactly 100 bytes ends with an empty chunk.
    for seq, part in enumerate(["x" * 50, "y" * 50, ""]):
        session.record_text(0.3, M(id=43, chunk_seq=seq, severity=4, text=part))
    assert [(t["text"], t["chunks"]) for t in session.texts] == [
        ("whole", 1), (long, 3), ("x" * 50 + "y" * 50, 3)]
    assert session.chunks == {}
    # Waiting for a text matches the whole of it, on the chunk that completes it.
    session.from_target = lambda m: True
    text = "fxtrack: end of trajectory: vehicle holding or landing"
    first = M(id=45, chunk_seq=0, severity=4, text=text[:50], get_type=lambda: "STATUSTEXT")
    last = M(id=45, chunk_seq=1, severity=4, text=text[50:], get_type=lambda: "STATUSTEXT")
    session.record_text(0.5, first)
    assert not session.completes_text(first, "holding or landing")
    session.record_text(0.5, last)
    assert session.completes_text(last, "holding or landing")
    # A lost middle chunk is reported, not papered over.
    session.record_text(0.4, M(id=44, chunk_seq=0, severity=4, text="a" * 50))
    session.record_text(0.4, M(id=44, chunk_seq=2, severity=4, text="end"))
    assert session.texts[-1]["complete"] is False


@pytest.mark.parametrize("value", [0, 1, 9, 100, -1, -123456, 2**31 - 1, -(2**31)])
def test_px4_integers_travel_as_their_bits(value: int) -> None:
    bits = struct.pack("<i", value)
    # Decoding the wire bytes is exact, even where the bits form a NaN (-1, 2**31 - 1).
    assert gc.decode_int(bits, "px4") == value
    f = gc.encode_int(value, "px4")
    assert struct.pack("<f", f) == bits or math.isnan(f)
    if not math.isnan(f):
        assert gc.decode_int(f, "px4") == value


def test_px4_small_integers_are_denormal_floats() -> None:
    f = gc.encode_int(1, "px4")
    assert 0 < f < 1e-44
    assert gc.decode_int(f, "px4") == 1


@pytest.mark.parametrize("value", [0, 3, 127, 65535, -5])
def test_ardupilot_integers_are_c_cast(value: int) -> None:
    assert gc.encode_int(value, "ardupilot") == float(value)
    assert gc.decode_int(float(value), "ardupilot") == value


def test_ardupilot_fractional_or_non_finite_values_are_not_integers() -> None:
    assert gc.decode_int(2.5, "ardupilot") is None
    assert gc.decode_int(float("nan"), "ardupilot") is None
    assert gc.decode_int(float("inf"), "ardupilot") is None


def test_echo_matching() -> None:
    assert gc.echo_matches(12.0, 12.0, False)
    assert gc.echo_matches(0.1, struct.unpack("<f", struct.pack("<f", 0.1))[0], False)
    assert gc.echo_matches(1000.0, 1000.0 + 5e-3, False)  # 1e-5 relative
    assert not gc.echo_matches(12.0, 10.0, False)
    assert not gc.echo_matches(12.0, None, False)
    assert gc.echo_matches(9, 9, True)
    assert not gc.echo_matches(9, 8, True)


def test_actions_parse_in_order_with_their_options() -> None:
    acts = gc.parse_actions(["list", "read-id", "FXT_OBS_K1", "set", "FXT_RETRY_N", "9",
                             "--type", "int32", "listen", "2.5", "--until", "done",
                             "read-index", "3", "wait-text", "engaged", "sleep-vehicle", "1"])
    assert [a.kind for a in acts] == ["list", "read-id", "set", "listen", "read-index",
                                      "wait-text", "sleep-vehicle"]
    assert acts[2].args == ["FXT_RETRY_N", "9"] and acts[2].options == {"type": "int32"}
    assert acts[3].options == {"until": "done"}


@pytest.mark.parametrize("tokens", [
    [], ["fly"], ["read-id"], ["set", "X"], ["set", "X", "abc"], ["read-index", "-1"],
    ["set", "X", "1.5", "--type", "int32"], ["set", "X", "1", "--type", "int8"],
    ["list", "--type", "real32"], ["listen", "-1"], ["read-id", "A" * 17],
])
def test_bad_actions_are_usage_errors(tokens: list[str]) -> None:
    with pytest.raises(gc.UsageError):
        gc.parse_actions(tokens)


def test_summaries_give_counts_ranges_and_rates() -> None:
    samples = [gc.Sample(0.01 * i, 0.1 * i, "NAMED_VALUE_FLOAT", "FXT_ENORM", [float(i)])
               for i in range(11)]
    samples.append(gc.Sample(0.2, None, "HEARTBEAT", "", []))
    s = gc.summarize(samples)
    e = s["NAMED_VALUE_FLOAT/FXT_ENORM"]
    assert e["count"] == 11
    assert e["rate_vehicle"] == pytest.approx(10.0)
    assert e["rate_wall"] == pytest.approx(100.0)
    assert e["min"] == [0.0] and e["max"] == [10.0] and e["finite"]
    assert s["HEARTBEAT"]["count"] == 1 and s["HEARTBEAT"]["rate_vehicle"] is None
    nan = gc.summarize([gc.Sample(0, 0, "DEBUG_VECT", "D", [math.nan, 1, 2])])
    assert nan["DEBUG_VECT/D"]["finite"] is False
    json.dumps(nan, allow_nan=False)  # what main prints must stay valid JSON


# -- a fake parameter server on loopback --------------------------------------------------------


class FakeServer:
    """Component 1/191 with three parameters; the first list drops index 1 (the client must
    read it by index), values of FXT_A above 100 are refused with a STATUSTEXT, unknown ids
    get a STATUSTEXT. Sends HEARTBEAT (18, 8) and FXT_ENORM at 10 Hz of wall time."""

    PARAMS = [("FXT_A", 9, 1.5), ("FXT_B", 6, 7), ("FXT_LONG_NAME_16", 9, -2.0)]

    def __init__(self) -> None:
        self.conn: Any = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1,
                                                    source_component=191)
        self.conn.mav.robust_parsing = True
        self.port: int = self.conn.port.getsockname()[1]
        self.values = {p[0]: p[2] for p in self.PARAMS}
        self.lists = 0
        self.requests: list[str] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def send_value(self, i: int) -> None:
        name, ptype, _ = self.PARAMS[i]
        v = self.values[name]
        wire = gc.encode_int(int(v), "px4") if ptype == 6 else float(v)
        self.conn.mav.param_value_send(name.encode(), wire, ptype, len(self.PARAMS), i)

    def index(self, name: str) -> int | None:
        return next((i for i, p in enumerate(self.PARAMS) if p[0] == name), None)

    def run(self) -> None:
        next_hb = next_tlm = 0.0
        t = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if self.conn.clients:  # udpin answers whoever spoke; nobody yet
                if now >= next_hb:
                    next_hb = now + 0.2
                    self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)
                if now >= next_tlm:
                    next_tlm = now + 0.1
                    t += 0.1
                    self.conn.mav.named_value_float_send(int(t * 1000), b"FXT_ENORM", 0.01)
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            kind = m.get_type()
            if kind.startswith("PARAM_"):
                self.requests.append(kind)
            if kind == "PARAM_REQUEST_LIST":
                self.lists += 1
                for i in range(len(self.PARAMS)):
                    if not (self.lists == 1 and i == 1):
                        self.send_value(i)
            elif kind == "PARAM_REQUEST_READ":
                i = m.param_index if m.param_index >= 0 else self.index(m.param_id)
                if i is not None and 0 <= i < len(self.PARAMS):
                    self.send_value(i)
            elif kind == "PARAM_SET":
                i = self.index(m.param_id)
                if i is None:
                    self.conn.mav.statustext_send(4, f"{m.param_id}: unknown parameter".encode())
                    continue
                ptype = self.PARAMS[i][1]
                v = gc.decode_int(struct.pack("<f", m.param_value), "px4") if ptype == 6 \
                    else m.param_value
                if m.param_id == "FXT_A" and v > 100:
                    self.send_value(i)
                    self.conn.mav.statustext_send(4, b"FXT_A rejected: > max 100")
                    continue
                self.values[m.param_id] = v
                self.send_value(i)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.conn.close()


@pytest.fixture
def server() -> Iterator[FakeServer]:
    s = FakeServer()
    yield s
    s.close()


def run_client(port: int, *args: str, timeout: float = 30) -> tuple[int, dict[str, Any]]:
    p = subprocess.run([sys.executable, CLIENT, "--connect", f"udpout:127.0.0.1:{port}",
                        "--retry-interval", "0.3", "--gap", "0.2", "--text-grace", "0.1",
                        *args], capture_output=True, text=True, timeout=timeout)
    lines = [line for line in p.stdout.splitlines() if line.strip()]
    assert len(lines) == 1, (p.stdout, p.stderr)
    return p.returncode, json.loads(lines[0])


def test_list_recovers_a_dropped_index_by_reading_it(server: FakeServer) -> None:
    rc, out = run_client(server.port, "list")
    assert rc == 0, out
    lst = out["actions"][0]
    assert lst["ok"] and lst["count"] == 3 and lst["unique"] == 3
    assert lst["retried_indices"] == [1]
    ids = [p["id"] for p in lst["params"]]
    assert ids == ["FXT_A", "FXT_B", "FXT_LONG_NAME_16"]  # 16 characters, no terminator
    assert [p["value"] for p in lst["params"]] == [1.5, 7, -2.0]
    assert [p["type"] for p in lst["params"]] == ["REAL32", "INT32", "REAL32"]
    assert out["connect"]["type"] == 18 and out["connect"]["autopilot"] == 8


def test_reads_sets_refusals_and_unknown_ids(server: FakeServer) -> None:
    rc, out = run_client(server.port, "read-id", "FXT_B", "read-index", "2",
                         "set", "FXT_A", "42", "set", "FXT_B", "11",
                         "set", "FXT_A", "500")
    assert rc == gc.EXIT_REJECTED, out
    a = out["actions"]
    assert a[0]["value"] == 7 and a[0]["index"] == 1
    assert a[1]["id"] == "FXT_LONG_NAME_16"
    assert a[2]["result"] == "accepted" and a[2]["echo"] == 42.0
    # The type of FXT_B was learned from the read: INT32, byte-wise.
    assert a[3]["type"] == "INT32" and a[3]["echo"] == 11 and server.values["FXT_B"] == 11
    assert a[4]["result"] == "rejected" and a[4]["echo"] == 42.0 and a[4]["attempts"] == 1
    assert any("rejected" in t["text"] for t in a[4]["texts"])

    rc, out = run_client(server.port, "set", "FXT_NOPE", "1")
    assert rc == gc.EXIT_PROTOCOL
    nope = out["actions"][0]
    assert nope["result"] == "no_echo" and nope["attempts"] == 3
    assert server.requests.count("PARAM_SET") == 3 + 3  # three sets, then three tries
    assert any("unknown parameter" in t["text"] for t in nope["texts"])


def test_listen_reports_telemetry_and_heartbeats(server: FakeServer) -> None:
    rc, out = run_client(server.port, "listen", "1.0")
    assert rc == 0, out
    lst = out["actions"][0]
    enorm = lst["summary"]["NAMED_VALUE_FLOAT/FXT_ENORM"]
    # The server sends at 10 Hz of wall time, so how many arrive in 1 s, and their wall rate,
    # measure the machine: printed, not asserted. Their vehicle stamps fix the vehicle rate.
    print(f"FXT_ENORM: {enorm['count']} samples in 1 s, {enorm['rate_wall']} Hz wall")
    assert enorm["count"] >= 2 and enorm["finite"]
    assert enorm["rate_vehicle"] == pytest.approx(10.0, rel=0.05)
    assert enorm["rate_wall"] > 0
    assert lst["names"] == ["FXT_ENORM"]
    assert all(h["type"] == 18 and h["component"] == 191 for h in lst["heartbeats"])
    assert len(lst["samples"]["NAMED_VALUE_FLOAT/FXT_ENORM"]) == enorm["count"]


def test_listen_until_a_text_that_never_comes_fails(server: FakeServer) -> None:
    rc, out = run_client(server.port, "listen", "0.5", "--until", "never")
    assert rc == gc.EXIT_PROTOCOL and out["actions"][0]["stopped_by"] == "time"


def test_nobody_there_is_a_protocol_failure() -> None:
    s = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    port = s.port.getsockname()[1]
    try:
        rc, out = run_client(port, "--connect-timeout", "0.5", "list")
    finally:
        s.close()
    assert rc == gc.EXIT_PROTOCOL and not out["connect"]["ok"] and out["actions"] == []


def test_usage_errors_exit_2_before_connecting() -> None:
    p = subprocess.run([sys.executable, CLIENT, "--connect", "udpout:127.0.0.1:9", "fly"],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2 and p.stdout == "" and "unknown action" in p.stderr


# -- against the stub's own parameters ----------------------------------------------------------


@pytest.mark.parametrize("autopilot,encoding,name,value", [
    ("px4", "px4", "COM_OBL_RC_ACT", 4),
    ("ardupilot", "ardupilot", "DISARM_DELAY", 5),
])
def test_stub_parameters_through_its_gcs_port(autopilot: str, encoding: str, name: str,
                                              value: int) -> None:
    stub = Stub(["--autopilot", autopilot, "--connection", "udpout:127.0.0.1:9",
                 "--gcs", "udpin:127.0.0.1:0", "--duration", "20", "--speed", "1"])
    try:
        rc, out = run_client(stub.ready["gcs_port"], "--target-component", "1",
                             "--encoding", encoding, "list", "set", name, str(value),
                             "read-id", name)
    finally:
        stub.kill()
    assert rc == 0, out
    lst, st, rd = out["actions"]
    assert lst["ok"] and lst["duplicates"] == 0
    by_id = {p["id"]: p for p in lst["params"]}
    assert by_id[name]["type"] in ("INT32", "INT16")
    assert st["result"] == "accepted" and st["echo"] == value
    assert rd["value"] == value
    expected_raw = gc.encode_int(value, encoding)
    assert struct.unpack("<f", bytes.fromhex(rd["raw_hex"]))[0] == pytest.approx(expected_raw)

"""The hostile-traffic generator: deterministic per seed, complete, well-formed where it
claims to be, bounded in count and time, loopback only."""

from __future__ import annotations

import hashlib
import json
import math
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from tools import mavframe as mf
from tools.hostile_gen import CATEGORIES, VALID, Generator, Options

SITL = Path(__file__).resolve().parents[1]
HOSTILE = SITL / "clients" / "hostile.py"


def take(gen: Generator, n: int) -> list[tuple[str, int, bytes]]:
    out: list[tuple[str, int, bytes]] = []
    for item in gen:
        out.append(item)
        if len(out) == n:
            return out
    raise AssertionError("generator ended")


def decode(data: bytes) -> list:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]


def test_same_seed_same_bytes_other_seed_other_bytes() -> None:
    a = take(Generator(7), 3000)
    b = take(Generator(7), 3000)
    c = take(Generator(8), 3000)
    assert a == b
    assert [x[2] for x in a] != [x[2] for x in c]


def test_every_category_appears_in_the_first_events() -> None:
    gen = Generator(3)
    seen = set()
    for _ in range(len(CATEGORIES)):
        seen.update(cat for cat, _, _ in gen.next_datagrams())
    assert seen == set(CATEGORIES)
    # And a subset selection yields only that subset.
    sub = take(Generator(3, Options(categories=("bad_crc", "spoof_heartbeat"))), 200)
    assert {c for c, _, _ in sub} == {"bad_crc", "spoof_heartbeat"}


def test_valid_categories_decode_and_broken_ones_do_not() -> None:
    items = take(Generator(11), 6000)
    known_ids = mf.all_dialect_ids()
    per_cat: dict[str, int] = {}
    for cat, _, data in items:
        per_cat[cat] = per_cat.get(cat, 0) + 1
        msgs = decode(data)
        if cat in VALID:
            assert len(msgs) == 1, (cat, data.hex())
            m = msgs[0]
            if cat == "spoof_heartbeat":
                assert m.get_type() == "HEARTBEAT" and m.autopilot == 12
                assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
            elif cat == "spoof_estimate":
                assert m.get_type() == "LOCAL_POSITION_NED"
                assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)
                assert all(math.isfinite(v) for v in (m.x, m.y, m.z, m.vx, m.vy, m.vz))
            elif cat == "foreign_autopilot_heartbeat":
                assert m.get_type() == "HEARTBEAT" and m.get_srcSystem() != 1
            elif cat == "extreme_position":
                vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
                assert m.get_type() == "LOCAL_POSITION_NED"
                assert any(not math.isfinite(v) or abs(v) > 1e29 or 0 < abs(v) < 1e-37
                           or (v == 0 and math.copysign(1, v) < 0) for v in vals)
            elif cat == "mavlink1":
                assert data[0] == mf.MAGIC_V1
            elif cat == "param_set":
                assert m.get_type() == "PARAM_SET"
            elif cat == "command_long":
                assert m.get_type() == "COMMAND_LONG"
            elif cat == "set_position_target":
                assert m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        elif cat in ("truncated", "bad_crc"):
            assert msgs == [], (cat, data.hex())
        elif cat == "unknown_msgid":
            assert data[7] | data[8] << 8 | data[9] << 16 not in known_ids
    assert set(per_cat) == set(CATEGORIES)
    assert per_cat["flood"] >= 50  # a burst, not a single frame


def test_dangerous_content_is_present() -> None:
    items = take(Generator(5), 20000)
    modes, commands, foreign_arm, nan_params = set(), set(), False, False
    for cat, _, data in items:
        if cat not in VALID:
            continue
        m = decode(data)[0]
        t = m.get_type()
        if cat == "spoof_heartbeat":
            modes.add(m.custom_mode)
        elif t == "COMMAND_LONG":
            commands.add(m.command)
            foreign_arm |= m.command == 400 and m.get_srcSystem() != 1
        elif t == "PARAM_SET" and m.param_id.startswith("FXT_"):
            nan_params |= math.isnan(m.param_value)
    assert {0x03040000, 0x00030000, 0x06040000, 0x00060000} <= modes
    assert {176, 400, 246} <= commands and foreign_arm and nan_params


def test_several_sockets_are_used() -> None:
    gen = Generator(2, Options(sockets=4))
    used = {gen.next_datagrams()[0][1] for _ in range(200)}
    assert used == {0, 1, 2, 3}


class Sink:
    """A loopback receiver that drains the socket in a thread (the generator is fast)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.datagrams: list[tuple[bytes, tuple[str, int]]] = []
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop:
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if r:
                self.datagrams.append(self.sock.recvfrom(65535))

    def close(self, settle: float = 0.3) -> None:
        time.sleep(settle)  # the thread drains what is still queued
        self.stop = True
        self.thread.join(timeout=2)
        self.sock.close()


def run_cli(*args: str, timeout: float = 60) -> tuple[int, dict, float]:
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, str(HOSTILE), *args], capture_output=True,
                       text=True, timeout=timeout)
    lines = [line for line in p.stdout.splitlines() if line.strip()]
    assert len(lines) == 1, p.stdout + p.stderr
    return p.returncode, json.loads(lines[0]), time.monotonic() - t0


def test_cli_sends_exactly_the_count_from_its_own_ports(tmp_path: Path) -> None:
    sink = Sink()
    try:
        dump = tmp_path / "stream.bin"
        rc, s, _ = run_cli("--target", f"127.0.0.1:{sink.port}", "--count", "3000",
                           "--duration", "2", "--seed", "4", "--sockets", "3",
                           "--dump", str(dump))
    finally:
        sink.close()
    assert rc == 0 and s["complete"] and s["sent"] == 3000
    assert sum(s["counts"].values()) == 3000 and all(s["counts"][c] > 0 for c in CATEGORIES)
    assert len(sink.datagrams) == 3000 - s["send_errors"]
    senders = {addr[1] for _, addr in sink.datagrams}
    assert senders == set(s["ports"]) and len(senders) == 3
    # The dump is the digested stream, and replays the received bytes in order per socket.
    raw = dump.read_bytes()
    assert hashlib.sha256(raw).hexdigest() == s["digest"]
    off, dumped = 0, []
    while off < len(raw):
        idx, n = struct.unpack_from("<BI", raw, off)
        dumped.append((idx, raw[off + 5:off + 5 + n]))
        off += 5 + n
    port_of = s["ports"]
    for sock_idx in range(3):
        sent = [d for i, d in dumped if i == sock_idx]
        got = [d for d, addr in sink.datagrams if addr[1] == port_of[sock_idx]]
        assert got == sent


def test_cli_digest_depends_on_the_seed_only() -> None:
    rc1, a, _ = run_cli("--dry-run", "--count", "5000", "--seed", "9")
    rc2, b, _ = run_cli("--dry-run", "--count", "5000", "--seed", "9", "--duration", "30")
    rc3, c, _ = run_cli("--dry-run", "--count", "5000", "--seed", "10")
    assert rc1 == rc2 == rc3 == 0
    assert a["digest"] == b["digest"] != c["digest"]
    assert a["counts"] == b["counts"]


def test_cli_stops_at_the_time_bound() -> None:
    sink = Sink()
    try:
        rc, s, wall = run_cli("--target", f"127.0.0.1:{sink.port}", "--count", "10000000",
                              "--duration", "0.5")
    finally:
        sink.close()
    assert rc == 3 and not s["complete"]
    # Cut at the bound, not before it; how far past it (one batch) and the interpreter's
    # start-up measure the machine: printed, not asserted.
    print(f"time bound 0.5 s: stopped after {s['elapsed_s']} s, {wall:.2f} s wall in all")
    assert 0 < s["sent"] < 10_000_000 and s["elapsed_s"] >= 0.5


def test_cli_paces_to_the_duration() -> None:
    sink = Sink()
    try:
        rc, s, _ = run_cli("--target", f"127.0.0.1:{sink.port}", "--count", "2000",
                           "--duration", "1.0", "--categories", "spoof_heartbeat,bad_crc")
    finally:
        sink.close()
    assert rc == 0 and s["sent"] == 2000
    # Spread over 90 % of the second (the rest is slack), not sent in one burst.
    assert s["complete"] and 0.8 <= s["elapsed_s"] <= 1.0


def test_cli_refuses_non_loopback_targets_and_bad_arguments() -> None:
    for target in ("10.0.0.1:14540", "192.168.1.1:1", "8.8.8.8:53", "example.org:1"):
        p = subprocess.run([sys.executable, str(HOSTILE), "--target", target, "--count", "1"],
                           capture_output=True, text=True, timeout=30)
        assert p.returncode == 2 and p.stdout == "", target
    for args in (["--dry-run", "--categories", "nope"], ["--dry-run", "--count", "0"],
                 ["--count", "5"]):
        p = subprocess.run([sys.executable, str(HOSTILE), *args], capture_output=True,
                           text=True, timeout=30)
        assert p.returncode == 2, args

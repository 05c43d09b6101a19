"""PARAM_SET probe for fxtrack's signing tests (loopback only): signed, unsigned,
wrong-key and replayed PARAM_SETs to fxtrack's own ground-station link, each followed by a
signed PARAM_REQUEST_READ of the value.

    python sitl/clients/hardening_param_client.py --key FILE --wrong-key FILE
        [--param FXT_TLM_RATE] [--values 5,3,7,2] [--timeout 20]

Binds ``udpin:127.0.0.1:0`` and prints one line ``{"event": "ready", "port": N}``; fxtrack
is then started with ``--gcs udpout:127.0.0.1:N``, and its first signed HEARTBEAT from
component 191 says where it is and which system id it uses. Then, with values a, b, c, d:

1. PARAM_SET a, signed with the key          -> PARAM_VALUE a expected
2. PARAM_SET b, unsigned                     -> read back: still a
3. PARAM_SET c, signed with the wrong key    -> read back: still a
4. PARAM_SET d, signed                       -> PARAM_VALUE d expected
5. the bytes of step 1 sent again (a replay) -> read back: still d

Prints ``{"event": "result", "ok": bool, "steps": [...], "system": N, "wall_s": S}`` (each
step with every value of the parameter seen in a PARAM_VALUE) and exits 0 if every step saw what it
expected, 1 otherwise, 2 on bad arguments. The key is never printed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its dialect module

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

EPOCH_2015 = 1420070400
SYSTEM, COMPONENT = 255, 190


def read_key(path: str) -> bytes:
    with open(path, "rb") as fh:
        key = fh.read()
    if len(key) != 32:
        raise SystemExit(f"{path}: a key is 32 raw bytes")
    return key


def now_timestamp() -> int:
    """The signing clock: 10 us units since 2015-01-01."""
    return int((max(time.time(), EPOCH_2015) - EPOCH_2015) * 100_000)


def encoder(conn: Any, key: bytes | None) -> Any:
    """A MAVLink encoder writing through ``conn``, signing with ``key`` if given."""
    mav = mavlink2.MAVLink(conn, srcSystem=SYSTEM, srcComponent=COMPONENT)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = now_timestamp()
    return mav


def collect(conn: Any, param: str, first_within: float = 1.0, extra: float = 0.1) -> list[float]:
    """Values of ``param`` in PARAM_VALUEs: waits up to ``first_within`` s for the first,
    then ``extra`` s for any more."""
    seen: list[float] = []
    deadline = time.monotonic() + first_within
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return seen
        msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=left)
        if msg is not None and msg.param_id == param:
            seen.append(round(float(msg.param_value), 6))
            if len(seen) == 1:
                deadline = time.monotonic() + extra


def read_back(conn: Any, target: int, param: str) -> list[float]:
    """A signed read right behind the frame just sent: fxtrack handles a link's frames in
    order, so the first value back is the answer to (or the echo of) what came before."""
    conn.mav.param_request_read_send(target, 191, param.encode(), -1)
    return collect(conn, param)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--key", required=True)
    ap.add_argument("--wrong-key", required=True)
    ap.add_argument("--param", default="FXT_TLM_RATE")
    ap.add_argument("--values", default="5,3,7,2")
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args()
    try:
        a, b, c, d = (float(v) for v in args.values.split(","))
    except ValueError:
        ap.error("--values needs four numbers")
    key, wrong = read_key(args.key), read_key(args.wrong_key)

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=SYSTEM,
                                      source_component=COMPONENT)
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None, link_id=0)
    print(json.dumps({"event": "ready", "port": conn.port.getsockname()[1]}), flush=True)

    hb = None
    deadline = time.monotonic() + args.timeout
    while hb is None and time.monotonic() < deadline:
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.get_srcComponent() == 191:
            hb = m
    if hb is None:
        print(json.dumps({"event": "result", "ok": False, "error": "no fxtrack heartbeat"}),
              flush=True)
        return 1
    target = hb.get_srcSystem()
    started = time.monotonic()
    p = args.param.encode()
    real32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32
    steps: list[dict[str, Any]] = []

    first = conn.mav.param_set_encode(target, 191, p, a, real32)
    conn.mav.send(first)
    replay = bytes(first.get_msgbuf())
    steps.append({"step": "signed", "sent": a, "seen": collect(conn, args.param), "expect": a})

    encoder(conn, None).param_set_send(target, 191, p, b, real32)
    steps.append({"step": "unsigned", "sent": b, "seen": read_back(conn, target, args.param),
                  "expect": a})

    encoder(conn, wrong).param_set_send(target, 191, p, c, real32)
    steps.append({"step": "wrong_key", "sent": c, "seen": read_back(conn, target, args.param),
                  "expect": a})

    conn.mav.param_set_send(target, 191, p, d, real32)
    steps.append({"step": "signed_again", "sent": d, "seen": collect(conn, args.param),
                  "expect": d})

    conn.write(replay)
    steps.append({"step": "replay", "sent": a, "seen": read_back(conn, target, args.param),
                  "expect": d})

    ok = all(s["seen"] and all(v == s["expect"] for v in s["seen"]) for s in steps)
    print(json.dumps({"event": "result", "ok": ok, "steps": steps, "system": target,
                      "wall_s": round(time.monotonic() - started, 3)}), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Bench: wall time of a 20 s lockstep flight answered at once by a pymavlink companion.

    target/sitl-venv/bin/python sitl/bench/bench_lockstep.py [--model pointmass|rigidbody]
        [--autopilot px4|ardupilot] [--rate HZ] [--duration S] [--disturbance D]

The companion switches the vehicle to OFFBOARD/GUIDED at 1.5 s and answers every
LOCAL_POSITION_NED with an acceleration setpoint (a PD law on the estimate). Prints one JSON
line: total wall time (process start to exit, including Python start-up), the stub's own loop
wall time, steps per second, lockstep misses. Target: total <= 5 s for 20 s at 50 Hz.
It is a bench, not a test: it fails (exit 1) only if the flight itself did not complete.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from mavclient import Client, Stub, answer_loop  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="pointmass", choices=("pointmass", "rigidbody"))
    p.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"))
    p.add_argument("--rate", type=float, default=50.0)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--disturbance", default="paper")
    ns = p.parse_args()

    client = Client()
    switched = {"done": False}

    def policy(m: Any, c: Client) -> None:
        t = m.time_boot_ms / 1000.0
        if not switched["done"] and t >= 1.5:
            switched["done"] = True
            if ns.autopilot == "px4":
                c.set_mode_px4(6)
            else:
                c.set_mode_ardupilot(4)
        ref = (0.5 * t, 0.0, -12.0)
        a = tuple(-1.0 * (pos - r) - 1.6 * v
                  for pos, r, v in zip((m.x, m.y, m.z), ref, (m.vx, m.vy, m.vz)))
        c.accel(a)  # type: ignore[arg-type]

    t0 = time.monotonic()
    stub = Stub(["--connection", f"udpout:127.0.0.1:{client.port}", "--gcs", "none",
                 "--lockstep", "--duration", str(ns.duration), "--rate", str(ns.rate),
                 "--model", ns.model, "--autopilot", ns.autopilot,
                 "--disturbance", ns.disturbance, "--speed", "0.2"])
    try:
        answer_loop(client, stub, policy, timeout=120)
        rc = stub.wait(timeout=30)
    finally:
        stub.kill()
        client.close()
    total = time.monotonic() - t0
    s = stub.summary or {}
    steps = round(ns.duration * ns.rate)
    loop = s.get("wall_time") or float("nan")
    print(json.dumps({
        "bench": "lockstep", "model": ns.model, "autopilot": ns.autopilot, "rate_hz": ns.rate,
        "sim_s": s.get("sim_time"), "wall_total_s": round(total, 3),
        "wall_stub_loop_s": loop, "steps_per_s": round(steps / loop, 1) if loop else None,
        "lockstep_misses": s.get("lockstep_misses"), "final_mode": s.get("final", {}).get("mode"),
        "exit_code": rc}))
    ok = rc == 0 and s.get("sim_time") == ns.duration
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Command line of the stub: ``python -m fxsitl [options]``.

Parses the options into a ``vehicle.Config``, binds the links, prints the ``ready`` JSON line,
runs, and prints the ``summary`` JSON line. Exit codes: 0 normal end (duration reached, or
SIGINT/SIGTERM), 1 any other error, 2 bad arguments (argparse), 3 crash (touchdown faster than
3 m/s while armed and not in a landing mode).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import traceback
from typing import Any, Sequence

from .autopilot import StartState
from .dynamics import G, Disturbance, RigidBodyParams
from .geo import DEFAULT_HOME, parse_home


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite: {text!r}")
    return v


def _nonneg(text: str) -> float:
    v = _finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0: {text!r}")
    return v


def _positive(text: str) -> float:
    v = _finite(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {text!r}")
    return v


def _fraction(text: str) -> float:
    v = _finite(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be within [0, 1]: {text!r}")
    return v


def _disturbance(text: str) -> Disturbance:
    try:
        return Disturbance.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _start(text: str) -> StartState:
    try:
        return StartState.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _home(text: str) -> tuple[float, float, float]:
    try:
        return parse_home(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _span(text: str) -> tuple[float, float]:
    a, sep, b = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError("use T0:T1 (simulated seconds)")
    t0, t1 = _nonneg(a), _nonneg(b)
    if t1 <= t0:
        raise argparse.ArgumentTypeError("T1 must be after T0")
    return t0, t1


def _sigma_tau(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError("use SIGMA,TAU")
    sigma, tau = _nonneg(parts[0]), _positive(parts[1])
    return sigma, tau


def _vec3(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError("use N,E,D")
    return _finite(parts[0]), _finite(parts[1]), _finite(parts[2])


def _gcs(text: str) -> str | None:
    return None if text == "none" else text


def _sysid(text: str) -> int:
    v = int(text)
    if not 1 <= v <= 255:
        raise argparse.ArgumentTypeError("system id must be 1..255")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m fxsitl",
        description="SITL vehicle stub for fxtrack: a PX4 or ArduPilot quadrotor over MAVLink.")
    a = p.add_argument
    a("--autopilot", choices=("px4", "ardupilot"), default="px4",
      help="autopilot behaviour to imitate (default px4)")
    a("--model", choices=("pointmass", "rigidbody"), default="pointmass",
      help="airframe model (default pointmass)")
    a("--lag", type=_nonneg, default=0.05, metavar="SECONDS",
      help="pointmass: first-order lag of the applied acceleration (default 0.05)")
    a("--drag", type=_nonneg, default=None, metavar="PI",
      help="pointmass: linear drag -PI v, 1/s (default 0.01 = the paper's airframe; 1.0 = "
           "PX4 SIH's airframe, as its recorded traces have it)")
    a("--mass", type=_positive, default=None, metavar="KG",
      help="vehicle mass (default 2.0 pointmass = the paper's m, 1.0 rigidbody = SIH)")
    a("--tilt-max", type=_positive, default=45.0, metavar="DEG",
      help="tilt limit of the thrust vector, like MPC_TILTMAX_AIR (default 45)")
    a("--max-thrust", type=_positive, default=2.0, metavar="RATIO",
      help="pointmass: maximum thrust as a multiple of hover thrust (default 2)")
    a("--disturbance", type=_disturbance, default=Disturbance(),
      metavar="none|paper|wind:N,E,D", help="external force (default none)")
    a("--pos-noise", type=_nonneg, default=0.0, metavar="SIGMA",
      help="std dev of published position noise, m (default 0)")
    a("--vel-noise", type=_nonneg, default=0.0, metavar="SIGMA",
      help="std dev of published velocity noise, m/s (default 0)")
    a("--pos-gm", type=_sigma_tau, default=None, metavar="SIGMA,TAU",
      help="Gauss-Markov (colored) position error per axis: std m, time constant s (TAU > 0)")
    a("--vel-gm", type=_sigma_tau, default=None, metavar="SIGMA,TAU",
      help="Gauss-Markov (colored) velocity error per axis: std m/s, time constant s")
    a("--pos-drift", type=_nonneg, default=0.0, metavar="SIGMA",
      help="random-walk position drift per axis, m per sqrt(s) (default 0)")
    a("--est-delay", type=_nonneg, default=0.0, metavar="SECONDS",
      help="published estimate = true state of t - SECONDS, stamped t (default 0)")
    a("--wind", type=_vec3, default=(0.0, 0.0, 0.0), metavar="N,E,D",
      help="mean wind velocity, m/s NED (default 0,0,0)")
    a("--gust", type=_nonneg, default=0.0, metavar="SIGMA_W",
      help="Dryden turbulence, vertical intensity m/s at the start altitude (default 0)")
    a("--wind-drag", type=_nonneg, default=0.5, metavar="D",
      help="pointmass: wind force per air speed, N per m/s (default 0.5; rigidbody uses "
           "its own drag)")
    a("--seed", type=int, default=1, help="seed of every random draw (default 1)")
    a("--drop", type=_fraction, default=0.0, metavar="FRACTION",
      help="offboard link: drop probability per datagram, both directions (default 0)")
    a("--latency-ms", type=_nonneg, default=0.0, metavar="MS",
      help="offboard link: delay per datagram, both directions, sim ms (default 0)")
    a("--jitter-ms", type=_nonneg, default=0.0, metavar="MS",
      help="offboard link: extra uniform 0..MS delay, order kept (default 0)")
    a("--rate", type=_positive, default=50.0, metavar="HZ",
      help="LOCAL_POSITION_NED rate = estimate period (default 50)")
    a("--lockstep", action="store_true",
      help="wait for a setpoint after each estimate before advancing the physics")
    a("--lockstep-timeout", type=_positive, default=0.2, metavar="SECONDS",
      help="wall-time wait per estimate in lockstep (default 0.2)")
    a("--speed", type=_positive, default=1.0, metavar="F",
      help="free-running speed as a multiple of real time (default 1)")
    a("--start", type=_start, default=StartState("airborne", (0.0, 0.0, -10.0)),
      metavar="airborne:N,E,D|landed:N,E", help="start state (default airborne:0,0,-10)")
    a("--home", type=_home, default=DEFAULT_HOME, metavar="LAT,LON,ALT",
      help="WGS84 position of the local NED origin, deg, deg, m AMSL (default PX4 SITL's "
           "47.397742,8.545594,488)")
    a("--duration", type=_nonneg, default=0.0, metavar="SECONDS",
      help="simulated seconds to run, 0 = until SIGINT/SIGTERM (default 0)")
    a("--truth", default=None, metavar="FILE", help="ground-truth CSV output")
    a("--events", default=None, metavar="FILE", help="protocol events JSON Lines output")
    a("--connection", default="udpout:127.0.0.1:14540", metavar="STRING",
      help="offboard link, pymavlink syntax (default udpout:127.0.0.1:14540)")
    a("--gcs", type=_gcs, default="udpout:127.0.0.1:14550", metavar="STRING",
      help="ground-station link, pymavlink syntax or none (default udpout:127.0.0.1:14550)")
    a("--sysid", type=_sysid, default=1, help="MAVLink system id (default 1); component 1")
    a("--takeover-at", type=_nonneg, default=None, metavar="T",
      help="pilot switches to POSCTL (PX4) / LOITER (ArduPilot) at T sim s")
    a("--blackout", type=_span, default=None, metavar="T0:T1",
      help="publish no LOCAL_POSITION_NED between T0 and T1 sim s")
    a("--hold-estimates-until", dest="hold_file", default=None, metavar="PATH",
      help="publish no LOCAL_POSITION_NED until PATH exists (an event trigger for tests); "
           "the held time outside --blackout is added to --duration")
    a("--nan-estimate-at", type=_nonneg, default=None, metavar="T",
      help="publish one LOCAL_POSITION_NED with NaN x and vx at T sim s")
    a("--reject-offboard", type=int, default=0, metavar="N",
      help="answer the first N OFFBOARD/GUIDED requests TEMPORARILY_REJECTED")
    a("--restart-at", type=_nonneg, default=None, metavar="T",
      help="autopilot reboots at T sim s: silent 2 s, time_boot_ms restarts at 0")
    a("--signing-key", default=None, metavar="FILE",
      help="32-byte raw MAVLink 2 signing key: sign outgoing, require signed incoming")
    a("--allow-unsigned", action="store_true",
      help="with --signing-key: also accept unsigned incoming frames")
    return p


def parse_config(argv: Sequence[str] | None) -> Any:
    """Parse ``argv`` into a ``vehicle.Config`` (argparse exits with 2 on bad arguments).

    Everything is checked before pymavlink is imported, so a bad command line fails fast."""
    parser = build_parser()
    ns = parser.parse_args(argv)
    if ns.reject_offboard < 0:
        parser.error("--reject-offboard must be >= 0")
    if ns.tilt_max >= 90.0:
        parser.error("--tilt-max must be below 90 degrees")
    if ns.max_thrust <= 1.0:
        parser.error("--max-thrust must exceed 1 (the vehicle must be able to hover)")
    if ns.model == "rigidbody":
        mass = ns.mass if ns.mass is not None else 1.0
        rp = RigidBodyParams(mass=mass)
        if mass * G >= 4.0 * rp.thrust_max:
            parser.error(f"--mass {mass} kg cannot hover on 4 x {rp.thrust_max} N rotors")
    key = None
    if ns.signing_key is not None:
        try:
            with open(ns.signing_key, "rb") as fh:
                key = fh.read()
        except OSError as e:
            parser.error(f"--signing-key: {e}")
        if len(key) != 32:
            parser.error(f"--signing-key must hold exactly 32 bytes, not {len(key)}")
    elif ns.allow_unsigned:
        parser.error("--allow-unsigned needs --signing-key")
    from .vehicle import Config  # deferred: imports pymavlink

    return Config(
        autopilot=ns.autopilot, model=ns.model, lag=ns.lag, mass=ns.mass, drag=ns.drag,
        tilt_max_deg=ns.tilt_max, max_thrust=ns.max_thrust, disturbance=ns.disturbance,
        pos_noise=ns.pos_noise, vel_noise=ns.vel_noise, seed=ns.seed, drop=ns.drop,
        latency_ms=ns.latency_ms, jitter_ms=ns.jitter_ms, rate=ns.rate, lockstep=ns.lockstep,
        lockstep_timeout=ns.lockstep_timeout, speed=ns.speed, start=ns.start,
        duration=ns.duration, truth=ns.truth, events=ns.events, connection=ns.connection,
        gcs=ns.gcs, sysid=ns.sysid, takeover_at=ns.takeover_at, blackout=ns.blackout,
        hold_file=ns.hold_file,
        nan_estimate_at=ns.nan_estimate_at, reject_offboard=ns.reject_offboard,
        restart_at=ns.restart_at, signing_key=key, allow_unsigned=ns.allow_unsigned,
        pos_gm=ns.pos_gm, vel_gm=ns.vel_gm, pos_drift=ns.pos_drift, est_delay=ns.est_delay,
        wind=ns.wind, gust=ns.gust, wind_drag=ns.wind_drag, home=ns.home)


def _emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the stub; returns the exit code."""
    cfg = parse_config(argv)
    from .vehicle import EXIT_ERROR, Vehicle

    try:
        vehicle = Vehicle(cfg)
    except Exception as e:  # noqa: BLE001 - reported, exit code 1
        sys.stderr.write(f"fxsitl: cannot start: {e}\n")
        return EXIT_ERROR

    def on_signal(signum: int, _frame: Any) -> None:
        vehicle.stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    _emit({"event": "ready", "link_port": vehicle.link_port, "gcs_port": vehicle.gcs_port})
    code = EXIT_ERROR
    try:
        code = vehicle.run()
    except Exception:  # noqa: BLE001 - any unexpected failure is exit code 1, with a trace
        traceback.print_exc(file=sys.stderr)
        code = EXIT_ERROR
    finally:
        try:
            vehicle.close()
        finally:
            _emit(vehicle.summary(code))
    return code

"""MAVSDK's own example flows against the stub, run with the interop venv's interpreter.

``python mavsdk_flows.py --url udpout://127.0.0.1:PORT --autopilot px4|ardupilot --flow F``
connects MAVSDK (the ``mavsdk`` PyPI package, MAVSDK's C++ core through ctypes) to a running
stub and walks the logic of MAVSDK's examples (py/mavsdk/examples/asyncio in
github.com/mavlink/MAVSDK): ``telemetry`` (wait for health_all_ok and home), ``takeoff_and_land``
and ``offboard_position_ned``. Every observation is printed as one JSON line; the last line is
``{"flow": F, "ok": true}`` on success. Any failure raises (exit code 1) with the reason; every
wait has a wall-clock timeout, so nothing hangs.

Deviations from the examples, each because the stub (not MAVSDK) is simpler:
  * offboard: the stub's PX4 wants >= 1 s of setpoint stream before OFFBOARD (real PX4 takes
    one recent setpoint), so the flow streams the initial setpoint for 1.5 s before start();
  * offboard on ArduPilot: GUIDED setpoints do nothing on the ground (as in ArduCopter), so the
    flow takes off with Action first.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from typing import Any, AsyncIterator, Callable

try:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
except ImportError as e:  # fail loudly: run with the interop venv (see test_mavsdk.py)
    raise SystemExit(f"mavsdk is not installed in {sys.executable}: pip install -r "
                     f"sitl/requirements-interop.txt ({e})") from e

WAIT = 30.0  # s wall, per wait


def say(**obj: Any) -> None:
    print(json.dumps(obj), flush=True)


async def first(gen: AsyncIterator[Any], cond: Callable[[Any], bool], what: str,
                timeout: float = WAIT) -> Any:
    """The first item of ``gen`` satisfying ``cond``, or TimeoutError naming ``what``."""
    async def scan() -> Any:
        async for item in gen:
            if cond(item):
                return item
        raise RuntimeError(f"stream ended before {what}")
    try:
        return await asyncio.wait_for(scan(), timeout)
    except asyncio.TimeoutError:
        raise TimeoutError(f"no {what} within {timeout} s") from None
    finally:
        await gen.aclose()


async def wait_ready(tel: Any) -> None:
    """The telemetry example's wait: health_all_ok, then a home position."""
    await first(tel.subscribe_health_all_ok(), bool, "health_all_ok")
    h = await tel.health()
    say(health={k: bool(v) for k, v in vars(h).items()})
    home = await first(tel.subscribe_home(), lambda p: p.latitude_deg != 0.0, "home position")
    say(home=[home.latitude_deg, home.longitude_deg, home.absolute_altitude_m,
              home.relative_altitude_m])


async def telemetry_flow(tel: Any, ap: str) -> None:
    await wait_ready(tel)
    pos = await first(tel.subscribe_position(), lambda p: p.latitude_deg != 0.0, "position")
    say(position=[pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m,
                  pos.relative_altitude_m])
    gps = await first(tel.subscribe_gps_info(), lambda g: g.num_satellites > 0, "gps info")
    say(gps=[gps.num_satellites, int(gps.fix_type.value)])
    bat = await first(tel.subscribe_battery(), lambda b: b.voltage_v > 0.0, "battery")
    say(battery=[bat.voltage_v, bat.remaining_percent])
    ls = await first(tel.subscribe_landed_state(), lambda s: True, "landed state")
    say(landed_state=ls.name)
    say(in_air=await tel.in_air())
    att = await first(tel.subscribe_attitude_euler(), lambda a: True, "attitude")
    say(attitude=[att.roll_deg, att.pitch_deg, att.yaw_deg])


async def takeoff_and_land_flow(tel: Any, action: Any, ap: str) -> None:
    await wait_ready(tel)
    say(takeoff_alt=await action.get_takeoff_altitude())
    try:
        say(rtl_alt=await action.get_return_to_launch_altitude())
    except ActionError as e:
        # MAVSDK asks for PX4's RTL_RETURN_ALT on every autopilot; ArduPilot has none.
        say(rtl_alt_error=getattr(e.result, "name", str(e)))
    await action.set_takeoff_altitude(4.0)
    say(takeoff_alt_set=await action.get_takeoff_altitude())
    states: list[str] = []

    async def watch() -> None:
        async for s in tel.subscribe_landed_state():
            if not states or states[-1] != s.name:
                states.append(s.name)
    watcher = asyncio.ensure_future(watch())
    await action.arm()
    say(armed=True)
    await action.takeoff()
    await first(tel.subscribe_in_air(), bool, "in_air")
    say(in_air=True)
    top = await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 3.7,
                      "takeoff altitude")
    say(climbed_to=top.relative_altitude_m)
    await asyncio.sleep(2.0)  # the example's "Flying for 2 seconds"
    await action.land()
    await first(tel.subscribe_in_air(), lambda a: not a, "landed (in_air false)")
    await first(tel.subscribe_armed(), lambda a: not a, "auto-disarm after landing")
    watcher.cancel()
    say(landed_states=states)


async def offboard_flow(tel: Any, action: Any, offboard: Any, ap: str) -> None:
    await wait_ready(tel)
    await action.arm()
    if ap == "ardupilot":
        await action.set_takeoff_altitude(3.0)
        await action.takeoff()
        await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.8, "takeoff")
    await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0 if ap == "px4" else -3.0, 0.0))
    await asyncio.sleep(1.5)  # see the module docstring
    await offboard.start()
    say(offboard_active=await offboard.is_active())
    await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -5.0, 0.0))
    await first(tel.subscribe_position_velocity_ned(),
                lambda p: abs(p.position.down_m + 5.0) < 0.3, "5 m up")
    await offboard.set_position_ned(PositionNedYaw(5.0, 0.0, -5.0, 90.0))
    pv = await first(tel.subscribe_position_velocity_ned(),
                     lambda p: abs(p.position.north_m - 5.0) < 0.3
                     and abs(p.position.down_m + 5.0) < 0.3, "5 m north")
    say(reached=[pv.position.north_m, pv.position.east_m, pv.position.down_m])
    hdg = await first(tel.subscribe_heading(), lambda h: abs(h.heading_deg - 90.0) < 5.0,
                      "heading 90")
    say(heading=hdg.heading_deg)
    await offboard.stop()
    await action.land()
    await first(tel.subscribe_in_air(), lambda a: not a, "landed (in_air false)")
    say(landed=True)


async def main(url: str, ap: str, flow: str) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mavsdk = Mavsdk(config)
    try:
        await mavsdk.add_any_connection(url)
        drone = await mavsdk.first_autopilot(timeout_s=WAIT)
        if drone is None:
            raise TimeoutError(f"no autopilot on {url} within {WAIT} s")
        say(autopilot=str(await drone.autopilot_type()))
        tel, action = TelemetryAsync(drone), ActionAsync(drone)
        if flow == "telemetry":
            await telemetry_flow(tel, ap)
        elif flow == "takeoff_and_land":
            await takeoff_and_land_flow(tel, action, ap)
        else:
            await offboard_flow(tel, action, OffboardAsync(drone), ap)
        say(flow=flow, ok=True)
    finally:
        mavsdk.destroy()


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", required=True)
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), required=True)
    p.add_argument("--flow", choices=("telemetry", "takeoff_and_land", "offboard_position_ned"),
                   required=True)
    a = p.parse_args()
    asyncio.run(main(a.url, a.autopilot, a.flow))

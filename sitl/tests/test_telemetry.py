"""Pure parts of the status telemetry: --home parsing, the NED -> WGS84 projection, the
battery model and the SYS_STATUS bits (no sockets)."""

from __future__ import annotations

import math

import pytest

from fxsitl.cli import parse_config
from fxsitl.geo import DEFAULT_HOME, EARTH_RADIUS, ned_to_geo, parse_home
from fxsitl.telemetry import (CAPACITY_MAH, CURRENT_ARMED_A, PREARM_BIT, SENSOR_BITS, Telemetry)


@pytest.mark.parametrize("text", ["47,8", "47,8,488,1", "a,8,488", "nan,8,488", "95,8,488",
                                  "47,181,488", "47,8,20000", "47,8,inf", ""])
def test_bad_home_is_refused_with_a_reason(text: str) -> None:
    with pytest.raises(ValueError, match="home"):
        parse_home(text)


@pytest.mark.parametrize("argv", [["--home", "47,8"], ["--home=-95,8,0"]])
def test_bad_home_exits_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        parse_config(argv)
    assert e.value.code == 2 and "--home" in capsys.readouterr().err


def test_home_option_default_and_negative() -> None:
    assert parse_config([]).home == DEFAULT_HOME == (47.397742, 8.545594, 488.0)
    assert parse_config(["--home=-35.363261,149.16523,584"]).home == (-35.363261, 149.16523,
                                                                      584.0)


def test_ned_to_geo_flat_earth() -> None:
    o = (47.0, 8.0, 500.0)
    g = ned_to_geo(o, 0.0, 0.0, 0.0)
    assert (g.lat_e7, g.lon_e7, g.alt_mm) == (470000000, 80000000, 500000)
    north = ned_to_geo(o, 1000.0, 0.0, -10.0)
    assert north.lat - 47.0 == pytest.approx(math.degrees(1000.0 / EARTH_RADIUS))
    assert north.lon == 8.0 and north.alt == 510.0
    east = ned_to_geo(o, 0.0, 1000.0, 0.0)
    # A metre east is longer in degrees away from the equator.
    assert east.lon - 8.0 == pytest.approx((north.lat - 47.0) / math.cos(math.radians(47.0)))
    assert ned_to_geo((0.0, 179.9999, 0.0), 0.0, 100.0, 0.0).lon < -179.99  # wraps


def test_battery_drains_while_armed_only() -> None:
    t = Telemetry(DEFAULT_HOME, (0.0, 0.0), ardupilot=False)
    t.advance(0.0, armed=False)
    t.advance(100.0, armed=True)        # 100 s disarmed at 0.3 A
    idle = t.consumed_mah
    assert idle == pytest.approx(0.3 * 100 / 3.6)
    t.advance(700.0, armed=True)        # 600 s armed
    assert t.consumed_mah - idle == pytest.approx(CURRENT_ARMED_A * 600 / 3.6)
    assert t.remaining == round(100 * (1 - t.consumed_mah / CAPACITY_MAH))
    assert t.cell_mv() < 4200


def test_sys_status_bits_and_low_battery() -> None:
    t = Telemetry(DEFAULT_HOME, (3.0, 4.0), ardupilot=True)
    m = t.sys_status(prearm_ok=True)
    assert m.onboard_control_sensors_present == SENSOR_BITS | PREARM_BIT
    assert m.onboard_control_sensors_health == SENSOR_BITS | PREARM_BIT
    assert not t.sys_status(prearm_ok=False).onboard_control_sensors_health & PREARM_BIT
    t.consumed_mah = 0.9 * CAPACITY_MAH
    low = t.sys_status(prearm_ok=True)
    assert low.battery_remaining == 10
    assert not low.onboard_control_sensors_health & (1 << 25)   # BATTERY unhealthy
    # Home is the start point on the ground.
    h = t.home_position(0)
    assert (h.x, h.y, h.z) == (3.0, 4.0, 0.0)
    assert h.altitude == 488000

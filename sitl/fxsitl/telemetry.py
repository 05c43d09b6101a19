"""What a ground station or MAVSDK expects of a healthy autopilot: the status telemetry.

The stub's control traffic (LOCAL_POSITION_NED, ATTITUDE, HEARTBEAT) lives in vehicle.py; this
module adds the rest of what PX4 and ArduCopter publish by default and what MAVSDK's telemetry
and action plugins, MAVProxy and QGroundControl read before they call a vehicle ready:

  SYS_STATUS (1)           sensors present/enabled/healthy, pre-arm check, battery summary
  GPS_RAW_INT (24)         a 3D fix with 12 satellites at the simulated position
  GLOBAL_POSITION_INT (33) the simulated position in WGS84 (flat earth around ``--home``)
  BATTERY_STATUS (147)     a 4S 5 Ah LiPo drained by a constant current while armed
  HOME_POSITION (242)      home = the start point on the ground, in WGS84 and local NED
  EXTENDED_SYS_STATE (245) landed state: ON_GROUND / TAKEOFF / IN_AIR / LANDING
  AUTOPILOT_VERSION (148)  only on request by default (built in vehicle.py)

Rates follow PX4's "normal" MAVLink mode (PX4-Autopilot src/modules/mavlink/mavlink_main.cpp,
``Mavlink::configure_streams_to_default``: SYS_STATUS 1 Hz, EXTENDED_SYS_STATE 1 Hz,
GLOBAL_POSITION_INT 5 Hz, GPS_RAW_INT 1 Hz, HOME_POSITION 0.5 Hz, BATTERY_STATUS 0.5 Hz) for
both personalities, and run on simulated time like every other stream of the stub, so a
lockstep run is not slowed down by them. Pure apart from the pymavlink message classes.
"""

from __future__ import annotations

import math
from typing import Any

from .geo import ned_to_geo
from .link import mavlink

MSG_HEARTBEAT = 0
MSG_SYS_STATUS = 1
MSG_GPS_RAW_INT = 24
MSG_ATTITUDE = 30
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_BATTERY_STATUS = 147
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245

#: Streams at the estimate period (their interval 0 = back to the estimate period).
ESTIMATE_STREAMS = (MSG_LOCAL_POSITION_NED, MSG_ATTITUDE)

#: Status streams and their default interval (us); -1 = off unless a client enables it.
#: PX4 mavlink_main.cpp (normal mode) rates; AUTOPILOT_VERSION is on request only there too.
STATUS_STREAMS: dict[int, int] = {
    MSG_SYS_STATUS: 1_000_000,
    MSG_EXTENDED_SYS_STATE: 1_000_000,
    MSG_GLOBAL_POSITION_INT: 200_000,
    MSG_GPS_RAW_INT: 1_000_000,
    MSG_HOME_POSITION: 2_000_000,
    MSG_BATTERY_STATUS: 2_000_000,
    MSG_AUTOPILOT_VERSION: -1,
}

# MAV_LANDED_STATE
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4

# MAV_SYS_STATUS_SENSOR bits reported by both personalities.
SENSOR_BITS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
               | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
               | mavlink.MAV_SYS_STATUS_SENSOR_GPS
               | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
               | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
               | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
               | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
               | mavlink.MAV_SYS_STATUS_AHRS
               | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK

# Battery model: 4 cells, 5000 mAh, 15 A armed (about 20 min of hover), 0.3 A disarmed.
CELLS = 4
CAPACITY_MAH = 5000.0
CURRENT_ARMED_A = 15.0
CURRENT_IDLE_A = 0.3
CELL_FULL_V, CELL_EMPTY_V = 4.2, 3.5
BATTERY_LOW_PERCENT = 15
UINT16_MAX = 65535
INT16_MAX = 32767


def _cdeg(rad: float) -> int:
    """Heading in centidegrees 0..35999."""
    return int(round(math.degrees(rad) * 100.0)) % 36000


def _clamp_i16(v: float) -> int:
    return max(-INT16_MAX, min(INT16_MAX, int(round(v))))


class Telemetry:
    """Builds the status messages from the simulated state; keeps the battery's charge.

    ``origin`` is the WGS84 position of the local NED origin (``--home``); home is the
    start point on the ground (N, E of ``--start``, D = 0)."""

    def __init__(self, origin: tuple[float, float, float], home_ne: tuple[float, float],
                 ardupilot: bool) -> None:
        self.origin = origin
        self.home_local = (home_ne[0], home_ne[1], 0.0)
        self.home = ned_to_geo(origin, *self.home_local)
        self.ardupilot = ardupilot
        self.consumed_mah = 0.0
        self.last_t: float | None = None
        self.armed = False

    # -- battery ----------------------------------------------------------------------------

    def advance(self, now: float, armed: bool) -> None:
        """Integrate the battery drain up to ``now`` (sim s) with the state held since."""
        if self.last_t is not None and now > self.last_t:
            current = CURRENT_ARMED_A if self.armed else CURRENT_IDLE_A
            self.consumed_mah += current * (now - self.last_t) / 3.6
        self.last_t = now
        self.armed = armed

    @property
    def remaining(self) -> int:
        """Remaining charge, percent 0..100."""
        return max(0, min(100, int(round(100.0 * (1.0 - self.consumed_mah / CAPACITY_MAH)))))

    @property
    def current_a(self) -> float:
        return CURRENT_ARMED_A if self.armed else CURRENT_IDLE_A

    def cell_mv(self) -> int:
        frac = max(0.0, 1.0 - self.consumed_mah / CAPACITY_MAH)
        return int(round(1000.0 * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * frac)))

    # -- messages ---------------------------------------------------------------------------

    def sys_status(self, prearm_ok: bool) -> Any:
        """SYS_STATUS as PX4 (src/modules/mavlink/streams/SYS_STATUS.hpp) and ArduPilot
        (libraries/GCS_MAVLink/GCS_Common.cpp, send_sys_status) send it: every simulated
        sensor present, enabled and healthy; PREARM_CHECK healthy while arming would pass.
        MAVSDK (src/mavsdk/plugins/telemetry/telemetry_impl.cpp, process_sys_status) takes
        gyro/accel/mag calibration from the health bits, local and global position from
        GPS present+healthy and is_armable from PREARM_CHECK health; home from
        HOME_POSITION."""
        present = SENSOR_BITS | PREARM_BIT
        health = SENSOR_BITS
        if self.remaining < BATTERY_LOW_PERCENT:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if prearm_ok:
            health |= PREARM_BIT
        return mavlink.MAVLink_sys_status_message(
            present, present, health, 250, CELLS * self.cell_mv(),
            _clamp_i16(self.current_a * 100.0), self.remaining, 0, 0, 0, 0, 0, 0)

    def extended_sys_state(self, landed_state: int) -> Any:
        """EXTENDED_SYS_STATE: PX4 streams/EXTENDED_SYS_STATE.hpp (land detector, TAKEOFF /
        LANDING from the navigation state), ArduCopter GCS_Mavlink.cpp
        GCS_MAVLINK_Copter::landed_state (land_complete, is_landing, is_taking_off). Not a
        VTOL: vtol_state UNDEFINED, which MAVSDK's action plugin reads as "no transition"."""
        return mavlink.MAVLink_extended_sys_state_message(0, landed_state)

    def global_position_int(self, tb_ms: int, pos: tuple[float, float, float],
                            vel: tuple[float, float, float], yaw: float) -> Any:
        """GLOBAL_POSITION_INT (PX4 streams/GLOBAL_POSITION_INT.hpp, ArduPilot GCS_Common.cpp
        send_global_position_int): degE7, mm AMSL, mm above home, cm/s NED, heading cdeg."""
        g = ned_to_geo(self.origin, *pos)
        rel_mm = int(round((self.home_local[2] - pos[2]) * 1000.0))
        return mavlink.MAVLink_global_position_int_message(
            tb_ms, g.lat_e7, g.lon_e7, g.alt_mm, rel_mm, _clamp_i16(vel[0] * 100.0),
            _clamp_i16(vel[1] * 100.0), _clamp_i16(vel[2] * 100.0), _cdeg(yaw))

    def gps_raw_int(self, t_us: int, pos: tuple[float, float, float],
                    vel: tuple[float, float, float]) -> Any:
        """GPS_RAW_INT (PX4 streams/GPS_RAW_INT.hpp, ArduPilot AP_GPS.cpp send_mavlink_gps_raw):
        a 3D fix, 12 satellites, HDOP 0.8 (older MAVSDK wanted fix >= 3 and >= 8 satellites
        for position health); course over ground unknown (UINT16_MAX) below 0.5 m/s."""
        g = ned_to_geo(self.origin, *pos)
        speed = math.hypot(vel[0], vel[1])
        cog = _cdeg(math.atan2(vel[1], vel[0])) if speed >= 0.5 else UINT16_MAX
        return mavlink.MAVLink_gps_raw_int_message(
            t_us, 3, g.lat_e7, g.lon_e7, g.alt_mm, 80, 120, min(UINT16_MAX - 1,
                                                                int(round(speed * 100.0))),
            cog, 12, g.alt_mm, 500, 800, 200, 0, 0)

    def home_position(self, t_us: int) -> Any:
        """HOME_POSITION (PX4 streams/HOME_POSITION.hpp, ArduPilot GCS_Common.cpp
        send_home_position): WGS84 plus the local NED home, identity orientation."""
        h, loc = self.home, self.home_local
        return mavlink.MAVLink_home_position_message(
            h.lat_e7, h.lon_e7, h.alt_mm, loc[0], loc[1], loc[2], [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, t_us)

    def battery_status(self) -> Any:
        """BATTERY_STATUS (PX4 streams/BATTERY_STATUS.hpp, ArduPilot AP_BattMonitor via
        GCS_Common.cpp send_battery_status): per-cell mV, unused cells UINT16_MAX (MAVSDK
        sums the cells up to the first UINT16_MAX), cA, mAh, percent."""
        cells = [self.cell_mv()] * CELLS + [UINT16_MAX] * (10 - CELLS)
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, INT16_MAX,
            cells, _clamp_i16(self.current_a * 100.0), int(round(self.consumed_mah)), -1,
            self.remaining, 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK)

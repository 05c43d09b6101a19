"""Sans-IO autopilot logic: setpoint decoding, PX4/ArduPilot state machines fed with time,
parameter encodings and the position controller. No sockets, no clock."""

from __future__ import annotations

import math
import struct

import pytest

from fxsitl.ardupilot import ArduCopter
from fxsitl.autopilot import (ACCEPTED, DENIED, FAILED, TEMPORARILY_REJECTED, UNSUPPORTED,
                              CommandMsg, Estimate, SetpointMsg, StartState, Target,
                              decode_setpoint)
from fxsitl.dynamics import MOTORS_ACCEL, MOTORS_IDLE, MOTORS_OFF
from fxsitl.params import BYTEWISE, C_CAST, INT32, REAL32, ParamSpec, ParamTable
from fxsitl.poscontrol import BrakeHold, PositionController, Targets
from fxsitl.px4 import Px4, custom_mode_of

HOVER = Estimate((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, False)
GROUND = Estimate((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, True)
AIRBORNE = StartState("airborne", (0.0, 0.0, -10.0))
LANDED = StartState("landed", (0.0, 0.0, 0.0))


def sp(mask: int = 0x0C3F, frame: int = 1, acc: tuple[float, float, float] = (1.0, 2.0, 3.0),
       pos: tuple[float, float, float] = (4.0, 5.0, 6.0),
       vel: tuple[float, float, float] = (7.0, 8.0, 9.0), yaw: float = 0.0) -> SetpointMsg:
    return SetpointMsg(1, 1, frame, mask, pos, vel, acc, yaw, 0.0)


def cmd(command: int, *params: float) -> CommandMsg:
    p = tuple(list(params) + [0.0] * (7 - len(params)))
    return CommandMsg(command, p, 1, 191)  # type: ignore[arg-type]


# -- decoding --------------------------------------------------------------------------------


def test_accel_only_mask_decodes_to_acceleration_target() -> None:
    t = decode_setpoint(sp(), HOVER, group_rule=False)
    assert isinstance(t, Target)
    assert t.accel_only and t.acc == (1.0, 2.0, 3.0) and t.pos == (None, None, None)
    assert t.yaw is None and t.yaw_rate is None


@pytest.mark.parametrize("msg,reason", [
    (sp(frame=0), "frame"),                         # MAV_FRAME_GLOBAL
    (sp(frame=6), "frame"),                         # GLOBAL_RELATIVE_ALT_INT
    (sp(mask=0x0DFF), "all_ignored"),               # everything ignored except yaw
    (sp(mask=0x0FFF), "all_ignored"),
    (sp(mask=0x0C3F | 512), "force_set"),
    (sp(acc=(math.nan, 0.0, 0.0)), "nan"),
    (sp(acc=(0.0, math.inf, 0.0)), "nan"),
    (sp(mask=0x0C3F & ~1024, yaw=math.nan), "nan"),
    (sp(mask=0x0C3F | 256), "axis_unset"),          # z acceleration ignored, nothing else
])
def test_px4_rejections(msg: SetpointMsg, reason: str) -> None:
    assert decode_setpoint(msg, HOVER, group_rule=False) == reason


def test_nan_in_ignored_field_is_fine() -> None:
    msg = sp(pos=(math.nan, math.nan, math.nan), vel=(math.nan, math.nan, math.nan))
    assert isinstance(decode_setpoint(msg, HOVER, group_rule=False), Target)


def test_ardupilot_group_rule_ignores_mixed_groups() -> None:
    # Acceleration group with its x bit set -> acceleration group unused; position group used.
    mask = 0b0000_0111_1000 | 64  # vel ignored, acc x ignored, pos used
    t = decode_setpoint(sp(mask=mask), HOVER, group_rule=True)
    assert isinstance(t, Target)
    assert t.pos == (4.0, 5.0, 6.0) and t.acc == (None, None, None)
    # PX4 would take the same mask per field: ay, az used.
    t2 = decode_setpoint(sp(mask=mask), HOVER, group_rule=False)
    assert isinstance(t2, Target) and t2.acc == (None, 2.0, 3.0)
    # Only a mixed group and nothing else: nothing usable.
    assert decode_setpoint(sp(mask=0x0C3F | 64), HOVER, group_rule=True) == "all_ignored"


def test_body_frames_rotate_by_heading() -> None:
    est = Estimate((10.0, 20.0, -5.0), (0, 0, 0), (0, 0, 0), math.pi / 2, False)
    t = decode_setpoint(sp(frame=8, acc=(1.0, 0.0, 0.5)), est, group_rule=False)
    assert isinstance(t, Target)
    assert t.acc == pytest.approx((0.0, 1.0, 0.5))  # forward = east when facing east
    t = decode_setpoint(sp(frame=7, mask=0x0DF8, pos=(1.0, 2.0, 3.0)), est, group_rule=False)
    assert isinstance(t, Target) and t.pos == pytest.approx((11.0, 22.0, -2.0))


# -- PX4 -------------------------------------------------------------------------------------


def stream(ap: Px4 | ArduCopter, t0: float, t1: float, period: float = 0.02,
           msg: SetpointMsg | None = None, est: Estimate = HOVER) -> float:
    t = t0
    while t < t1 - 1e-9:
        ap.tick(t, est)
        ap.handle_setpoint(msg or sp(acc=(0.0, 0.0, 0.0)), t, est)
        t = round(t + period, 9)
    return t


def test_px4_offboard_needs_one_second_of_stream() -> None:
    ap = Px4(AIRBORNE)
    assert ap.mode == "HOLD" and ap.armed
    assert ap.handle_command(cmd(176, 1, 6, 0), 0.0, HOVER) == TEMPORARILY_REJECTED
    assert any("Offboard" in txt for _, txt in ap.drain().texts)
    t = stream(ap, 0.0, 0.98)
    assert ap.handle_command(cmd(176, 1, 6, 0), 0.96, HOVER) == TEMPORARILY_REJECTED
    t = stream(ap, t, 1.02)
    assert ap.handle_command(cmd(176, 1, 6, 0), 1.0, HOVER) == ACCEPTED
    assert ap.mode == "OFFBOARD"
    assert ap.heartbeat()[3] == 0x00060000 and ap.drain().heartbeat_now


def test_px4_stream_gap_restarts_the_one_second() -> None:
    ap = Px4(AIRBORNE)
    stream(ap, 0.0, 2.0)
    stream(ap, 2.6, 3.0)  # gap of 0.6 s > 0.5 s
    assert ap.handle_command(cmd(176, 1, 6, 0), 3.0, HOVER) == TEMPORARILY_REJECTED


def test_px4_rejected_setpoints_are_no_proof_of_life() -> None:
    ap = Px4(AIRBORNE)
    stream(ap, 0.0, 1.5, msg=sp(frame=0))
    assert ap.counters.setpoints_rejected == 75 and ap.counters.setpoints_accepted == 0
    assert ap.handle_command(cmd(176, 1, 6, 0), 1.5, HOVER) == TEMPORARILY_REJECTED


@pytest.mark.parametrize("action,mode", [(5, "HOLD"), (4, "LAND"), (0, "POSCTL")])
def test_px4_offboard_loss_action(action: int, mode: str) -> None:
    ap = Px4(AIRBORNE)
    assert ap.params.set("COM_OBL_RC_ACT", action)
    t = stream(ap, 0.0, 1.2)
    assert ap.handle_command(cmd(176, 1, 6, 0), t, HOVER) == ACCEPTED
    last = stream(ap, t, 3.0) - 0.02
    fired = None
    tt = last
    while fired is None and tt < last + 3:
        tt = round(tt + 0.02, 9)
        ap.tick(tt, HOVER)
        if ap.mode != "OFFBOARD":
            fired = tt
    assert fired is not None and ap.mode == mode
    assert 1.0 < fired - last <= 1.0 + 0.02 + 1e-9
    ev = [e for e in ap.drain().events if e["event"] == "mode"][-1]
    assert ev["reason"] == "offboard_loss" and ev["to"] == mode


def test_px4_com_of_loss_t_changes_the_failsafe() -> None:
    ap = Px4(AIRBORNE)
    assert ap.params.set("COM_OF_LOSS_T", 0.3)
    last = stream(ap, 0.0, 1.2) - 0.02
    ap.handle_command(cmd(176, 1, 6, 0), last, HOVER)
    ap.tick(last + 0.29, HOVER)
    assert ap.mode == "OFFBOARD"
    ap.tick(last + 0.31, HOVER)
    assert ap.mode == "HOLD"


def test_px4_arming_rules_and_preflight_disarm() -> None:
    ap = Px4(LANDED)
    assert not ap.armed and ap.mode == "POSCTL"
    assert ap.heartbeat()[2] & 128 == 0 and ap.heartbeat()[4] == 3
    assert ap.handle_command(cmd(400, 1), 0.5, GROUND) == ACCEPTED and ap.armed
    assert ap.heartbeat()[2] & 128 and ap.heartbeat()[4] == 4
    for k in range(1, 526):
        ap.tick(0.5 + k * 0.02, GROUND)
    assert not ap.armed
    assert [e["reason"] for e in ap.drain().events if e["event"] == "disarm"] == ["auto_disarm"]


def test_px4_force_only_disarms() -> None:
    ap = Px4(AIRBORNE)
    assert ap.handle_command(cmd(400, 0), 0.0, HOVER) == TEMPORARILY_REJECTED and ap.armed
    assert ap.handle_command(cmd(400, 0, 21196), 0.0, HOVER) == ACCEPTED and not ap.armed
    ap2 = Px4(LANDED)
    ap2.failsafe = True
    assert ap2.handle_command(cmd(400, 1, 21196), 0.0, GROUND) == TEMPORARILY_REJECTED


def test_px4_unknown_and_unsimulated() -> None:
    ap = Px4(AIRBORNE)
    assert ap.handle_command(cmd(31000), 0.0, HOVER) == UNSUPPORTED
    assert ap.handle_command(cmd(176, 1, 2, 0), 0.0, HOVER) == DENIED  # ALTCTL
    assert ap.handle_command(cmd(176, 0, 6, 0), 0.0, HOVER) == DENIED  # no custom flag


def test_px4_custom_mode_encoding() -> None:
    assert custom_mode_of("OFFBOARD") == 0x00060000
    assert custom_mode_of("HOLD") == 0x03040000
    assert custom_mode_of("LAND") == 0x06040000
    assert custom_mode_of("POSCTL") == 0x00030000
    assert custom_mode_of("TAKEOFF") == 0x02040000


def test_px4_commands_motors_by_state() -> None:
    ap = Px4(LANDED)
    assert ap.control(0.0, GROUND, 0.02).motors == MOTORS_OFF
    ap.handle_command(cmd(400, 1), 0.0, GROUND)
    assert ap.control(0.0, GROUND, 0.02).motors == MOTORS_IDLE
    ap.handle_command(cmd(22), 0.0, GROUND)
    c = ap.control(0.0, GROUND, 0.02)
    assert ap.mode == "TAKEOFF" and c.motors == MOTORS_ACCEL and c.accel[2] < 0


# -- ArduPilot -------------------------------------------------------------------------------


def test_ardupilot_guided_timeout_brakes_without_mode_change() -> None:
    ap = ArduCopter(AIRBORNE)
    assert ap.mode == "LOITER" and ap.heartbeat()[3] == 5
    assert ap.handle_command(cmd(176, 1, 4), 0.0, HOVER) == ACCEPTED
    t = stream(ap, 0.0, 1.0, msg=sp(acc=(1.0, 0.0, 0.0)))
    assert ap.offboard_active(t)
    ap.tick(t - 0.02 + 3.0, HOVER)
    assert not ap.guid_timed_out
    ap.tick(t - 0.02 + 3.02, HOVER)
    assert ap.guid_timed_out and ap.mode == "GUIDED" and not ap.offboard_active(t + 3.1)
    assert any(e["event"] == "guid_timeout" for e in ap.drain().events)
    moving = Estimate((5.0, 0.0, -10.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, False)
    assert ap.control(t + 3.1, moving, 0.02).accel[0] < -1.0  # braking


def test_ardupilot_ground_takeoff_sequence() -> None:
    ap = ArduCopter(LANDED)
    assert ap.mode == "STABILIZE" and not ap.armed
    assert ap.handle_command(cmd(22, 0, 0, 0, 0, 0, 0, 5.0), 0.0, GROUND) == FAILED
    ap.handle_command(cmd(176, 1, 4), 0.0, GROUND)
    assert ap.handle_command(cmd(400, 1, 2989), 0.0, GROUND) == ACCEPTED
    ap.handle_setpoint(sp(acc=(0.0, 0.0, -3.0)), 0.1, GROUND)
    assert ap.control(0.1, GROUND, 0.02).motors == MOTORS_IDLE  # accel on the ground: nothing
    assert ap.handle_command(cmd(22, 0, 0, 0, 0, 0, 0, 5.0), 0.2, GROUND) == ACCEPTED
    c = ap.control(0.2, GROUND, 0.02)
    assert c.motors == MOTORS_ACCEL and c.accel[2] < 0


def test_ardupilot_auto_disarm_and_modes() -> None:
    ap = ArduCopter(LANDED)
    ap.handle_command(cmd(400, 1), 0.0, GROUND)
    assert ap.armed
    ap.tick(9.98, GROUND)
    assert ap.armed
    ap.tick(10.0, GROUND)
    assert not ap.armed
    assert ap.handle_command(cmd(176, 1, 6), 0.0, GROUND) == FAILED  # RTL not simulated
    assert ap.handle_command(cmd(176, 1, 9), 0.0, GROUND) == ACCEPTED
    assert ap.handle_command(cmd(400, 1), 0.0, GROUND) == FAILED  # LAND is not armable


def test_ardupilot_reject_guided_injected() -> None:
    ap = ArduCopter(AIRBORNE, reject_offboard=2)
    assert ap.handle_command(cmd(176, 1, 4), 0.0, HOVER) == TEMPORARILY_REJECTED
    assert ap.handle_command(cmd(176, 1, 4), 0.1, HOVER) == TEMPORARILY_REJECTED
    assert ap.handle_command(cmd(176, 1, 4), 0.2, HOVER) == ACCEPTED


# -- parameters ------------------------------------------------------------------------------


def test_param_encodings_bytewise_and_c_cast() -> None:
    spec = [ParamSpec("A_INT", INT32, 5, 0, 10, "", ""), ParamSpec("B_F", REAL32, 1.5, 0, 2, "", "")]
    px4 = ParamTable(spec, BYTEWISE)
    value, ptype = px4.encode("A_INT")
    assert ptype == INT32 and struct.pack("<f", value) == struct.pack("<i", 5)
    assert px4.decode(value, INT32) == 5
    assert px4.encode("B_F") == (1.5, REAL32)
    ap = ParamTable(spec, C_CAST)
    assert ap.encode("A_INT") == (5.0, INT32) and ap.decode(7.0, INT32) == 7
    assert not px4.set("A_INT", 11) and not px4.set("A_INT", 2.5) and px4["A_INT"] == 5
    with pytest.raises(ValueError):
        ParamSpec("X" * 17, REAL32, 0, 0, 1, "", "")


def test_gain_parameters_take_effect() -> None:
    ap = Px4(AIRBORNE)
    assert ap.params.set("MPC_XY_VEL_P_ACC", 3.0)
    ap.param_changed("MPC_XY_VEL_P_ACC")
    assert ap.pos_ctl.gains.xy_vel_p == 3.0


# -- position controller ---------------------------------------------------------------------


def test_position_controller_px4_cascade() -> None:
    pc = PositionController()
    a = pc.update((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                  Targets(pos=(1.0, None, -10.0), vel=(None, 0.5, None)), 0.02)
    # x: v_sp = 0.95 * 1, a = 1.8 v_sp ; y: a = 1.8 * 0.5 ; z: on target
    assert a == pytest.approx((1.8 * 0.95, 1.8 * 0.5, 0.0))
    assert pc.integ == pytest.approx([0.4 * 0.95 * 0.02, 0.4 * 0.5 * 0.02, 0.0])
    # With the measured acceleration the D term acts on it (MPC_XY_VEL_D_ACC 0.2).
    a2 = pc.update((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0),
                   Targets(pos=(1.0, None, -10.0), vel=(None, 0.5, None)), 0.02)
    assert a2[0] == pytest.approx(1.8 * 0.95 + 0.4 * 0.95 * 0.02 - 0.2)
    pc.reset()
    assert pc.integ == [0.0, 0.0, 0.0]


def test_position_controller_anti_windup() -> None:
    pc = PositionController()
    for _ in range(500):
        pc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                  Targets(vel=(12.0, 0.0, None)), 0.02)
    assert pc.integ[0] < 1e-9  # output saturated the whole time: no integration


def test_brake_hold_ramps_down_then_latches() -> None:
    h = BrakeHold(decel_xy=3.0)
    t = h.targets((0.0, 0.0, -10.0), (3.0, 0.0, 0.0), 0.02)
    assert t.pos == (None, None, -10.0)
    assert t.vel[0] == pytest.approx(3.0 - 0.06) and t.acc[0] == pytest.approx(-3.0)
    for _ in range(48):
        t = h.targets((1.0, 1.0, -10.0), (0.5, 0.0, 0.0), 0.02)
    assert t.pos[0] is None and t.vel[0] == pytest.approx(0.06)
    t = h.targets((1.5, 1.0, -10.0), (0.1, 0.0, 0.0), 0.02)
    assert t.pos == (1.5, 1.0, -10.0) and t.vel == (None, None, None)

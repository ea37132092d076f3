"""PX4's failsafes, flown into with a live autopilot over real MAVLink (pymavlink on the GCS link; the
ground truth from the world's --truth-log where the test needs it). Each failsafe is seen as PX4
shows it: a STATUSTEXT with its severity, the mode change in HEARTBEAT custom_mode, HEARTBEAT
system_status (CRITICAL while a failsafe's action is in force, EMERGENCY at an emergency battery,
FLIGHT_TERMINATION after the motors went off) and the failing subsystem's SYS_STATUS health bit.

- position loss: when the GPS fails in flight (MAV_CMD_INJECT_FAILURE), a helicopter lands level
  where it is (PX4's Descend: AUTO.LAND, no position hold on a drifting estimate) and a UGV stops;
  both say so, and refuse modes that need a position until it is back;
- battery low / critical / emergency (an injected wrong battery monitor at SYS_FAIL_BAT_LVL),
  geofence (GF_MAX_HOR_DIST, an uploaded inclusion polygon, the arming refusal outside it),
  manual control loss after MANUAL_CONTROL use, GCS data link loss, the failure detector (FD_FAIL_R), and a GPS that
  jumps (the estimator's innovation check)."""
import csv
import math
import os
import struct
import time

import pytest
from pymavlink import mavutil

from tests.conftest import start_stack
from tests.mavclient import Client
from tests.test_pymavlink_rover import upload

M = mavutil.mavlink
MANUAL, AUTO, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 4, 3, 4, 5, 6


def _mode(hb):
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _truth(path):
    with open(path) as f:
        return [(float(r["t_s"]), float(r["north_m"]), float(r["east_m"]), float(r["down_m"]))
                for r in csv.DictReader(f) if r["vehicle"] == "0"]


def _set_param(gcs, name, value):
    """PARAM_SET (an int as INT32, byte-wise, a float as REAL32); waits for the echo of the new value."""
    ts, tc = gcs.target
    if isinstance(value, int):
        raw, kind = struct.unpack("<f", struct.pack("<i", value))[0], M.MAV_PARAM_TYPE_INT32
    else:
        raw, kind = float(value), M.MAV_PARAM_TYPE_REAL32
    gcs.mav.param_set_send(ts, tc, name.encode(), raw, kind)
    same = struct.pack("<f", raw)
    echo = gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == name and struct.pack("<f", m.param_value) == same)
    assert echo is not None, f"{name} not set to {value}"


def _enable_failure_injection(gcs):
    _set_param(gcs, "SYS_FAILURE_EN", 1)


def _gps_fails(gcs, action, sub_mode, refused):
    """The GPS off; the vehicle says it lost its position and does `action` in AUTO/sub_mode, and
    refuses AUTO/refused meanwhile. Returns the simulated time of the failure."""
    ack = gcs.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_OFF)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    lost_at_s = gcs.recv("ATTITUDE", 2).time_boot_ms / 1000.0
    text = gcs.recv("STATUSTEXT", 5, lambda m: "Position estimate lost" in m.text)
    assert text is not None and action in text.text
    assert gcs.recv("HEARTBEAT", 3, lambda m: _mode(m) == (AUTO, sub_mode)) is not None
    ack = gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, refused)
    assert ack.result == M.MAV_RESULT_DENIED, "a mode that needs a position was accepted without one"
    return lost_at_s


def test_helicopter_descends_level_where_it_is_when_the_gps_fails(tmp_path):
    truth = os.path.join(str(tmp_path), "truth.csv")
    stack = start_stack(str(tmp_path), vehicles=("heli",), speedup="4", extra=("--truth-log", truth))
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.wait_ready()
        _enable_failure_injection(gcs)
        home = gcs.recv("HOME_POSITION", 3)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, home.altitude / 1000 + 10)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert gcs.recv("GLOBAL_POSITION_INT", 40, lambda m: m.relative_alt > 9000) is not None, "no climb to 10 m"
        assert gcs.recv("HEARTBEAT", 20, lambda m: _mode(m) == (AUTO, SUB_LOITER)) is not None
        settle_until_ms = gcs.recv("ATTITUDE", 2).time_boot_ms + 5000       # a settled hover first
        assert gcs.recv("ATTITUDE", 10, lambda m: m.time_boot_ms >= settle_until_ms) is not None
        lost_at_s = _gps_fails(gcs, "descending", SUB_LAND, refused=SUB_LOITER)
        landed = gcs.recv("HEARTBEAT", 60, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert landed is not None, "the helicopter did not land and disarm without its GPS"
    finally:
        gcs.close()
        stack.stop()
    rows = _truth(truth)
    before = [r for r in rows if r[0] <= lost_at_s]
    after = [r for r in rows if r[0] > lost_at_s]
    assert before and after
    start, end = before[-1], after[-1]
    drift = math.hypot(end[1] - start[1], end[2] - start[2])
    assert start[3] < -8.0 and end[3] > -0.5, f"from {-start[3]:.1f} m to {-end[3]:.1f} m"
    # Level by the attitude estimate alone: an IMU-only tilt error of a few tenths of a degree drifts
    # it 10-35 m over a 25 s descent, depending on the moment the GPS goes (it ran off 95 m when the
    # estimator kept the last GPS acceleration, and loitered off 250 m before there was a failsafe).
    assert drift < 50.0, f"drifted {drift:.1f} m while descending without a GPS"


def test_ugv_stops_when_the_gps_fails(tmp_path):
    truth = os.path.join(str(tmp_path), "truth.csv")
    stack = start_stack(str(tmp_path), vehicles=("rover",), speedup="4", extra=("--truth-log", truth))
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.wait_ready()
        _enable_failure_injection(gcs)
        line = [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 1, 0, 0), (60, 0, 0))]
        assert upload(gcs, line) == M.MAV_MISSION_ACCEPTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, SUB_MISSION).result == M.MAV_RESULT_ACCEPTED
        assert gcs.recv("VFR_HUD", 20, lambda m: m.groundspeed > 1.0) is not None, "the UGV never got going"
        lost_at_s = _gps_fails(gcs, "stopping", SUB_LOITER, refused=SUB_MISSION)
        t = gcs.recv("ATTITUDE", 2).time_boot_ms / 1000.0
        deadline = time.monotonic() + 30
        while t < lost_at_s + 10 and time.monotonic() < deadline:
            t = gcs.recv("ATTITUDE", 2).time_boot_ms / 1000.0
    finally:
        gcs.close()
        stack.stop()
    rows = [r for r in _truth(truth) if lost_at_s + 4 <= r[0] <= lost_at_s + 10]
    assert len(rows) > 10
    moved = max(math.hypot(r[1] - rows[0][1], r[2] - rows[0][2]) for r in rows)
    assert moved < 0.3, f"the UGV moved {moved:.2f} m after it should have stopped"


# --- PX4's other failsafes: each flown into at the simulator's full speed ------------------------------
ACTIVE, CRITICAL, EMERGENCY, TERMINATED = (M.MAV_STATE_ACTIVE, M.MAV_STATE_CRITICAL, M.MAV_STATE_EMERGENCY,
                                           M.MAV_STATE_FLIGHT_TERMINATION)


def _up(tmp_path, kind, speedup="max"):
    stack = start_stack(str(tmp_path), vehicles=(kind,), speedup=speedup)
    gcs = Client(stack.gcs_url())
    gcs.wait_heartbeat()
    gcs.mav.param_request_read_send(*gcs.target, b"SYS_AUTOSTART", -1)     # a client speaks: the streams start
    gcs.wait_ready()
    if kind == "rover":
        # These rovers are sent home from where they stand, at home: PX4's land detector would call one
        # there landed and disarm it after COM_DISARM_LAND, racing the checks; RTL_LAND_DELAY -1 stays armed.
        _set_param(gcs, "RTL_LAND_DELAY", -1.0)
    return stack, gcs


def _hover(gcs, alt_m=6.0):
    home = gcs.recv("HOME_POSITION", 3)
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, home.altitude / 1000 + alt_m)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert gcs.recv("GLOBAL_POSITION_INT", 40, lambda m: m.relative_alt > (alt_m - 1) * 1000) is not None
    assert gcs.recv("HEARTBEAT", 20, lambda m: _mode(m) == (AUTO, SUB_LOITER)) is not None


def _reported(gcs, text, severity, mode, status, timeout=10):
    """The STATUSTEXT (its first 50-character chunk holds `text`) with its severity, then a HEARTBEAT
    in `mode` (main, sub) with `status` as system_status."""
    msg = gcs.recv("STATUSTEXT", timeout, lambda m: text in m.text)
    assert msg is not None, f"no STATUSTEXT with {text!r}"
    assert msg.severity == severity, f"{msg.text!r} at severity {msg.severity}, not {severity}"
    hb = gcs.recv("HEARTBEAT", 5, lambda m: _mode(m) == mode and m.system_status == status)
    assert hb is not None, f"no HEARTBEAT in mode {mode} with system_status {status} after {msg.text!r}"
    return msg


def _health(gcs, bit):
    """Whether SYS_STATUS reports the sensor `bit` present, enabled and healthy (the next one sent)."""
    gcs.drain()
    msg = gcs.recv("SYS_STATUS", 3)
    assert msg is not None and msg.onboard_control_sensors_present & bit
    return bool(msg.onboard_control_sensors_health & bit)


def _sim_s(gcs):
    msg = gcs.recv("ATTITUDE", 5)
    assert msg is not None, "no ATTITUDE"
    return msg.time_boot_ms / 1000.0


def test_battery_low_warns_critical_returns_emergency_lands(tmp_path):
    """COM_LOW_BAT_ACT 3: low warns, critical returns, emergency lands (PX4's levels BAT_LOW_THR,
    BAT_CRIT_THR, BAT_EMERGEN_THR); the monitor reads wrong, just below SYS_FAIL_BAT_LVL's threshold."""
    stack, gcs = _up(tmp_path, "heli")
    try:
        _enable_failure_injection(gcs)
        _set_param(gcs, "COM_LOW_BAT_ACT", 3)
        _set_param(gcs, "SYS_FAIL_BAT_LVL", 1)
        _hover(gcs)
        ack = gcs.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_TYPE_WRONG)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        _reported(gcs, "Battery low: 14% remaining", M.MAV_SEVERITY_WARNING, (AUTO, SUB_LOITER), ACTIVE)
        assert _health(gcs, M.MAV_SYS_STATUS_SENSOR_BATTERY), "a low battery is not a failed one"
        _set_param(gcs, "SYS_FAIL_BAT_LVL", 2)
        _reported(gcs, "Battery critical: 6% remaining", M.MAV_SEVERITY_CRITICAL, (AUTO, SUB_RTL), CRITICAL)
        assert not _health(gcs, M.MAV_SYS_STATUS_SENSOR_BATTERY)
        _set_param(gcs, "SYS_FAIL_BAT_LVL", 3)
        _reported(gcs, "Battery emergency: 4% remaining", M.MAV_SEVERITY_EMERGENCY, (AUTO, SUB_LAND), EMERGENCY)
        assert gcs.recv("GLOBAL_POSITION_INT", 5, lambda m: m.vz > 30) is not None, "not descending at once"
    finally:
        gcs.close()
        stack.stop()


def test_geofence_refuses_arming_outside_then_holds_and_returns_at_the_fence(tmp_path):
    """An uploaded inclusion polygon: arming refused outside it (PX4's pre-arm check); inside, a mission
    that leaves it is stopped by GF_ACTION 2 (hold). Then GF_MAX_HOR_DIST from home with GF_ACTION 3."""
    stack, gcs = _up(tmp_path, "rover")
    try:
        far = [(M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_FRAME_GLOBAL_INT, (4, 0, 0, 0), ne)
               for ne in ((100, -10, 0), (100, 10, 0), (140, 10, 0), (140, -10, 0))]
        assert upload(gcs, far, M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_ACCEPTED
        assert gcs.recv("SYS_STATUS", 3, lambda m: not m.onboard_control_sensors_health & M.MAV_SYS_STATUS_GEOFENCE)
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_DENIED, "armed outside the inclusion fence"
        assert gcs.recv("STATUSTEXT", 3, lambda m: "outside the geofence" in m.text) is not None
        around = [(M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_FRAME_GLOBAL_INT, (4, 0, 0, 0), ne)
                  for ne in ((-10, -10, 0), (-10, 10, 0), (12, 10, 0), (12, -10, 0))]
        assert upload(gcs, around, M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_ACCEPTED
        line = [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 1, 0, 0), (40, 0, 0))]
        assert upload(gcs, line) == M.MAV_MISSION_ACCEPTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, SUB_MISSION).result == M.MAV_RESULT_ACCEPTED
        _reported(gcs, "Geofence breached: outside the uploaded fence", M.MAV_SEVERITY_CRITICAL,
                  (AUTO, SUB_LOITER), CRITICAL, timeout=30)
        assert not _health(gcs, M.MAV_SYS_STATUS_GEOFENCE)
        north = gcs.recv("LOCAL_POSITION_NED", 2).x
        assert 11.0 < north < 16.0, f"stopped {north:.1f} m north: not at the fence (12 m)"
        # The fence cleared (an empty upload); a limit from home the rover is already beyond: return.
        assert upload(gcs, [], M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_ACCEPTED
        _set_param(gcs, "GF_ACTION", 3)
        _set_param(gcs, "GF_MAX_HOR_DIST", 8.0)
        _reported(gcs, "Geofence breached: ", M.MAV_SEVERITY_CRITICAL, (AUTO, SUB_RTL), CRITICAL)
    finally:
        gcs.close()
        stack.stop()


def _stick(gcs):
    gcs.mav.manual_control_send(gcs.target[0], 600, 0, 0, 0, 0)      # 60% throttle ahead


def test_manual_control_loss_returns(tmp_path):
    """A joystick (MANUAL_CONTROL) drives the UGV in MANUAL; when it stops for COM_RC_LOSS_T, NAV_RCL_ACT
    (PX4's default 2) returns it, and SYS_STATUS shows the RC receiver unhealthy."""
    stack, gcs = _up(tmp_path, "rover")
    try:
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, MANUAL, 0).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        for _ in range(20):                         # a second of the joystick at 20 Hz (wall clock)
            _stick(gcs)
            time.sleep(0.05)
        _stick(gcs)
        assert _health(gcs, M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER), "the joystick counts as the RC receiver"
        _stick(gcs)
        gcs.drain()
        assert _mode(gcs.recv("HEARTBEAT", 2)) == (MANUAL, 0), "a failsafe while the joystick streams"
        _reported(gcs, "Manual control lost: switching to AUTO.RTL", M.MAV_SEVERITY_CRITICAL,
                  (AUTO, SUB_RTL), CRITICAL)
        assert not _health(gcs, M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER)
    finally:
        gcs.close()
        stack.stop()


def test_gcs_data_link_loss_returns(tmp_path):
    """The GCS's HEARTBEATs stop (its link is cut; it still listens) for COM_DL_LOSS_T of wall time:
    NAV_DLL_ACT 2 returns the UGV; while they come, nothing happens."""
    stack, gcs = _up(tmp_path, "rover")
    try:
        _set_param(gcs, "NAV_DLL_ACT", 2)
        _set_param(gcs, "COM_DL_LOSS_T", 5.0)
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, AUTO, SUB_LOITER).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        for _ in range(7):                          # 7 s of GCS HEARTBEATs at 1 Hz: past the timeout
            gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert gcs.recv("STATUSTEXT", 1.0, lambda m: "data link lost" in m.text) is None
        silent_from = time.monotonic()
        _reported(gcs, "GCS data link lost: switching to AUTO.RTL", M.MAV_SEVERITY_CRITICAL,
                  (AUTO, SUB_RTL), CRITICAL)
        assert time.monotonic() - silent_from > 3.0, "the failsafe came before COM_DL_LOSS_T had passed"
    finally:
        gcs.close()
        stack.stop()


def test_failure_detector_turns_the_motors_off_beyond_the_roll_limit(tmp_path):
    """FD_FAIL_R 1 deg, below the hovering helicopter's roll (its tail-rotor trim, ATC_HOVR_ROL_TRM 4.5
    deg), for FD_FAIL_R_TTRI: a critical failure, motors off (PX4's flight termination: MANUAL,
    FLIGHT_TERMINATION), latched until a restart."""
    stack, gcs = _up(tmp_path, "heli")
    try:
        _hover(gcs)
        _set_param(gcs, "FD_FAIL_R", 1)
        msg = _reported(gcs, "Critical failure detected: roll", M.MAV_SEVERITY_EMERGENCY, (MANUAL, 0), TERMINATED)
        assert "Critical failure detected" in msg.text
        hb = gcs.recv("HEARTBEAT", 3)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "motors still on after a critical failure"
        _set_param(gcs, "FD_FAIL_R", 60)
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_DENIED, "re-armed after a flight termination"
    finally:
        gcs.close()
        stack.stop()


def test_a_gps_jump_is_rejected_then_believed_after_the_reset_timeout(tmp_path):
    """A wrong GPS (MAV_CMD_INJECT_FAILURE) jumps 50 m north: the innovation check (EKF2_GPS_P_GATE)
    rejects its fixes and says so, the estimate stays put and SYS_STATUS shows the GPS unhealthy; after
    the reset timeout (EKF2's) the estimate resets to the GPS. Not a failsafe: the mode stays.
    At 10x real time, so that the 5 s watched bring their samples (streams are capped in wall time)."""
    stack, gcs = _up(tmp_path, "rover", speedup="10")
    try:
        _enable_failure_injection(gcs)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        gcs.drain()
        before = gcs.recv("LOCAL_POSITION_NED", 5)
        ack = gcs.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_WRONG)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        msg = _reported(gcs, "GPS position rejected", M.MAV_SEVERITY_WARNING, (AUTO, SUB_LOITER), ACTIVE)
        rejected_at_s = _sim_s(gcs)
        assert not _health(gcs, M.MAV_SYS_STATUS_SENSOR_GPS)
        norths, msg = [], gcs.recv("LOCAL_POSITION_NED", 5)
        while msg.time_boot_ms < (rejected_at_s + 5.0) * 1000:
            norths.append(msg.x)
            msg = gcs.recv("LOCAL_POSITION_NED", 5)
        assert len(norths) > 10 and max(abs(n - before.x) for n in norths) < 2.0, \
            f"the estimate followed the jump: {min(norths):.1f}..{max(norths):.1f} m north"
        _reported(gcs, "Estimator position reset to GPS", M.MAV_SEVERITY_WARNING, (AUTO, SUB_LOITER), ACTIVE)
        gcs.drain()
        after = gcs.recv("LOCAL_POSITION_NED", 5)
        assert after.x - before.x == pytest.approx(50.0, abs=3.0), "no reset to the (wrong) GPS"
        assert gcs.recv("SYS_STATUS", 3, lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS)
    finally:
        gcs.close()
        stack.stop()

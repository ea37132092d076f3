"""PX4's position-loss failsafe, with pymavlink over the GCS link and the ground truth from the
world's --truth-log: when the GPS fails in flight (MAV_CMD_INJECT_FAILURE), a helicopter lands
level where it is (PX4's Descend: AUTO.LAND, no position hold on a drifting estimate) and a UGV
stops; both say so, and refuse modes that need a position until it is back."""
import csv
import math
import os
import struct
import time

from pymavlink import mavutil

from tests.conftest import start_stack
from tests.mavclient import Client
from tests.test_pymavlink_rover import upload

M = mavutil.mavlink
AUTO, SUB_LOITER, SUB_MISSION, SUB_LAND = 4, 3, 4, 6


def _mode(hb):
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def _truth(path):
    with open(path) as f:
        return [(float(r["t_s"]), float(r["north_m"]), float(r["east_m"]), float(r["down_m"]))
                for r in csv.DictReader(f) if r["vehicle"] == "0"]


def _enable_failure_injection(gcs):
    ts, tc = gcs.target
    gcs.mav.param_set_send(ts, tc, b"SYS_FAILURE_EN", struct.unpack("<f", struct.pack("<i", 1))[0],
                           M.MAV_PARAM_TYPE_INT32)
    assert gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == "SYS_FAILURE_EN") is not None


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

"""Lockstep determinism (same seed, same ground truth bit for bit), parameters surviving a restart,
and follow-target / offboard inputs with their watchdog."""
import math
import os
import struct
import subprocess
import sys
import time

from pymavlink import mavutil

from tests.conftest import ROOT, start_stack
from tests.mavclient import Client
from tests.test_pymavlink_rover import download, upload

M = mavutil.mavlink
PLAN = os.path.join(ROOT, "missions", "ugv_course9.plan")


def headless_run(tmp_path, seed, offset, name):
    truth = os.path.join(tmp_path, f"{name}.csv")
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", "rover", "--speedup", "max", "--seed", str(seed),
           "--duration", "30", "--mission", PLAN, "--autostart", "--truth-log", truth, "--quiet",
           "--instance-offset", str(offset), "--gcs-port", str(15000 + offset),
           "--param-dir", os.path.join(tmp_path, name)]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    with open(truth) as f:
        return f.read()


def test_same_seed_same_trajectory_bit_for_bit(tmp_path):
    first = headless_run(str(tmp_path), 7, 31, "a")
    second = headless_run(str(tmp_path), 7, 32, "b")
    other = headless_run(str(tmp_path), 8, 33, "c")
    rows = first.splitlines()
    assert len(rows) > 1400, "truth log too short"
    last = [float(v) for v in rows[-1].split(",")]
    assert math.hypot(last[2], last[3]) > 10, "the rover did not drive; determinism of a parked rover proves little"
    assert first == second, "same seed gave a different ground-truth trajectory"
    assert first != other, "a different seed must change the sensor noise and so the trajectory"


MISSION = [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 1, 0, 0), (8, 0, 0)),
           (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (2, 1, 0, 0), (8, 8, 0)),
           (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_FRAME_MISSION, (0, 0, 0, 0), (0, 0, 0))]
FENCE = [(M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_FRAME_GLOBAL_INT, (60, 0, 0, 0), (0, 0, 0))]


def _stored(gcs, mission_type):
    return [(m.seq, m.command, m.frame, m.param1, m.param2, m.x, m.y, m.z) for m in download(gcs, mission_type)]


def test_parameters_and_missions_persist_across_restart(tmp_path):
    """PX4 keeps parameters and its mission, fence and rally lists across reboots: a vehicle
    restarted on the same parameter directory holds what it acknowledged last (not a refused or
    unfinished upload after it); a mission file it cannot use is set aside, and it starts empty."""
    stack = start_stack(str(tmp_path), offset=34)
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.wait_ready()
        assert upload(gcs, MISSION) == M.MAV_MISSION_ACCEPTED
        assert upload(gcs, FENCE, mission_type=M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_ACCEPTED
        bad = MISSION[:1] + [(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 1, 0, 0),
                              (80_000, 0, 0))]           # 80 km away: refused, the stored mission stays
        assert upload(gcs, bad) != M.MAV_MISSION_ACCEPTED
        assert upload(gcs, MISSION[:2], stop_after=1) is None       # gone mid-upload: the vehicle gives up
        assert gcs.recv("MISSION_ACK", 8, lambda m: m.type == M.MAV_MISSION_OPERATION_CANCELLED) is not None
        mission, fence = _stored(gcs, 0), _stored(gcs, M.MAV_MISSION_TYPE_FENCE)
        assert len(mission) == 3 and len(fence) == 1
        gcs.mav.param_set_send(*gcs.target, b"MPC_XY_CRUISE", 1.25, M.MAV_PARAM_TYPE_REAL32)
        assert gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "MPC_XY_CRUISE").param_value == 1.25
        flw = struct.unpack("<f", struct.pack("<i", 2))[0]
        gcs.mav.param_set_send(*gcs.target, b"FLW_TGT_ALT_M", flw, M.MAV_PARAM_TYPE_INT32)
        assert gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "FLW_TGT_ALT_M") is not None
    finally:
        gcs.close()
        stack.stop()
    stack = start_stack(str(tmp_path), offset=34)
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.mav.param_request_read_send(*gcs.target, b"MPC_XY_CRUISE", -1)
        assert gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "MPC_XY_CRUISE").param_value == 1.25
        gcs.mav.param_request_read_send(*gcs.target, b"FLW_TGT_ALT_M", -1)
        raw = gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "FLW_TGT_ALT_M").param_value
        assert struct.unpack("<i", struct.pack("<f", raw))[0] == 2
        assert _stored(gcs, 0) == mission, "the mission acknowledged before the restart is gone"
        assert _stored(gcs, M.MAV_MISSION_TYPE_FENCE) == fence
        assert "restored the stored mission (3 items)" in stack.log()
    finally:
        gcs.close()
        stack.stop()
    # A damaged mission file: the vehicle says so, keeps the file aside and starts with no mission.
    stored = [os.path.join(dirpath, f) for dirpath, _, files in os.walk(tmp_path) for f in files
              if f.endswith(".missions.json")]
    assert len(stored) == 1
    with open(stored[0], "r+") as f:
        f.truncate(40)
    stack = start_stack(str(tmp_path), offset=34)
    gcs = Client(stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        assert _stored(gcs, 0) == []
        assert os.path.exists(stored[0] + ".bad") and "cannot use" in stack.log()
        gcs.mav.param_request_read_send(*gcs.target, b"MPC_XY_CRUISE", -1)
        assert gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "MPC_XY_CRUISE").param_value == 1.25
    finally:
        gcs.close()
        stack.stop()


def test_follow_target_and_offboard_watchdog(rover_stack):
    gcs = Client(rover_stack.gcs_url())
    try:
        gcs.wait_heartbeat()
        gcs.wait_ready()
        ts, _ = gcs.target
        gcs.mav.param_set_send(ts, 1, b"FLW_TGT_DST", 3.0, M.MAV_PARAM_TYPE_REAL32)
        assert gcs.recv("PARAM_VALUE", 2, lambda m: m.param_id == "FLW_TGT_DST") is not None
        home = gcs.recv("HOME_POSITION", 3)
        lat0, lon0 = home.latitude * 1e-7, home.longitude * 1e-7
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, 4, 8).result == M.MAV_RESULT_ACCEPTED
        # A target walking north at 1 m/s from 10 m north of home, in the vehicle's simulated time.
        t0 = gcs.recv("ATTITUDE", 2).time_boot_ms / 1000.0
        deadline = time.monotonic() + 30
        sim_t = t0
        while sim_t - t0 < 40 and time.monotonic() < deadline:
            att = gcs.recv("ATTITUDE", 1)
            if att is None:
                continue
            sim_t = att.time_boot_ms / 1000.0
            north = 10.0 + 1.0 * (sim_t - t0)
            gcs.mav.follow_target_send(int(sim_t * 1000), 3, int((lat0 + north / 111_000.0) * 1e7),
                                       int(lon0 * 1e7), home.altitude / 1000.0, [1.0, 0.0, 0.0], [0.0] * 3,
                                       [1, 0, 0, 0], [0] * 3, [0] * 3, 0)
        gcs.drain()
        pos = gcs.recv("LOCAL_POSITION_NED", 2)
        target_north = 10.0 + (sim_t - t0)
        assert sim_t - t0 >= 39, "the simulation was too slow to run the follow scenario"
        assert abs((target_north - pos.x) - 3.0) < 1.2 and abs(pos.y - home.y) < 1.0, \
            f"rover at {pos.x:.1f} N while the target is at {target_north:.1f} N (want 3 m behind)"
        # Offboard: refused without setpoints, accepted while they stream, failsafe to hold when they stop.
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == M.MAV_RESULT_DENIED
        ignore_pos = 0b110111000111          # velocity only, no yaw
        for _ in range(5):
            gcs.mav.set_position_target_local_ned_send(0, ts, 1, M.MAV_FRAME_LOCAL_NED, ignore_pos, 0, 0, 0,
                                                       0.0, 1.0, 0.0, 0, 0, 0, 0, 0)
            time.sleep(0.05)
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0).result == M.MAV_RESULT_ACCEPTED
        for _ in range(20):
            gcs.mav.set_position_target_local_ned_send(0, ts, 1, M.MAV_FRAME_LOCAL_NED, ignore_pos, 0, 0, 0,
                                                       0.0, 1.0, 0.0, 0, 0, 0, 0, 0)
            time.sleep(0.1)
        gcs.drain()
        moving = gcs.recv("LOCAL_POSITION_NED", 2)
        assert moving.vy > 0.5, f"offboard velocity setpoint not followed (vy={moving.vy:.2f})"
        text = gcs.recv("STATUSTEXT", 5, lambda m: "Offboard setpoints lost" in m.text)
        assert text is not None, "no failsafe message after setpoints stopped"
        loiter = (4 << 16) | (3 << 24)
        assert gcs.recv("HEARTBEAT", 3, lambda m: m.get_srcComponent() == 1 and m.custom_mode == loiter)
    finally:
        gcs.close()

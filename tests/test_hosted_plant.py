"""Vehicles hosting their own plant (the default, DESIGN 1 and 3), run by `bridge up`: the
co-simulation link as recorded MAVLink, the same flight as on the PX4 simulator link, the world's
batching of steps changing nothing, counts and spawn points, and no autopilot outliving its stack."""
import math
import os
import signal
import subprocess
import sys

from pymavlink import mavutil

from geodesy import LocalFrame
from missions.formats import Plan, PlanItem, write_plan
from tests.conftest import ROOT
from tests.test_records_stack import UdpListener, wait_for

M = mavutil.mavlink
HOVER_PLAN = os.path.join(ROOT, "tests", "data", "hover.plan")
ROVER_PLAN = os.path.join(ROOT, "missions", "ugv_course9.plan")
DECK_TOP_DOWN_M = -0.45          # bridge/plants/ugv.py UgvParams.deck_height_m
HOME = (39.6766, -104.9619, 1640.0)     # bridge up's default


def bridge(tmp_path, name, offset, vehicles, *extra, duration=None, plan=None, speedup="max"):
    """`bridge up` to the end of its --duration: (truth rows by vehicle, log text)."""
    truth = os.path.join(tmp_path, f"{name}.csv")
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", vehicles, "--speedup", speedup, "--seed", "3",
           "--truth-log", truth, "--instance-offset", str(offset), "--gcs-port", str(15000 + offset),
           "--param-dir", os.path.join(tmp_path, f"params-{name}"), *extra]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    if plan:
        cmd += ["--mission", plan, "--autostart"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return read_truth(truth), done.stdout


def read_truth(path):
    rows = {}
    with open(path) as f:
        next(f)
        for line in f:
            values = [float(v) for v in line.split(",")]
            rows.setdefault(int(values[1]), []).append(values)
    return rows


def test_the_co_simulation_link_is_recorded_mavlink(tmp_path):
    record = os.path.join(tmp_path, "rec")
    bridge(str(tmp_path), "rec", 81, "rover,heli", "--record", record, "--quiet", duration=3)
    for sysid, kind in ((82, "rover"), (83, "heli")):
        log = mavutil.mavlink_connection(os.path.join(record, f"vehicle{sysid}-plant.tlog"), dialect="common")
        grants, reports, acks, decks = [], [], [], set()
        while (msg := log.recv_match()) is not None:
            if msg.get_type() == "COMMAND_INT" and msg.command == M.MAV_CMD_USER_1:
                grants.append((msg.x, msg.y, int(msg.param2)))
            elif msg.get_type() == "COMMAND_ACK" and msg.command == M.MAV_CMD_USER_1:
                acks.append(msg.result_param2)
            elif msg.get_type() == "ODOMETRY" and msg.get_srcSystem() == sysid:
                reports.append(msg.time_usec)
            elif msg.get_type() == "ODOMETRY":
                decks.add(msg.get_srcSystem())
        # Every 20 ms step granted in order (a helicopter beside a rover's deck: one at a time), each
        # reported with its ground truth at its end and acknowledged.
        assert [g[0] for g in grants] == list(range(len(grants))) and len(grants) >= 140, grants[:5]
        assert all(g[1] == 20000 and g[2] == 1 for g in grants)
        assert reports[:len(grants)] == [20000 * (k + 1) for k in range(len(grants))]
        assert acks[:len(grants)] == list(range(len(grants)))
        # The helicopter is told where the rover's deck is, under the rover's system id.
        assert decks == ({82} if kind == "heli" else set()), (kind, decks)


def test_hosted_plant_flies_what_the_simulator_link_flies(tmp_path):
    # Same seed, same mission: the only difference is the simulator link's float32 sensors and
    # actuators on the wire, so the two hovers stay within centimetres of each other.
    hosted, _ = bridge(str(tmp_path), "hosted", 84, "heli", duration=30, plan=HOVER_PLAN)
    linked, _ = bridge(str(tmp_path), "linked", 85, "heli", "--plant-link", "mavlink", duration=30, plan=HOVER_PLAN)
    a, b = hosted[0], linked[0]
    assert len(a) == len(b) == 1500
    assert min(r[4] for r in a) < -4.5, "the helicopter did not climb"
    worst = max(math.dist(r[2:5], s[2:5]) for r, s in zip(a, b))
    assert worst < 0.05, f"the flights differ by {worst:.3f} m"


def grants_of(record, sysid):
    """The step counts of the grants on a vehicle's recorded co-simulation link."""
    log = mavutil.mavlink_connection(os.path.join(record, f"vehicle{sysid}-plant.tlog"), dialect="common")
    counts = []
    while (msg := log.recv_match(type="COMMAND_INT")) is not None:
        if msg.command == M.MAV_CMD_USER_1:
            counts.append(int(msg.param2))
    return counts


def test_batched_steps_fly_the_same_trajectory_bit_for_bit(tmp_path):
    # At --speedup max a lone vehicle is granted a hundred steps an exchange; at 4x with a GCS
    # listening (a passive one: it only binds the GCS port), ten, so that its telemetry flows
    # smoothly. Each runs the same cycles on the same inputs: the same ground truth to the last bit.
    fast_rec, paced_rec = os.path.join(tmp_path, "fast-rec"), os.path.join(tmp_path, "paced-rec")
    fast, _ = bridge(str(tmp_path), "fast", 86, "rover", "--record", fast_rec, "--record-links", "plant",
                     duration=20, plan=ROVER_PLAN)
    listener = UdpListener(15000 + 87)
    try:
        paced, _ = bridge(str(tmp_path), "paced", 87, "rover", "--record", paced_rec, "--record-links", "plant",
                          duration=20, plan=ROVER_PLAN, speedup="4")
    finally:
        listener.stop()
    assert math.hypot(*fast[0][-1][2:4]) > 10, "the rover did not drive"
    # (the listener is noticed within a second or two: the first grants may be long)
    assert max(grants_of(fast_rec, 87)) == 100 and max(grants_of(paced_rec, 88)[5:]) == 10
    assert len(listener.frames()) > 500, "the listener got no telemetry"
    assert fast == paced


def test_a_vehicle_on_its_own_runs_batches_beside_a_pair_that_shares(tmp_path):
    # A helicopter parked on the first UGV's deck shares it step by step; the second UGV drives
    # 260 m away and, once out of anyone's reach, runs many steps an exchange (fewer while a GCS
    # listens). Batches or not, the same ground truth to the last bit.
    frame = LocalFrame(*HOME)
    lat, lon, _ = frame.to_geodetic(260.0, 3.0, 0.0)
    plan = os.path.join(tmp_path, "away.plan")
    write_plan(plan, Plan(items=[PlanItem(M.MAV_CMD_DO_CHANGE_SPEED, 2, [1, 4.5, -1, 0, 0, 0, 0]),
                                 PlanItem(M.MAV_CMD_NAV_WAYPOINT, 3, [0, 1.0, 0, math.nan, lat, lon, 0.0])],
                          home=HOME))
    runs = {}
    for name, offset, speedup, listen in (("max", 90, "max", False), ("paced", 94, "4", True)):
        record = os.path.join(tmp_path, f"{name}-rec")
        listener = UdpListener(15000 + offset) if listen else None
        try:
            truth, _ = bridge(str(tmp_path), name, offset, "rover*2,heli", "--record", record,
                              "--record-links", "plant", "--mission", f"1={plan}", "--autostart",
                              duration=80, speedup=speedup)
        finally:
            if listener:
                listener.stop()
        runs[name] = truth, grants_of(record, offset + 2), grants_of(record, offset + 3)
    (fast, far_fast, heli_fast), (paced, far_paced, heli_paced) = runs["max"], runs["paced"]
    assert math.hypot(*fast[1][-1][2:4]) > 240, "the second UGV did not drive away"
    assert set(heli_fast) == set(heli_paced) == {1}, "the helicopter on a deck is granted one step at a time"
    assert max(far_fast) == 100 and max(far_paced) == 10 and far_fast[0] == far_paced[0] == 1
    assert fast == paced


def test_counts_and_a_deck_or_a_spot_for_every_helicopter(tmp_path):
    rows, log = bridge(str(tmp_path), "spawn", 88, "rover*2,heli*3", "--quiet", duration=1)
    assert "5 autopilots up" in log
    start = {i: rows[i][0][2:5] for i in rows}
    for heli, rover in ((2, 0), (3, 1)):            # the n-th helicopter on the n-th rover's deck
        assert math.dist(start[heli][:2], start[rover][:2]) < 0.05
        assert start[heli][2] < DECK_TOP_DOWN_M - 0.2        # its CG ~0.29 m above the deck top
    assert start[4][2] > -0.35                      # the third on the ground, on a spot of its own
    spots = [tuple(round(v, 1) for v in start[i][:2]) for i in (0, 1, 4)]
    assert len(set(spots)) == 3


def children(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(c) for c in f.read().split()]
    except FileNotFoundError:
        return []


def alive(pid):
    """Running (not gone, not a zombie waiting to be reaped)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return "\tZ" not in next(line for line in f if line.startswith("State:"))
    except FileNotFoundError:
        return False


def test_no_autopilot_outlives_a_killed_stack(tmp_path):
    offset = 89
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", "rover,heli", "--speedup", "1",
           "--instance-offset", str(offset), "--gcs-port", str(15000 + offset),
           "--param-dir", os.path.join(str(tmp_path), "params")]
    log_path = os.path.join(str(tmp_path), "stack.log")
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: "2 autopilots up" in open(log_path).read(), 60, "the stack")
        server = next(p for p in children(proc.pid) if "forkserver" in open(f"/proc/{p}/cmdline").read())
        autopilots = children(server)
        assert len(autopilots) == 2
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        wait_for(lambda: not any(alive(p) for p in [server, *autopilots]), 10, "the autopilots' end")
        # Their ports are free again: a new stack on the same offset comes up and runs.
        again = subprocess.run(cmd + ["--duration", "1", "--quiet"], cwd=ROOT, capture_output=True, text=True,
                               timeout=120)
        assert again.returncode == 0, again.stderr
    finally:
        if proc.poll() is None:
            proc.kill()

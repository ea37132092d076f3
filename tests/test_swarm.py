"""Twenty vehicles at real time: ten rovers and ten helicopters, each helicopter on a rover's deck, each
with a mission of its own started at once (`bridge up --vehicles rover*10,heli*10 --speedup 1`). A
GCS (our planner's MAVLink connection) watches them all; every one must finish its mission at its
goal. How many vehicles a stack holds at real time is a bench figure (`make bench`, --only speed): on a
noisy machine this test only asks that the stack keeps roughly in step with the wall clock."""
import math
import os
import subprocess
import sys

from bridge.bringup import DEFAULT_HOME, spawn_points
from gcs.connection import Connection
from geodesy import LocalFrame
from missions.formats import Plan, PlanItem, write_plan
from pymavlink import mavutil
from tests.conftest import ROOT
from tests.test_hosted_plant import read_truth

M = mavutil.mavlink
ROVERS = HELIS = 10
ROVER_DELAY_S = 16.0          # the rovers wait until the helicopters have left their decks (about 12 s)
SIM_S = 36.0                  # all done by about 25 s


def missions(tmp_path, kinds):
    """One .plan per vehicle, from its spawn point: a rover waits, then drives 12 m north and stops;
    a helicopter takes off to 4 m from its rover's deck, flies 8 m south (away from the rovers) and
    lands. Returns (paths, goals in NED)."""
    frame = LocalFrame(*DEFAULT_HOME)
    paths, goals = [], []
    for i, (kind, spawn) in enumerate(zip(kinds, spawn_points(kinds))):
        def at(dn, de, alt):
            lat, lon, _ = frame.to_geodetic(spawn[0] + dn, spawn[1] + de, 0.0)
            return [lat, lon, alt]
        if kind == "rover":
            items = [PlanItem(M.MAV_CMD_NAV_DELAY, 2, [ROVER_DELAY_S, -1, -1, -1, 0, 0, 0]),
                     PlanItem(M.MAV_CMD_NAV_WAYPOINT, 3, [0, 0, 0, math.nan, *at(12.0, 0.0, 0.0)])]
            goal = (spawn[0] + 12.0, spawn[1])
        else:
            items = [PlanItem(M.MAV_CMD_NAV_TAKEOFF, 3, [0, 0, 0, math.nan, *at(0.0, 0.0, 4.0)]),
                     PlanItem(M.MAV_CMD_NAV_WAYPOINT, 3, [0, 0, 0, math.nan, *at(-8.0, 0.0, 4.0)]),
                     PlanItem(M.MAV_CMD_NAV_LAND, 3, [0, 0, 0, math.nan, *at(-8.0, 0.0, 0.0)])]
            goal = (spawn[0] - 8.0, spawn[1])
        path = os.path.join(tmp_path, f"vehicle{i}.plan")
        write_plan(path, Plan(items=items, home=DEFAULT_HOME))
        paths.append(path)
        goals.append(goal)
    return paths, goals


def test_twenty_vehicles_at_real_time_each_reach_their_goal(tmp_path):
    kinds = ["rover"] * ROVERS + ["heli"] * HELIS
    paths, goals = missions(str(tmp_path), kinds)
    offset = 100
    truth = os.path.join(str(tmp_path), "truth.csv")
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", f"rover*{ROVERS},heli*{HELIS}", "--speedup", "1",
           "--duration", str(SIM_S), "--instance-offset", str(offset), "--gcs-port", str(15000 + offset),
           "--truth-log", truth, "--param-dir", os.path.join(str(tmp_path), "params"), "--autostart",
           *[arg for i, path in enumerate(paths) for arg in ("--mission", f"{i}={path}")]]
    gcs = Connection(f"udpin:127.0.0.1:{15000 + offset}")
    log_path = os.path.join(str(tmp_path), "stack.log")
    try:
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
            assert proc.wait(timeout=SIM_S + 120) == 0, open(log_path).read()[-3000:]
        stack_log = open(log_path).read()
        # Paced at 1x: 1.000x alone; in one clean-clone run of the whole suite on this machine, 0.6x throughout.
        factor = float(stack_log.split("(simulated ")[1].split("x real time")[0])
        print(f"20 vehicles at --speedup 1: {factor:.3f}x real time")
        assert factor > 0.5, f"the stack fell far behind real time: {factor:.3f}x"
        vehicles = {v.sysid: v for v in gcs.vehicles.values()}
        assert sorted(vehicles) == [offset + 1 + i for i in range(ROVERS + HELIS)], sorted(vehicles)
        tracks = read_truth(truth)
        for i, (kind, goal) in enumerate(zip(kinds, goals)):
            state = vehicles[offset + 1 + i].state
            assert state.mission_state == M.MISSION_STATE_COMPLETE, (kind, i, state.mission_state, state.mode)
            end = tracks[i][-1]
            miss = math.hypot(end[2] - goal[0], end[3] - goal[1])
            assert miss < 2.0, f"{kind} {i} ended {miss:.1f} m from its goal"
            if kind == "heli":
                assert max(-r[4] for r in tracks[i]) > 3.0, f"helicopter {i} never climbed"
                assert end[4] > -0.3, f"helicopter {i} did not land"
    finally:
        gcs.close()

"""The planner under faults: a landing aborted and retried when the pad drives away, the helicopter's
link to the planner cut for 5 s, the UGV late at the meeting point. Real stacks, real sockets."""
import json
import math
import os
import subprocess
import sys
import threading
import time

from pymavlink import mavutil

from tests.conftest import ROOT
from tests.mavclient import Link
from tests.udp_relay import Relay

M = mavutil.mavlink


def write_mission(tmp_path, application, parameters, objects=()):
    path = os.path.join(tmp_path, f"{application}.json")
    with open(path, "w") as f:
        json.dump({"name": application, "application": application,
                   "vehicles": {"ugv": {"kind": "rover", "index": 0}, "heli": {"kind": "heli", "index": 1}},
                   "objects": list(objects), "parameters": parameters}, f)
    return path


class PlannerRun:
    """`python -m gcs fly` with a bring-up of its own, its output read line by line as it flies."""

    def __init__(self, tmp_path, mission, offset, extra=()):
        self.offset = offset
        cmd = [sys.executable, "-m", "gcs", "fly", mission, "--run-dir", os.path.join(tmp_path, "run"),
               "--instance-offset", str(offset), "--no-record", "--timeout", "400", *extra]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []
        self.reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stdout.readline, "")),
                                       daemon=True)
        self.reader.start()

    def wait_line(self, text, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return
            assert self.proc.poll() is None or any(text in line for line in self.lines), self.output()
            time.sleep(0.05)
        raise AssertionError(f"planner never said {text!r}:\n{self.output()}")

    def finish(self, timeout=400):
        code = self.proc.wait(timeout=timeout)
        self.reader.join(timeout=5)
        return code

    def output(self):
        return "".join(self.lines)


def test_landing_aborted_and_retried_when_the_pad_drives_away(tmp_path):
    mission = write_mission(str(tmp_path), "deck_landing", {"offset_ned": [6.0, 4.0]})
    offset = 54
    run = PlannerRun(str(tmp_path), mission, offset, ["--speedup", "2", "--gcs-port", str(15000 + offset)])
    ugv = None
    try:
        run.wait_line("airborne", 90)
        ugv = Link(f"tcp:127.0.0.1:{5760 + 10 * offset}")   # read in the background: no backlog to parse
        run.wait_line("landing on deck: attempt=1", 90)
        # The pad drives off under the descending helicopter: 12 m east at 2 m/s.
        assert ugv.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        home = ugv.latest("GLOBAL_POSITION_INT")
        lat, lon = home.lat * 1e-7, home.lon * 1e-7 + 12.0 / (111_000.0 * math.cos(math.radians(home.lat * 1e-7)))
        assert ugv.command(M.MAV_CMD_DO_REPOSITION, 2.0, 1, 0, math.nan, frame=M.MAV_FRAME_GLOBAL,
                           x=int(lat * 1e7), y=int(lon * 1e7), z=home.alt / 1000.0).result == M.MAV_RESULT_ACCEPTED
        assert run.finish() == 0, run.output()
    finally:
        if ugv:
            ugv.close()
        if run.proc.poll() is None:
            run.proc.kill()
    out = run.output()
    assert "landing aborted: reason=pad moved away" in out, out
    assert "landing on deck: attempt=2" in out and "landed on deck" in out, out
    summary = json.load(open(os.path.join(tmp_path, "run", "summary.json")))
    assert summary["landing_errors_truth_m"][-1] <= 0.3, summary["landing_errors_truth_m"]


def test_helicopter_link_cut_for_5_s(tmp_path):
    mission = write_mission(str(tmp_path), "deck_landing", {"offset_ned": [10.0, 0.0]})
    offset, planner_port, vehicles_port = 55, 15055, 15155
    relay = Relay(vehicles_port, planner_port)
    # The vehicles send to the relay; the planner listens behind it.
    run = PlannerRun(str(tmp_path), mission, offset,
                     ["--speedup", "3", "--gcs-port", str(planner_port), "--stack-gcs-port", str(vehicles_port)])
    try:
        run.wait_line("heli  mission started", 120)
        relay.cut_link(offset + 2, 5.0)
        assert run.finish() == 0, run.output()
    finally:
        relay.close()
        if run.proc.poll() is None:
            run.proc.kill()
    out = run.output()
    assert "heli  link lost" in out and "heli  link restored" in out, out
    assert out.index("heli  link lost") < out.index("heli  link restored") < out.index("landed on deck"), out
    assert relay.dropped > 50, f"the relay dropped only {relay.dropped} packets"


def test_ugv_late_at_the_meeting_point(tmp_path):
    towers = [{"name": "tower1", "kind": "tower", "north_m": 12.0, "east_m": -8.0, "height_m": 8.0},
              {"name": "tower2", "kind": "tower", "north_m": 12.0, "east_m": 8.0, "height_m": 8.0}]
    mission = write_mission(str(tmp_path), "cell_tower",
                            {"meet_point_ned": [25.0, 0.0], "ugv_speed_m_s": 0.4, "cruise_alt_m": 6.0,
                             "inspect_radius_m": 4.0, "recharge_to": 0.9}, towers)
    offset = 56
    run = PlannerRun(str(tmp_path), mission, offset, ["--gcs-port", str(15000 + offset)])
    try:
        assert run.finish() == 0, run.output()
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
    summary = json.load(open(os.path.join(tmp_path, "run", "summary.json")))
    timeline = summary["timeline"]
    t_inspected = next(e["t_s"] for e in timeline if e["event"] == "inspected")
    t_meet = next(e["t_s"] for e in timeline if e["event"] == "at meeting point")
    t_land = next(e["t_s"] for e in timeline if e["event"] == "landed on deck")
    assert t_meet > t_inspected + 10, "the UGV was meant to arrive well after the inspection"
    assert t_land > t_meet, "the helicopter must wait for the UGV before landing"
    assert all(err <= 0.3 for err in summary["landing_errors_truth_m"]), summary["landing_errors_truth_m"]


def test_battery_runs_low_early(tmp_path):
    """The helicopter's battery monitor reads low during the first inspection (an injected fault):
    the planner stops the UGV, lands on it, recharges, and inspects again before going on."""
    towers = [{"name": "tower1", "kind": "tower", "north_m": 15.0, "east_m": -10.0, "height_m": 8.0},
              {"name": "tower2", "kind": "tower", "north_m": 15.0, "east_m": 10.0, "height_m": 8.0}]
    mission = write_mission(str(tmp_path), "cell_tower",
                            {"meet_point_ned": [20.0, 0.0], "ugv_speed_m_s": 0.5, "cruise_alt_m": 6.0,
                             "inspect_radius_m": 4.0, "recharge_to": 0.9}, towers)
    offset = 57
    run = PlannerRun(str(tmp_path), mission, offset, ["--speedup", "12", "--gcs-port", str(15000 + offset)])
    heli = None
    try:
        # Failure injection is enabled before the inspection starts, so the fault itself is one command.
        run.wait_line("airborne", 120)
        heli = Link(f"tcp:127.0.0.1:{5760 + 10 * (offset + 1)}")
        mark = heli.mark()
        heli.mav.param_set_send(heli.target[0], 1, b"SYS_FAILURE_EN", 1.401298464324817e-45,
                                M.MAV_PARAM_TYPE_INT32)
        heli.wait("PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN", 3.0, since=mark)
        run.wait_line("inspecting: tower=tower1", 120)
        assert heli.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_TYPE_WRONG).result == \
            M.MAV_RESULT_ACCEPTED
        run.wait_line("battery low", 60)
        run.wait_line("landed on deck", 120)
        # On the charger the monitor is repaired (the fault cleared): charging then shows.
        assert heli.command(M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_TYPE_OK).result == \
            M.MAV_RESULT_ACCEPTED
        assert run.finish() == 0, run.output()
    finally:
        if heli:
            heli.close()
        if run.proc.poll() is None:
            run.proc.kill()
    out = run.output()
    assert "battery low: battery=0.12, action=UGV stops; land on it, recharge, inspect again" in out, out
    assert out.count("inspected: tower=tower1") == 1 and "inspected: tower=tower2" in out, out
    assert out.index("battery low") < out.index("recharged") < out.index("inspected: tower=tower1"), out

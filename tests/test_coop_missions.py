"""The paper's two cooperative missions and the moving-platform landing, flown end to end by the
planner (`python -m gcs fly`) against a fresh stack, with assertions on what happened."""
import json
import math
import os
import subprocess
import sys

import pytest

from mcap.reader import make_reader

from gcs.report import at_time, read_truth
from tests.conftest import ROOT
from tests.test_records_stack import mavlogdump_count


def fly(tmp_path, name, offset, record=False, plant_link="hosted"):
    run_dir = os.path.join(tmp_path, f"{name}-{plant_link}")
    cmd = [sys.executable, "-m", "gcs", "fly", os.path.join(ROOT, "missions", f"{name}.json"), "--run-dir", run_dir,
           "--instance-offset", str(offset), "--gcs-port", str(15000 + offset), "--timeout", "600",
           "--plant-link", plant_link]
    if not record:
        cmd.append("--no-record")
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=700)
    assert done.returncode == 0, f"mission failed:\n{done.stdout}\n{done.stderr}\n" + \
        open(os.path.join(run_dir, "stack.log")).read()[-3000:]
    with open(os.path.join(run_dir, "summary.json")) as f:
        summary = json.load(f)
    for plot in ("map.png", "trajectory3d.png", "altitude_battery.png"):
        assert os.path.getsize(os.path.join(run_dir, plot)) > 10_000, f"{plot} missing or empty"
    return summary, read_truth(os.path.join(run_dir, "truth.csv")), done.stdout + f"\n[run dir {run_dir}]"


def check_recording(run_dir, sysids):
    """The run's recording: each vehicle's GCS-link tlog opens in pymavlink's mavlogdump.py and holds as
    many messages as the MCAP's decoded channels of that link (read with the mcap library)."""
    with open(os.path.join(run_dir, "run.mcap"), "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes, "the MCAP was not finalised with an index"
    for sysid in sysids:
        decoded = sum(summary.statistics.channel_message_counts.get(cid, 0) for cid, ch in summary.channels.items()
                      if ch.metadata.get("content") == "decoded" and ch.metadata.get("link") == "gcs"
                      and int(ch.metadata["vehicle"]) == sysid)
        count, _ = mavlogdump_count(os.path.join(run_dir, f"vehicle{sysid}-gcs.tlog"))
        assert count == decoded > 1000, f"vehicle {sysid}: mavlogdump decoded {count}, the MCAP holds {decoded}"


def events(summary, name):
    return [e for e in summary["timeline"] if e["event"] == name]


def test_cell_tower_mission(tmp_path):
    summary, tracks, out = fly(str(tmp_path), "cell_tower", 51, record=True)
    check_recording(os.path.join(str(tmp_path), "cell_tower-hosted"), [51 + 1, 51 + 2])
    assert [e["tower"] for e in events(summary, "inspected")] == ["tower1", "tower2"]
    landings = events(summary, "landed on deck")
    assert len(landings) == 2, out
    assert all(err <= 0.3 for err in summary["landing_errors_truth_m"]), summary["landing_errors_truth_m"]
    for ev in landings:      # the UGV was stopped at both landings
        row, prev = at_time(tracks[0], ev["t_s"]), at_time(tracks[0], ev["t_s"] - 1.0)
        assert math.hypot(row[1] - prev[1], row[2] - prev[2]) < 0.05, "UGV moved during the landing"
    before, after = summary["figures"]["battery_before_after_recharge"]
    assert after >= 0.98 > before, f"battery not recharged: {before} -> {after}"
    # The towers were circled: the helicopter came within inspection range of each.
    for tower in ({"n": 30, "e": -15}, {"n": 30, "e": 25}):
        closest = min(math.hypot(r[1] - tower["n"], r[2] - tower["e"]) for r in tracks[1])
        assert closest < 8.0, f"helicopter never came near the tower at {tower}"


def test_chemical_leak_mission(tmp_path):
    summary, tracks, out = fly(str(tmp_path), "chemical_leak", 52)
    samples = summary["figures"]["samples"]
    assert len(samples) == 9, out
    assert all(s["heli_distance_m"] <= 4.0 for s in samples), samples
    assert all(2.0 <= s["heli_height_m"] <= 4.5 for s in samples), samples
    # Truth: at every sample the helicopter was within 4 m horizontally and ~3 m above the UGV.
    for ev in events(summary, "sample taken"):
        h, u = at_time(tracks[1], ev["t_s"]), at_time(tracks[0], ev["t_s"])
        assert math.hypot(h[1] - u[1], h[2] - u[2]) <= 4.0
        assert 2.0 <= -(h[3] - u[3]) <= 4.5


def test_land_on_moving_platform(tmp_path):
    """On the moving deck, co-simulated (the plants in the autopilots, the deck exchanged at 50 Hz)
    as accurately as with the world stepping every plant and the PX4 simulator link at 400 Hz."""
    errors = {}
    for link, offset in (("hosted", 53), ("mavlink", 54)):
        summary, tracks, out = fly(str(tmp_path), "moving_landing", offset, plant_link=link)
        assert len(events(summary, "landed on deck")) == 1, out
        errors[link] = summary["landing_errors_truth_m"][0]
        touchdown = events(summary, "landed on deck")[0]["t_s"]
        before = at_time(tracks[0], touchdown - 2.0)
        at = at_time(tracks[0], touchdown)
        assert math.hypot(at[1] - before[1], at[2] - before[2]) > 1.0, f"{link}: the UGV was not moving at touchdown"
    assert errors["hosted"] <= 0.4 and errors["mavlink"] <= 0.4, errors
    assert errors["hosted"] <= errors["mavlink"] + 0.1, f"co-simulated landing less accurate: {errors}"


PAIR = {"ugv": {"kind": "rover", "index": 0}, "heli": {"kind": "heli", "index": 1}}
TOWERS = [{"name": "t1", "kind": "tower", "north_m": 10.0, "east_m": 0.0, "height_m": 8.0},
          {"name": "t2", "kind": "tower", "north_m": 10.0, "east_m": 10.0, "height_m": 8.0}]


@pytest.mark.parametrize("doc, field", [
    ({"application": "nope", "vehicles": {}}, "application"),
    ({"application": "cell_tower", "vehicles": {"ugv": {"kind": "rover", "index": 0}}}, "heli"),
    ({"application": "cell_tower", "vehicles": {"ugv": {"kind": "rover", "index": 0},
                                                 "heli": {"kind": "plane", "index": 1}}}, "heli.kind"),
    ({"application": "moving_landing", "vehicles": {"ugv": {"kind": "rover", "index": 0},
                                                    "heli": {"kind": "heli", "index": 1}},
      "parameters": {"ugv_speed": 2}}, "parameters.ugv_speed"),
    # Impossible values: refused by name and range before anything flies.
    ({"application": "moving_landing", "vehicles": PAIR, "parameters": {"ugv_speed_m_s": -5.0}},
     "parameters.ugv_speed_m_s: -5.0 outside 0.1..5"),
    ({"application": "moving_landing", "vehicles": PAIR, "parameters": {"takeoff_alt_m": float("nan")}},
     "parameters.takeoff_alt_m: nan is not a finite number"),
    ({"application": "cell_tower", "vehicles": PAIR, "parameters": {"recharge_to": 1.5}, "objects": TOWERS},
     "parameters.recharge_to: 1.5 outside"),
    ({"application": "cell_tower", "vehicles": PAIR, "parameters": {"battery_low": 0.5, "recharge_to": 0.4},
      "objects": TOWERS}, "parameters.battery_low: 0.5 must be below recharge_to 0.4"),
    ({"application": "cell_tower", "vehicles": PAIR, "parameters": {"meet_point_ned": [5000.0, 0.0]},
      "objects": TOWERS}, "parameters.meet_point_ned: (5000.0, 0.0) is more than 1000 m from home"),
    ({"application": "cell_tower", "vehicles": PAIR,
      "objects": [dict(TOWERS[0], height_m=-3.0), TOWERS[1]]}, "objects[0].height_m: -3.0 outside"),
])
def test_bad_mission_file_names_the_field(tmp_path, doc, field):
    path = os.path.join(tmp_path, "bad.json")
    with open(path, "w") as f:
        json.dump(doc, f)
    done = subprocess.run([sys.executable, "-m", "gcs", "fly", path, "--run-dir", str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and field in done.stderr, done.stderr

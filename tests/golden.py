"""Golden recordings: small recordings of a fixed scenario, made by the stack itself and committed
under tests/data/, that the tests replay into the planner's state tracking, compare a fresh run
against, and parse with pymavlink.

  python -m tests.golden record      (make record-golden) regenerate tests/data/golden_rover_course9/
  python -m tests.golden compare DIR compare a recording's trajectory with the golden one

The scenario: the rover mission of `make demo` (missions/ugv_course9.plan) preloaded and started by
the autopilot itself (--autostart, no GCS in the loop, so the run is a pure function of the seed),
70 s of simulated time, seed 3. Recorded: the GCS link (both directions) and the ground truth at
10 Hz, at --speedup 2: well within the autopilot's wall-clock cap on streams (50 Hz on average, in
bursts as large as a batch of steps), so every stream runs at its simulated-time rate. Kept:
vehicle1-gcs.tlog, run.json, and run.mcap with the ground-truth channels; about 270 kB in all.
"""
import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile

from records.recorder import MCAP_NAME
from records.recovery import rewrite

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GOLDEN_DIR = os.path.join(ROOT, "tests", "data", "golden_rover_course9")
PLAN = os.path.join("missions", "ugv_course9.plan")      # relative to ROOT: run.json is committed
SEED = 3
DURATION_S = 70.0
RECORD_SPEEDUP = "2"
RECORD_LINKS = "gcs"
TRUTH_RATE_HZ = 10.0
# Lockstep makes the same code and seed reproduce the trajectory bit for bit; these tolerances only
# absorb floating-point differences between machines (libm, numpy builds), never a behaviour change.
POSITION_TOLERANCE_M = 0.10
YAW_TOLERANCE_DEG = 2.0
EVENT_TOLERANCE_S = 0.05
REGENERATE = ("if the change is intended, regenerate the golden recording with `make record-golden` "
              "and commit tests/data/golden_rover_course9/")


def golden_tlog():
    names = [n for n in os.listdir(GOLDEN_DIR) if n.endswith("-gcs.tlog")]
    if len(names) != 1:
        raise FileNotFoundError(f"{GOLDEN_DIR}: expected one vehicle<N>-gcs.tlog, found {names}; run make record-golden")
    return os.path.join(GOLDEN_DIR, names[0])


def record(out_dir, offset, speedup=RECORD_SPEEDUP, params=None, extra=()):
    """Run the scenario with `python -m bridge up --record out_dir`; params: overrides for the
    autopilot's parameter file ({name: value}), as a user's --param-file would hold them."""
    param_dir = tempfile.mkdtemp(prefix="golden-params-")
    if params:
        with open(os.path.join(param_dir, f"rover-{offset + 1}.json"), "w") as f:
            json.dump(params, f)
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", "rover", "--speedup", str(speedup),
           "--seed", str(SEED), "--duration", str(DURATION_S), "--mission", PLAN, "--autostart",
           "--instance-offset", str(offset), "--gcs-port", str(15000 + offset), "--param-dir", param_dir,
           "--record", out_dir, "--record-links", RECORD_LINKS, "--record-truth-rate", str(TRUTH_RATE_HZ),
           "--quiet", *extra]
    try:
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    finally:
        shutil.rmtree(param_dir, ignore_errors=True)
    if done.returncode != 0:
        raise RuntimeError(f"scenario run failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return out_dir


def truth_track(path):
    """{time [ms]: (north, east, yaw_deg)} of the first vehicle's ground truth in a recording."""
    from records import open_recording
    samples = list(open_recording(path).truth())
    if not samples:
        raise AssertionError(f"{path}: the recording holds no ground truth")
    first = samples[0].vehicle
    return {round(s.t_s * 1000): (s.north_m, s.east_m, s.yaw_deg) for s in samples if s.vehicle == first}


def compare(golden_path, new_path):
    """Differences of the new run's trajectory from the golden one beyond the tolerances, as
    sentences (empty: the same behaviour)."""
    golden, new = truth_track(golden_path), truth_track(new_path)
    common = sorted(set(golden) & set(new))
    problems = []
    if len(common) < 0.95 * len(golden):
        problems.append(f"only {len(common)} of the golden recording's {len(golden)} truth samples have a "
                        f"counterpart in the new run (did it run for {DURATION_S:.0f} s?)")
    worst_pos = max(((math.hypot(golden[t][0] - new[t][0], golden[t][1] - new[t][1]), t) for t in common),
                    default=(0.0, 0))
    worst_yaw = max(((abs((golden[t][2] - new[t][2] + 180) % 360 - 180), t) for t in common), default=(0.0, 0))
    if worst_pos[0] > POSITION_TOLERANCE_M:
        t = worst_pos[1]
        problems.append(f"position differs by {worst_pos[0]:.3f} m at t={t / 1000:.1f} s (tolerance "
                        f"{POSITION_TOLERANCE_M} m): golden N {golden[t][0]:.2f} E {golden[t][1]:.2f}, "
                        f"now N {new[t][0]:.2f} E {new[t][1]:.2f}")
    if worst_yaw[0] > YAW_TOLERANCE_DEG:
        t = worst_yaw[1]
        problems.append(f"heading differs by {worst_yaw[0]:.1f} deg at t={t / 1000:.1f} s "
                        f"(tolerance {YAW_TOLERANCE_DEG} deg)")
    return problems


def planner_events(path):
    """What the planner's state tracking (gcs.vehicle.Vehicle, fed every message the vehicle sent on
    its GCS link) derives, as (simulated time [s], what, value): readiness to arm with a home
    position (the planner's cue to upload and arm), arming, modes, mission state, items reached."""
    from gcs.vehicle import Vehicle
    from records import open_recording
    tracker, events = None, []
    before = {"ready": False, "armed": False, "mode": "?", "mission_state": 0, "reached": ()}   # a new Vehicle
    for m in open_recording(path).messages(link="gcs", direction="out"):
        if tracker is None:
            tracker = Vehicle(None, m.vehicle)
        tracker.handle(m.msg)
        s = tracker.state
        now = {"ready": bool(tracker.ready_to_arm and s.home), "armed": s.armed, "mode": s.mode,
               "mission_state": s.mission_state, "reached": tuple(s.reached)}
        for key, value in now.items():
            if before.get(key) != value and not (key == "reached" and not value):
                events.append((m.sim_time_s, key, value[-1] if key == "reached" else value))
        before = now
    return events


def compare_events(golden_events, new_events, tolerance_s=EVENT_TOLERANCE_S):
    """Differences in the event-driven messages (sent at once, so exact in simulated time even at
    --speedup max): arming, modes, mission state, items reached."""
    keep = ("armed", "mode", "mission_state", "reached")
    old = [e for e in golden_events if e[1] in keep]
    new = [e for e in new_events if e[1] in keep]
    if [e[1:] for e in old] != [e[1:] for e in new]:
        return [f"the vehicle's events changed: golden {[e[1:] for e in old]}, now {[e[1:] for e in new]}"]
    return [f"{what} {value} at t={b:.2f} s, golden t={a:.2f} s (tolerance {tolerance_s} s)"
            for (a, what, value), (b, _, _) in zip(old, new) if abs(a - b) > tolerance_s]


def regression_report(problems):
    return ("REGRESSION: the rover no longer does what the golden recording shows:\n  " + "\n  ".join(problems)
            + "\n" + REGENERATE)


def regenerate(offset):
    tmp = tempfile.mkdtemp(prefix="golden-")
    try:
        record(tmp, offset)
        if os.path.isdir(GOLDEN_DIR):
            shutil.rmtree(GOLDEN_DIR)
        os.makedirs(GOLDEN_DIR)
        for name in os.listdir(tmp):
            if name.endswith((".tlog", ".json")):
                shutil.copy(os.path.join(tmp, name), os.path.join(GOLDEN_DIR, name))
        # The MCAP keeps the ground truth only: its copy of the GCS link (raw and decoded) would
        # triple the golden data, and the tlog beside it holds every one of those frames.
        rewrite(os.path.join(tmp, MCAP_NAME), os.path.join(GOLDEN_DIR, MCAP_NAME),
                keep_channel=lambda channel: channel.metadata.get("content") == "truth")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    sizes = {n: os.path.getsize(os.path.join(GOLDEN_DIR, n)) for n in sorted(os.listdir(GOLDEN_DIR))}
    for name, size in sizes.items():
        print(f"  {os.path.relpath(os.path.join(GOLDEN_DIR, name), ROOT)}  {size / 1000:.0f} kB")
    print(f"golden recording: {sum(sizes.values()) / 1000:.0f} kB in all")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tests.golden", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("record", help="regenerate tests/data/golden_rover_course9/ (make record-golden)")
    r.add_argument("--instance-offset", type=int, default=0,
                   help="port offset of the scenario's stack (default 0: sysid 1, as a lone vehicle has)")
    c = sub.add_parser("compare", help="compare a recording's trajectory with the golden one")
    c.add_argument("recording")
    args = ap.parse_args(argv)
    if args.command == "record":
        try:
            regenerate(args.instance_offset)
        except RuntimeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        return 0
    problems = compare(GOLDEN_DIR, args.recording) + compare_events(planner_events(golden_tlog()),
                                                                     planner_events(args.recording))
    print(regression_report(problems) if problems else "same behaviour as the golden recording (within tolerance)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

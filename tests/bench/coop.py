"""Cooperative figures: touchdown error of the helicopter landing on the UGV moving at 1 m/s (and
2 m/s), over many seeds, from the world's ground truth (reference L3/L4: <= 0.4 m / <= 0.5 m)."""
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile

from gcs.report import at_time, read_truth

NAME = "coop"
DECK_HEIGHT_M = 0.45          # bridge/plants/ugv.py UgvParams.deck_height_m
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def one_landing(tmp, seed, speed, offset):
    mission = os.path.join(tmp, f"moving-{speed}.json")
    with open(os.path.join(ROOT, "missions", "moving_landing.json")) as f:
        doc = json.load(f)
    doc["parameters"]["ugv_speed_m_s"] = speed
    with open(mission, "w") as f:
        json.dump(doc, f)
    run_dir = os.path.join(tmp, f"run-{speed}-{seed}")
    cmd = [sys.executable, "-m", "gcs", "fly", mission, "--seed", str(seed), "--run-dir", run_dir, "--no-record",
           "--instance-offset", str(offset), "--gcs-port", str(15000 + offset), "--timeout", "300"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=400)
    if done.returncode != 0:
        tail = (done.stdout + done.stderr).strip().splitlines()[-12:]
        print(f"  seed {seed} at {speed} m/s: the planner exited {done.returncode}; its last lines:")
        print("\n".join("    " + line for line in tail))
        return None
    with open(os.path.join(run_dir, "summary.json")) as f:
        summary = json.load(f)
    tracks = read_truth(os.path.join(run_dir, "truth.csv"))
    t_start = next(e["t_s"] for e in summary["timeline"] if e["event"] == "landing on deck")
    # Contact: the first truth sample after the descent began with the skids at the deck (the CG
    # rests ~0.29 m above it); relative velocity over the 0.2 s before it.
    contact = next((row for row in tracks[1] if row[0] > t_start and
                    row[3] - (at_time(tracks[0], row[0])[3] - DECK_HEIGHT_M) > -0.32), tracks[1][-1])
    t = contact[0]
    h0, h1 = at_time(tracks[1], t - 0.2), contact
    u0, u1 = at_time(tracks[0], t - 0.2), at_time(tracks[0], t)
    rel = math.hypot((h1[1] - h0[1]) - (u1[1] - u0[1]), (h1[2] - h0[2]) - (u1[2] - u0[2])) / max(h1[0] - h0[0], 1e-3)
    return summary["landing_errors_truth_m"][0], rel


def run(quick=False):
    tmp = tempfile.mkdtemp(prefix="bench-coop-")
    seeds = range(3) if quick else range(10)
    failures = 0
    for speed, target in ((1.0, 0.4), (2.0, 0.5)):
        results = [one_landing(tmp, s, speed, 60 + s) for s in seeds]
        landed = [r for r in results if r is not None]
        errors = sorted(e for e, _ in landed)
        print(f"\n[coop] landing on the UGV at {speed} m/s, {len(seeds)} seeds (target <= {target} m, "
              f"relative speed <= 0.3 m/s)")
        if not errors:
            print("  no landing completed   MISSED")
            failures += 1
            continue
        p95 = errors[min(len(errors) - 1, math.ceil(0.95 * len(errors)) - 1)]
        rel = [r for _, r in landed]
        ok = len(landed) == len(results) and p95 <= target and max(rel) <= 0.3
        print(f"  landed {len(landed)}/{len(results)}; touchdown error mean {statistics.mean(errors):.3f} m, "
              f"95th pct {p95:.3f} m, max {errors[-1]:.3f} m; relative speed max {max(rel):.2f} m/s   "
              f"{'ok' if ok else 'MISSED'}")
        print("  errors: " + " ".join(f"{e:.2f}" for e in errors))
        failures += int(not ok)
    return failures

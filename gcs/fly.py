"""`python -m gcs fly missions/<name>.json`: bring up the vehicles a cooperative mission names, fly it
to the end with the planner, and write the report (summary.json, plots) into runs/<timestamp>/."""
import os
import sys
import time

from .applications import APPLICATIONS
from .connection import Connection
from .coop import MissionFileError, load
from .planner import PlanAborted, Planner, PlanTimeout
from .report import write
from .stack import ROOT, Stack


def main(args):
    try:
        mission = load(args.mission)
    except MissionFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    run_dir = args.run_dir or os.path.join(ROOT, "runs", time.strftime("%Y%m%d-%H%M%S"))
    os.makedirs(run_dir, exist_ok=True)
    say = lambda text: print(text, flush=True)
    say(f"fly: {mission.name} ({mission.application}), speed-up {args.speedup}, run {run_dir}")
    stack = None
    if args.connect is None:
        stack = Stack(run_dir, mission.kinds_in_order(), args.speedup, args.seed, args.stack_gcs_port or args.gcs_port,
                      args.instance_offset, extra=("--plant-link", args.plant_link), record=not args.no_record)
        url = f"udpin:127.0.0.1:{args.gcs_port}"
    else:
        url = args.connect
    conn = Connection(url)
    code = 0
    try:
        roles = {name: conn.wait_vehicle(role.sysid + args.instance_offset, timeout=30)
                 for name, role in mission.roles.items()}
        planner = Planner(conn, roles, say, wall_limit_s=args.timeout)
        started = time.monotonic()
        figures = APPLICATIONS[mission.application](planner, mission)
        wall = time.monotonic() - started
        planner.event("plan", "mission complete", wall_s=round(wall, 1))
    except (PlanTimeout, PlanAborted, TimeoutError) as exc:
        print(f"error: mission stopped: {exc}", file=sys.stderr)
        figures, code = {"stopped": str(exc)}, 1
        planner = locals().get("planner")
    finally:
        conn.close()
        if stack:
            stack.stop()
            problem = stack.recording_incomplete()
            if problem:
                print(f"warning: {problem}", file=sys.stderr, flush=True)
    if stack and planner is not None:
        summary = write(run_dir, mission, planner.timeline, figures, mission.roles)
        say(f"report: {os.path.join(run_dir, 'summary.json')} (+ map.png, trajectory3d.png, altitude_battery.png)")
        say(f"simulated {summary['sim_duration_s']} s; distances {summary['distance_m']}; "
            f"landing errors (truth) {summary['landing_errors_truth_m']}")
    return code

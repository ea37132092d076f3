"""python -m gcs: the ground-control mission planner.

  python -m gcs demo                 bring up a UGV and fly the sampling course, with a report
  python -m gcs fly missions/cell_tower.json    fly a cooperative mission (brings up its vehicles)
  python -m gcs replay runs/<run>    play a recorded run back onto UDP 14550 (QGroundControl)
"""
import argparse
import sys

from . import demo, fly, replay


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m gcs", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fly the UGV sampling course on the internal plant and report")
    d.add_argument("--plan", default=demo.DEFAULT_PLAN, help="mission file (.plan or QGC WPL)")
    d.add_argument("--speedup", default="max", help="simulation speed-up: a factor or max (default max)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--gcs-port", type=int, default=14600,
                   help="UDP port this planner listens on (default 14600, so a running QGC keeps 14550)")
    d.add_argument("--instance-offset", type=int, default=0)
    d.add_argument("--timeout", type=float, default=600, help="wall-clock limit for the mission [s]")
    f = sub.add_parser("fly", help="fly a cooperative mission file (missions/*.json)")
    f.add_argument("mission", help="cooperative mission file")
    f.add_argument("--speedup", default="max", help="simulation speed-up: a factor or max (default max)")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--gcs-port", type=int, default=14600, help="UDP port this planner listens on")
    f.add_argument("--stack-gcs-port", type=int,
                   help="UDP port the vehicles send to (default: --gcs-port; differs behind a relay)")
    f.add_argument("--instance-offset", type=int, default=0)
    f.add_argument("--connect", help="use a running stack at this pymavlink URL instead of starting one")
    f.add_argument("--run-dir", help="where the report goes (default runs/<timestamp>)")
    f.add_argument("--no-record", action="store_true", help="do not record the run's telemetry")
    f.add_argument("--plant-link", choices=["hosted", "mavlink"], default="hosted",
                   help="the stack's plant link (bridge up --plant-link): hosted (default) or mavlink")
    f.add_argument("--timeout", type=float, default=1800, help="wall-clock limit [s]")
    r = sub.add_parser("replay", help="play a recording (tlog or MCAP) back onto a UDP port for QGC / MAVProxy",
                       description=replay.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_arguments(r)
    args = ap.parse_args(argv)
    if args.command == "replay":
        sys.exit(replay.main(args))
    if args.command == "demo":
        sys.exit(demo.main(args))
    if args.command == "fly":
        sys.exit(fly.main(args))


if __name__ == "__main__":
    main()

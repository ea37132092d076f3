"""python -m firmware_sim: run one simulated autopilot (normally started by `python -m bridge up`).

Ports default to DESIGN section 1 for the given --instance: MAVSDK UDP 14540+i (send, from 14580+i),
GCS UDP 14550 (send, from 18570+i), GCS TCP 5760+10i (listen), and with `--plant mavlink` the PX4
simulator link, TCP 4560+i (connect). With `--plant hosted` the vehicle's plant runs in this process
(bridge's plant library) and meets the world on an inherited co-simulation link.

This entry point composes the autopilot with its plant: the only place firmware_sim meets bridge.
"""
import argparse
import os
import signal
import sys

from bridge import hosted
from missions.formats import PlanError, read_any
from records.tap import TapSender, parse_address

from .autopilot import Autopilot
from .links import PortInUse
from .plant_link import PlantLink


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m firmware_sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle", default="rover", choices=["rover", "heli"], help="vehicle kind (default rover)")
    ap.add_argument("--instance", type=int, default=0, help="instance number i (ports and default sysid)")
    ap.add_argument("--sysid", type=int, help="MAVLink system id (default i+1)")
    ap.add_argument("--host", default="127.0.0.1", help="address to bind the GCS links to")
    ap.add_argument("--sim-host", default="127.0.0.1", help="simulator (bridge) address")
    ap.add_argument("--gcs-host", default="127.0.0.1", help="where QGC/MAVProxy/gcs listen")
    ap.add_argument("--gcs-port", type=int, default=14550, help="GCS UDP port (default 14550)")
    ap.add_argument("--offboard-host", default="127.0.0.1", help="where MAVSDK listens")
    ap.add_argument("--offboard-local-port", type=int, help="the offboard link's own UDP port (default 14580+i)")
    ap.add_argument("--param-file", help="parameter storage (default var/params/<vehicle>-<sysid>.json)")
    ap.add_argument("--mission", help="load this .plan or QGC WPL file at start")
    ap.add_argument("--autostart", action="store_true",
                    help="arm and start the loaded mission as soon as the vehicle is ready")
    ap.add_argument("--profile", metavar="FILE", help="write a cProfile of the run to FILE on exit")
    ap.add_argument("--tap", metavar="HOST:PORT",
                    help="send a copy of every packet on the GCS links to a recorder (python -m bridge up --record)")
    ap.add_argument("--tap-plant", action="store_true",
                    help="with --tap, the plant link too (our bridge records it from its own end)")
    ap.add_argument("--plant", choices=["mavlink", "hosted"], default="mavlink",
                    help="mavlink: a simulator on the PX4 simulator link, TCP 4560+i (default); hosted: the "
                         "internal plant in this process, co-simulated with the world (bridge up sets it up)")
    hosted.add_arguments(ap)
    return ap.parse_args(argv)


def make_plant(args, sysid, log):
    if args.plant == "mavlink":
        return PlantLink(args.sim_host, 4560 + args.instance, sysid, log)
    return hosted.from_args(args, args.vehicle, sysid, log)


def main(argv=None):
    args = parse_args(argv)
    i = args.instance
    sysid = args.sysid or i + 1
    if not 1 <= sysid <= 254:
        sys.exit(f"error: sysid {sysid} outside 1..254")
    param_file = args.param_file or os.path.join("var", "params", f"{args.vehicle}-{sysid}.json")
    log = lambda text: print(text, flush=True)      # noqa: E731
    try:
        plant = make_plant(args, sysid, log)
    except ValueError as exc:
        sys.exit(f"error: {exc}")
    try:
        ap = Autopilot(args.vehicle, sysid, plant, (args.gcs_host, args.gcs_port),
                       (args.host, 18570 + i), (args.offboard_host, 14540 + i),
                       (args.host, args.offboard_local_port or 14580 + i),
                       (args.host, 5760 + 10 * i), param_file=param_file, log=log)
    except PortInUse as exc:
        sys.exit(f"error: {args.vehicle}{sysid}: {exc.strerror}")
    except OSError as exc:
        sys.exit(f"error: cannot open the autopilot's ports ({exc}); is another instance running?")
    tap = attach_tap(ap, args, sysid) if args.tap else None      # before anything is sent
    if args.mission:
        try:
            ap.load_plan(read_any(args.mission))
        except (OSError, PlanError, ValueError) as exc:
            sys.exit(f"error: cannot load mission {args.mission}: {exc}")
        ap.autostart = args.autostart
    elif args.autostart:
        sys.exit("error: --autostart needs --mission")
    signal.signal(signal.SIGTERM, ap.stop)
    signal.signal(signal.SIGINT, ap.stop)
    where = f"plant tcp {args.sim_host}:{4560 + i}" if args.plant == "mavlink" else "plant hosted"
    print(f"[{args.vehicle}{sysid}] autopilot up: sysid {sysid}, {where}, "
          f"gcs udp ->{args.gcs_port}, mavsdk udp ->{14540 + i}, tcp :{5760 + 10 * i}", flush=True)
    if args.profile:
        import cProfile
        profiler = cProfile.Profile()
        profiler.runcall(ap.run)
        profiler.dump_stats(args.profile)
    else:
        ap.run()
    if tap:
        tap.close()
        if tap.dropped:
            print(f"[{args.vehicle}{sysid}] recording tap: {tap.dropped} of {tap.dropped + tap.sent} packets "
                  "dropped (recorder gone or too slow)", flush=True)


def attach_tap(ap, args, sysid):
    try:
        address = parse_address(args.tap)
    except ValueError as exc:
        sys.exit(f"error: --tap: {exc}")
    links = {"gcs", "offboard", "tcp"} | ({"plant"} if args.tap_plant else set())
    try:
        tap = TapSender(address, sysid, lambda: ap.clock.sim_s, links)
    except OSError as exc:
        sys.exit(f"error: --tap {args.tap}: {exc}")
    ap.attach_tap(tap)
    return tap


if __name__ == "__main__":
    main()

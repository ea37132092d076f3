"""`python -m bridge up`: start the world and one autopilot process per vehicle, print the
endpoints, supervise the autopilots (--on-crash), and stop everything cleanly on Ctrl-C or SIGTERM."""
import argparse
import math
import os
import signal
import subprocess
import sys
import time

from records.session import ALL_LINKS, RunRecording

from . import cores, cosim
from .launcher import Launcher
from .plants import xplane_plant
from .ports import far_offboard, ports_for
from .sensors import SensorNoise
from .supervisor import RESTART_WINDOW_S, RESTARTS_MAX, Supervisor
from .truthlog import TruthLog
from .vehicles import KINDS
from .world import VehicleSpec, WindSpec, World

SPAWN_SPACING_M = 3.0           # between neighbours of the spawn grid
SPAWN_ROW = 10                  # vehicles per row of the grid
DEFAULT_HOME = (39.6766, -104.9619, 1640.0)     # University of Denver campus, where the paper flew
CONNECT_DEADLINE_S = 30.0       # for the autopilots to come up, plus CONNECT_PER_VEHICLE_S each
CONNECT_PER_VEHICLE_S = 0.5


def parse_home(text):
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("expected LAT,LON,ALT_M, e.g. 39.6766,-104.9619,1640") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and -500 < alt < 9000):
        raise argparse.ArgumentTypeError(f"home {text} is not a place on Earth")
    return lat, lon, alt


def parse_speedup(text):
    if text == "max":
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError("expected a number or 'max'") from None
    if not value > 0:
        raise argparse.ArgumentTypeError("speed-up must be > 0")
    return value


def parse_cpu(text):
    try:
        return cores.parse_cpu(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def parse_vehicles(text):
    """'rover,heli', with counts: 'heli*100', 'rover*10,heli*10'."""
    kinds = []
    for item in (v.strip() for v in text.split(",")):
        if not item:
            continue
        kind, star, count = item.partition("*")
        kind = kind.strip()
        if kind not in KINDS:
            raise argparse.ArgumentTypeError(f"unknown vehicle {kind!r}; known: {', '.join(KINDS)}")
        try:
            n = int(count) if star else 1
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item!r}: a count is a whole number, e.g. heli*10") from None
        if not 1 <= n <= 254:
            raise argparse.ArgumentTypeError(f"{item!r}: count {n} outside 1..254")
        kinds += [kind] * n
    if not kinds:
        raise argparse.ArgumentTypeError("name at least one vehicle")
    if len(kinds) > 254:
        raise argparse.ArgumentTypeError(f"{len(kinds)} vehicles: at most 254 (MAVLink system ids)")
    return kinds


def parse_wind(text):
    parts = text.split(",")
    try:
        speed, direction = float(parts[0]), float(parts[1])
    except (ValueError, IndexError):
        raise argparse.ArgumentTypeError("expected SPEED_M_S,DIR_FROM_DEG[,TURBULENCE]") from None
    turbulence = parts[2] if len(parts) > 2 else "none"
    if turbulence not in ("none", "light", "moderate", "severe") or not 0 <= speed <= 30:
        raise argparse.ArgumentTypeError("wind speed 0..30 m/s, turbulence none|light|moderate|severe")
    return WindSpec(speed, direction, turbulence)


def spawn_points(kinds):
    """Rovers on a grid (rows of SPAWN_ROW, SPAWN_SPACING_M apart); the n-th helicopter starts on the
    n-th rover's deck, and helicopters beyond the rovers' count on a grid spot of their own, north
    of the rovers."""
    rovers = [i for i, k in enumerate(kinds) if k == "rover"]
    helis = [i for i, k in enumerate(kinds) if k == "heli"]
    points = [None] * len(kinds)

    def grid(n, first_row):
        return (SPAWN_SPACING_M * (first_row + n // SPAWN_ROW), SPAWN_SPACING_M * (n % SPAWN_ROW), 0.0)
    for n, i in enumerate(rovers):
        points[i] = grid(n, 0)
    rover_rows = -(-len(rovers) // SPAWN_ROW)
    for n, i in enumerate(helis):
        points[i] = points[rovers[n]] if n < len(rovers) else grid(n - len(rovers), rover_rows)
    return points


def parse_links(text):
    links = [v.strip() for v in text.split(",") if v.strip()]
    unknown = [v for v in links if v not in ALL_LINKS]
    if unknown or not links:
        raise argparse.ArgumentTypeError(f"unknown link {', '.join(unknown) or '(none)'}; known: {', '.join(ALL_LINKS)}")
    return links


def parse_missions(values):
    """--mission 0=path or --mission path (vehicle 0)."""
    result = {}
    for value in values or []:
        index, sep, path = value.partition("=")
        if not sep:
            index, path = "0", value
        result[int(index)] = path
    return result


def build_parser():
    ap = argparse.ArgumentParser(prog="python -m bridge up", description=__doc__)
    ap.add_argument("--vehicles", type=parse_vehicles, default=["rover"],
                    help="vehicle kinds in order, e.g. rover (vehicle i gets sysid i+1)")
    ap.add_argument("--speedup", type=parse_speedup, default=1.0,
                    help="simulated seconds per wall second: 1 (default, for QGC), any factor, or max")
    ap.add_argument("--cpu", type=parse_cpu, default="auto",
                    help="core placement: auto (default: one core for the world and every autopilot at "
                         "--speedup max, where they take turns; the kernel's choice when paced), all, or a "
                         "core number")
    ap.add_argument("--home", type=parse_home, default=DEFAULT_HOME, help="LAT,LON,ALT_M of the world origin")
    ap.add_argument("--seed", type=int, default=0, help="random seed of sensors and wind (default 0)")
    ap.add_argument("--instance-offset", type=int, default=0,
                    help="shift every port and sysid by K, to run a second stack side by side")
    ap.add_argument("--sysid-base", type=int, default=None,
                    help="system id of the first vehicle (default: the instance offset + 1); a second "
                         "stack on its own GCS port may reuse the ids of the first")
    ap.add_argument("--host", default="127.0.0.1", help="address to bind all links to (default loopback)")
    ap.add_argument("--gcs-port", type=int, default=14550, help="UDP port the GCS listens on")
    ap.add_argument("--sensor-rate", type=float, help="control-cycle (HIL_SENSOR) rate of every vehicle [Hz] "
                    "(default: rover 50, heli 400)")
    ap.add_argument("--plant-link", choices=["hosted", "mavlink"], default="hosted",
                    help="hosted (default): each vehicle's internal plant runs in its autopilot's process and "
                         "meets the world every co-simulation step; mavlink: the world steps it and serves the "
                         "PX4 simulator link, TCP 4560+i, as for X-Plane")
    ap.add_argument("--cosim-rate", type=float, default=cosim.DEFAULT_RATE_HZ, metavar="HZ",
                    help=f"co-simulation steps per simulated second (default {cosim.DEFAULT_RATE_HZ:g})")
    ap.add_argument("--noise", default="default", choices=["default", "rtk", "truth"], help="sensor noise preset")
    ap.add_argument("--wind", type=parse_wind, default=WindSpec(),
                    help="SPEED_M_S,DIR_FROM_DEG[,none|light|moderate|severe]: mean wind and Dryden turbulence")
    ap.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    ap.add_argument("--mission", action="append", metavar="[INDEX=]FILE",
                    help="preload a .plan / WPL file into vehicle INDEX (default 0)")
    ap.add_argument("--autostart", action="store_true", help="arm and start preloaded missions when ready")
    ap.add_argument("--truth-log", metavar="CSV", help="write every vehicle's ground truth at 50 Hz")
    ap.add_argument("--record", metavar="DIR",
                    help="record every link and the ground truth into DIR (run.mcap, one .tlog per vehicle link)")
    ap.add_argument("--record-links", type=parse_links, default=list(ALL_LINKS),
                    help=f"links to record, comma-separated (default {','.join(ALL_LINKS)})")
    ap.add_argument("--record-truth-rate", type=float, default=50.0, metavar="HZ",
                    help="ground-truth rate in the recording [Hz, simulated time] (default 50, 0 = none)")
    xplane_plant.add_arguments(ap)
    ap.add_argument("--param-dir", default=os.path.join("var", "params"), help="where autopilots keep params")
    ap.add_argument("--on-crash", choices=["restart", "stop"], default="restart",
                    help="an autopilot that dies while the stack runs: restart it where its vehicle stands, with "
                         f"its parameters and mission (default; at most {RESTARTS_MAX} times in "
                         f"{RESTART_WINDOW_S:g} s, then the others fly on without it), or stop the stack (exit 1)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


def vehicle_ports(args, index):
    """The ports and system id of the stack's vehicle `index` (bridge/ports.py)."""
    last = args.instance_offset + len(args.vehicles) - 1
    return ports_for(index, args.instance_offset, args.gcs_port, args.sysid_base, far_offboard(last))


def endpoint_table(args):
    kinds, host = args.vehicles, args.host
    rows = [f"{'vehicle':<8} {'sysid':>5}  {'plant (TCP)':<16} {'MAVSDK (UDP)':<24} {'GCS (UDP)':<24} GCS (TCP)"]
    for i, kind in enumerate(kinds):
        p = vehicle_ports(args, i)
        rows.append(f"{kind:<8} {p.sysid:>5}  {host}:{p.plant_tcp:<6} "
                    f"{'udpin://0.0.0.0:' + str(p.offboard_udp):<24} {'udp:' + host + ':' + str(p.gcs_udp):<24} "
                    f"tcp:{host}:{p.gcs_tcp}")
    return "\n".join(rows)


def vehicle_name(args, index):
    """'vehicle 1 (heli, sysid 2)', as the console names it."""
    return f"vehicle {index} ({args.vehicles[index]}, sysid {vehicle_ports(args, index).sysid})"


def autopilot_argv(index, spec, args, tap=None, resume=None):
    """The vehicle's `python -m firmware_sim` options ("{fd0}": its end of the co-simulation link).
    resume: ((north, east, down) [m], yaw [rad]) for a restarted autopilot, whose plant starts where
    the vehicle stood; it holds its stored mission instead of the preloaded one (no --autostart)."""
    p = vehicle_ports(args, index)
    north, east, yaw_rad = (*spec.spawn_ned_m[:2], spec.spawn_yaw_rad) if resume is None else \
        (*resume[0][:2], resume[1])
    argv = ["--vehicle", spec.kind, "--instance", str(p.instance), "--offboard-local-port", str(p.offboard_local),
            "--sysid", str(p.sysid), "--host", args.host, "--sim-host", args.host, "--gcs-port", str(args.gcs_port),
            "--param-file", os.path.join(args.param_dir, f"{spec.kind}-{p.sysid}.json")]
    if spec.hosted:
        wind = args.wind
        argv += ["--plant", "hosted", "--cosim-fd", "{fd0}", "--index", str(index), "--world-seed", str(args.seed),
                 # One token: a value starting with "-" (a spawn south or west of the origin) is no option.
                 "--spawn=" + ",".join(repr(float(v)) for v in (north, east, math.degrees(yaw_rad))),
                 "--noise", args.noise, "--wind", f"{wind.speed_m_s!r},{wind.dir_from_deg!r},{wind.turbulence}",
                 "--home", ",".join(repr(float(v)) for v in args.home)]
        if args.sensor_rate:
            argv += ["--sensor-rate", repr(args.sensor_rate)]
    mission = args.missions.get(index) if resume is None else None
    if mission:
        argv += ["--mission", mission] + (["--autostart"] if args.autostart else [])
    if tap:
        argv += ["--tap", tap]
    return argv


def start_recording(world, args):
    sysids = [vehicle_ports(args, i).sysid for i in range(len(args.vehicles))]
    try:
        return RunRecording(world, args.record, sysids, home=args.home, links=args.record_links,
                            truth_rate_hz=args.record_truth_rate,
                            metadata={"seed": args.seed, "speedup": str(args.speedup), "missions": args.missions})
    except OSError as exc:
        sys.exit(f"error: cannot record into {args.record}: {exc}")


def wait_until_up(world, supervisor, started, stopping):
    """Until every autopilot has connected (0), or one died or the deadline passed first (1: said)."""
    vehicles = len(world.slots)
    deadline = started + CONNECT_DEADLINE_S + CONNECT_PER_VEHICLE_S * vehicles
    while not world.all_connected() and not stopping:
        failure = supervisor.starting_failure()
        if failure or time.monotonic() > deadline:
            missing = ", ".join(s.label for s in world.slots if not s.ready)
            print(f"error: {failure or 'an autopilot did not connect in time'} ({missing} not up)",
                  file=sys.stderr, flush=True)
            return 1
        world._poll(0.2)
    return 0


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] != "up":
        print("usage: python -m bridge up [options]   (python -m bridge up --help)", file=sys.stderr)
        sys.exit(2)
    args = build_parser().parse_args(argv[1:])
    args.missions = parse_missions(args.mission)
    first, last = vehicle_ports(args, 0).sysid, vehicle_ports(args, len(args.vehicles) - 1).sysid
    if first < 1 or last > 254:
        sys.exit(f"error: system ids {first}..{last} of {len(args.vehicles)} vehicles fall outside 1..254 "
                 "(a second stack beside the first: --sysid-base 1 with its own --gcs-port)")
    spawns = spawn_points(args.vehicles)
    specs = [VehicleSpec(kind, vehicle_ports(args, i).plant_tcp, spawn_ned_m=spawns[i],
                         sensor_rate_hz=args.sensor_rate, hosted=args.plant_link == "hosted",
                         sysid=vehicle_ports(args, i).sysid) for i, kind in enumerate(args.vehicles)]
    log = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    try:     # X-Plane vehicles: one link per vehicle, on its fixed local port
        xplane = xplane_plant.make_plants(args, [vehicle_ports(args, i).xplane_udp for i in range(len(specs))], log)
    except ValueError as exc:
        sys.exit(f"error: {exc}")
    except OSError as exc:
        sys.exit(f"error: cannot open the X-Plane link ports ({exc}); is another stack running? "
                 "(use --instance-offset)")
    for i, plant in xplane.items():
        specs[i].plant = plant
        specs[i].hosted = False                   # X-Plane is stepped by the world, on the simulator link
    try:
        world = World(specs, home=args.home, seed=args.seed, speedup=args.speedup, bind_host=args.host,
                      noise=SensorNoise.preset(args.noise), log=log, wind=args.wind, cosim_rate_hz=args.cosim_rate)
    except ValueError as exc:
        sys.exit(f"error: {exc}")
    except OSError as exc:
        sys.exit(f"error: cannot open the plant ports ({exc}); is another stack running? "
                 "(use --instance-offset)")
    if xplane and len(specs) > 1:
        world.observers.append(xplane_plant.TrafficFeed())     # the others as AI aircraft in each X-Plane
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(True))
    recording = start_recording(world, args) if args.record else None
    tap = recording.tap_address if recording else None
    started = time.monotonic()
    launcher = Launcher()
    placement = {"core": None}

    def start_vehicle(index, restart):
        """Vehicle index's autopilot; a restarted one resumes where the world holds its vehicle."""
        end = world.relink(index) if restart else world.vehicle_ends.pop(index, None)
        resume = world.resume_pose(index) if restart else None
        child = launcher.start(autopilot_argv(index, specs[index], args, tap, resume), [end.fileno()] if end else [])
        if end:
            end.close()                           # the vehicle holds it now: its exit closes the link
        if restart:
            cores.pin(child.pid, placement["core"])
        return child

    supervisor = Supervisor(launcher, start_vehicle, [vehicle_name(args, i) for i in range(len(specs))],
                            world.has_run,
                            on_crash=args.on_crash, clock_s=lambda: world.time_s,
                            say=lambda text: print(text, flush=True),             # not a progress line: even --quiet
                            warn=lambda text: print(text, file=sys.stderr, flush=True))
    supervisor.start_all()
    # After the recorder has started: it works in parallel, on whatever core is free.
    core = placement["core"] = cores.choose(args.cpu, fast_lockstep=math.isinf(args.speedup), vehicles=len(specs))
    for pid in [0, launcher.server.pid] + [child.pid for child in supervisor.children()]:
        cores.pin(pid, core)
    truth_log = TruthLog(args.truth_log, world) if args.truth_log else None
    print(endpoint_table(args), flush=True)
    speed = "max" if math.isinf(args.speedup) else f"{args.speedup:g}x"
    placed = "" if core is None else f", on core {core}"
    print(f"world: home {args.home}, seed {args.seed}, speed-up {speed}{placed}; Ctrl-C stops", flush=True)
    code = 0
    try:
        code = wait_until_up(world, supervisor, started, stopping)
        if code == 0:
            print(f"world: {len(specs)} autopilots up in {time.monotonic() - started:.1f} s", flush=True)
            world.run(duration_s=args.duration, should_stop=lambda: bool(stopping) or supervisor.check(),
                      progress_every_s=None if args.quiet else 10.0)
            if supervisor.failure and not stopping:
                print(f"error: {supervisor.failure}", file=sys.stderr, flush=True)
                code = 1
    finally:
        children = supervisor.children()
        for child in children:
            if child.poll() is None:
                child.terminate()
        for child in children:
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                child.kill()
        launcher.close()
        if truth_log:
            truth_log.close()
        if recording:
            files = recording.stop()
            print("recording: " + ", ".join(files), flush=True)
            for problem in recording.problems():
                print(f"warning: recording: {problem}", file=sys.stderr, flush=True)
        world.close()
    factor = "" if world.real_time_factor is None else f" (simulated {world.real_time_factor:.3f}x real time)"
    print(f"world stopped at t={world.time_s:.2f}s{factor}", flush=True)
    sys.exit(code)

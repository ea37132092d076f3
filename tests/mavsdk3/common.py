"""What every script in this folder shares: its command line, its own mavsdk_server, a time limit, a clear verdict.

The scripts are written for MAVSDK-Python 3.x (the gRPC package: `System()` starts a bundled mavsdk_server
and talks to it on a gRPC port). They run in the 3.x venv (`make test` builds .venv-mavsdk3), never in the
project's .venv, which holds the 4.x binding of the same name.

Command line of every script:

    python SCRIPT.py [SYSTEM_ADDRESS] [--grpc-port N] [--timeout S]

SYSTEM_ADDRESS defaults to udpin://0.0.0.0:14540 (vehicle 0 of a stack at instance offset 0). The gRPC port
defaults to a free one chosen at start, so scripts run side by side, and beside a leftover mavsdk_server on
50051, without meeting. The mavsdk_server is killed when the script ends, however it ends (success, failure,
time limit, SIGTERM, Ctrl-C).

Exit status: 0 when the behaviour was seen in telemetry; 1 when it was not (the message says what was seen
instead); 2 when the overall time limit ran out; 3 on an unexpected error (a traceback follows).
"""
import argparse
import asyncio
import logging
import math
import signal
import socket
import subprocess
import sys
import time
import traceback
import warnings

# mavsdk 3.17.4 warns at import that the gRPC wrapper now lives on as `mavsdk-grpc`; these scripts pin 3.x.
warnings.filterwarnings("ignore", message="The 'mavsdk' package has been renamed", category=FutureWarning)

from mavsdk import System  # noqa: E402

# mavsdk_server's own warnings and errors (the library logs them as "mavsdk_server"), among the progress lines.
logging.basicConfig(level=logging.WARNING, format="    mavsdk_server %(levelname)s: %(message)s", stream=sys.stdout)

DEFAULT_ADDRESS = "udpin://0.0.0.0:14540"
EARTH_R = 6378137.0
_t0 = time.monotonic()
_last_progress = "(none)"


class ScriptFailure(Exception):
    """The behaviour the script checks did not happen; the message says what was seen instead."""


def say(text):
    global _last_progress
    _last_progress = f"[{time.monotonic() - _t0:6.1f} s] {text.strip()}"
    print(f"[{time.monotonic() - _t0:6.1f} s] {text}", flush=True)


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parse_args(description, timeout_s, add_arguments=None):
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("system_address", nargs="?", default=DEFAULT_ADDRESS,
                        help=f"MAVSDK connection URL of the vehicle (default {DEFAULT_ADDRESS})")
    parser.add_argument("--grpc-port", type=int, default=0,
                        help="gRPC port of this script's own mavsdk_server (default: a free port)")
    parser.add_argument("--timeout", type=float, default=timeout_s,
                        help=f"overall time limit in wall seconds (default {timeout_s:g})")
    if add_arguments is not None:
        add_arguments(parser)
    return parser.parse_args()


def _kill_server(drone):
    proc = getattr(drone, "_server_process", None)
    if isinstance(proc, subprocess.Popen) and proc.poll() is None:
        proc.kill()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def run(flight, description, timeout_s, add_arguments=None):
    """Parse the command line, start a System on its own gRPC port, connect, run `await flight(drone, args)`
    within the time limit, and exit with the verdict (never returns)."""
    args = parse_args(description, timeout_s, add_arguments)
    port = args.grpc_port or free_port()

    def on_sigterm(signum, frame):
        raise SystemExit(f"FAIL: stopped by signal {signum}")
    signal.signal(signal.SIGTERM, on_sigterm)

    drone = System(port=port)
    status = 3
    connected = False

    async def connect_and_fly():
        nonlocal connected
        say(f"mavsdk_server on gRPC port {port}; waiting for a vehicle's HEARTBEAT on {args.system_address}")
        await drone.connect(system_address=args.system_address)
        async for state in drone.core.connection_state():
            if state.is_connected:
                say("vehicle discovered")
                break
        connected = True
        await flight(drone, args)

    reported = []

    async def main():
        try:
            await asyncio.wait_for(connect_and_fly(), args.timeout)
        except Exception as exc:
            if connected:
                # Say what failed first, then try to leave the vehicle on the ground, disarmed.
                reported.append(verdict(exc, args.timeout))
                try:
                    await asyncio.wait_for(leave_safe(drone), SAFE_END_TIMEOUT_S)
                except Exception as cleanup_exc:  # noqa: BLE001  (the verdict is the first failure)
                    say(f"could not leave the vehicle landed and disarmed: {cleanup_exc!r}")
            raise

    try:
        asyncio.run(main())
        say("PASS")
        status = 0
    except KeyboardInterrupt:
        print("FAIL: interrupted", flush=True)
        status = 130
    except SystemExit as exc:
        print(exc, flush=True)
        status = 143
    except Exception as exc:
        status = reported[0] if reported else verdict(exc, args.timeout)
    finally:
        _kill_server(drone)
    sys.exit(status)


SAFE_END_TIMEOUT_S = 45.0


def verdict(exc, timeout_s):
    """Print why the script failed; returns its exit status."""
    if isinstance(exc, ScriptFailure):
        print(f"FAIL: {exc}", flush=True)
        return 1
    if isinstance(exc, (asyncio.TimeoutError, TimeoutError)):
        print(f"FAIL: time limit of {timeout_s:g} s ran out; the last progress line was {_last_progress}", flush=True)
        return 2
    if type(exc).__module__.startswith("mavsdk."):
        # A plugin call the vehicle (or mavsdk_server) refused: the error names the call and the answer.
        print(f"FAIL: {type(exc).__name__}: {exc}", flush=True)
        return 1
    print("FAIL: unexpected error:", flush=True)
    traceback.print_exception(exc, file=sys.stdout)
    sys.stdout.flush()
    return 3


async def leave_safe(drone):
    """After a failure: land if in the air (stop offboard first), disarm if armed on the ground."""
    try:
        if await drone.offboard.is_active():
            await drone.offboard.stop()
    except Exception:  # noqa: BLE001
        pass
    if await first(drone.telemetry.in_air()):
        say("after the failure: landing")
        await drone.action.land()
        await wait_landed_and_disarmed(drone, timeout_s=40.0)
    elif await first(drone.telemetry.armed()):
        say("after the failure: disarming on the ground")
        await drone.action.disarm()


# --- telemetry helpers ------------------------------------------------------------------------------------

async def first(stream):
    """The next value of a telemetry stream."""
    async for value in stream:
        return value


async def wait_for_condition(stream, condition, timeout_s, describe):
    """The first value of `stream` for which condition(value) holds; ScriptFailure(describe(last)) after timeout_s."""
    last = None

    async def scan():
        nonlocal last
        async for value in stream:
            last = value
            if condition(value):
                return value
        raise ScriptFailure(f"telemetry stream ended; {describe(last)}")
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except asyncio.TimeoutError:
        raise ScriptFailure(f"after {timeout_s:g} s: {describe(last)}") from None


async def wait_ready_to_fly(drone, timeout_s=30.0):
    """Until the estimator has a global position and a home position, and the vehicle says it can arm."""
    say("waiting for a global position estimate, a home position and armable")
    await wait_for_condition(drone.telemetry.health(),
                             lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, timeout_s,
                             lambda h: f"not ready to fly: {h}")
    battery = await first(drone.telemetry.battery())
    say(f"ready: global position and home position ok, armable, battery {battery.remaining_percent:.0f} %")


async def wait_landed_and_disarmed(drone, timeout_s=60.0):
    await wait_for_condition(drone.telemetry.in_air(), lambda in_air: not in_air, timeout_s,
                             lambda in_air: f"still in the air (in_air={in_air})")
    say("on the ground")
    await wait_for_condition(drone.telemetry.armed(), lambda armed: not armed, 15.0,
                             lambda armed: f"landed but still armed (armed={armed})")
    say("disarmed")


async def take_off_to(drone, altitude_m, timeout_s=40.0, tolerance_m=1.0):
    """set_takeoff_altitude, arm, takeoff, and wait until hovering within tolerance_m of altitude_m above home."""
    await drone.action.set_takeoff_altitude(altitude_m)
    say("arming")
    await drone.action.arm()
    say(f"taking off to {altitude_m:g} m")
    await drone.action.takeoff()
    position = await wait_for_condition(
        drone.telemetry.position(), lambda p: abs(p.relative_altitude_m - altitude_m) < tolerance_m, timeout_s,
        lambda p: f"no hover at {altitude_m:g} m: relative altitude "
                  f"{p.relative_altitude_m if p else float('nan'):.2f} m")
    say(f"at {position.relative_altitude_m:.2f} m above home")
    return position


class Watch:
    """Keeps the latest value of some telemetry streams (and, optionally, every position) in the background:
    `watch.position`, `watch.velocity_ned`, `watch.attitude_euler`, `watch.flight_mode`, ..."""

    def __init__(self, drone, *streams, keep_track=False):
        self.track = [] if keep_track else None
        self._tasks = [asyncio.ensure_future(self._follow(name, getattr(drone.telemetry, name)()))
                       for name in streams]
        for name in streams:
            setattr(self, name, None)

    async def _follow(self, name, stream):
        async for value in stream:
            setattr(self, name, value)
            if name == "position" and self.track is not None:
                self.track.append(value)

    async def ready(self, timeout_s=10.0):
        """Until every stream has given a value."""
        names = [n for n in vars(self) if not n.startswith("_") and n != "track"]
        deadline = time.monotonic() + timeout_s
        while any(getattr(self, n) is None for n in names):
            if time.monotonic() > deadline:
                raise ScriptFailure(f"no telemetry from {[n for n in names if getattr(self, n) is None]} "
                                    f"within {timeout_s:g} s")
            await asyncio.sleep(0.05)

    async def until(self, condition, timeout_s, describe, interval_s=0.05):
        """Poll condition() until it holds; ScriptFailure(describe()) after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise ScriptFailure(f"after {timeout_s:g} s: {describe()}")
            await asyncio.sleep(interval_s)

    def close(self):
        for task in self._tasks:
            task.cancel()


def north_east_m(lat, lon, origin_lat, origin_lon):
    """(north, east) in metres of a point from an origin (small distances)."""
    north = math.radians(lat - origin_lat) * EARTH_R
    east = math.radians(lon - origin_lon) * EARTH_R * math.cos(math.radians(origin_lat))
    return north, east


def offset_position(lat, lon, north_m, east_m):
    """(lat, lon) of the point north_m / east_m from (lat, lon)."""
    return (lat + math.degrees(north_m / EARTH_R),
            lon + math.degrees(east_m / (EARTH_R * math.cos(math.radians(lat)))))


def distance_m(lat1, lon1, lat2, lon2):
    north, east = north_east_m(lat1, lon1, lat2, lon2)
    return math.hypot(north, east)

"""X-Plane as a plant of the world: each vehicle is the user aircraft of its own X-Plane (the paper's
cluster), reached through one XPlaneLink (bridge/xplane/client.py) per vehicle.

X-Plane free-runs (reference xplane-protocol.md §2 item 3): it cannot be stepped, so this plant
integrates nothing. `step(controls, dt)` turns the autopilot's actuator channels (DESIGN §3) into X-Plane
controls, hands them to the link (which writes them as DREFs once per fresh X-Plane frame) and polls the
link; `truth` is X-Plane's latest state in home NED, extrapolated by the link to the poll time.

Clock: the link runs on the wall clock times the world's speed-up, X-Plane's own time base: X-Plane's
frames arrive at wall-clock times, so their age is measured there, not in world time (which catches up in
bursts after the world waited for an autopilot). With --speedup S, X-Plane must run S times faster than
real time as well (the test double can; a real X-Plane runs at 1). The sensor time the world stamps on
HIL_SENSOR is still world time.

`free_running` tells the world not to lockstep the plant; `sensors_valid` is False while the link has no
usable data (starting, stalled > 200 ms, paused, lost > 1 s): the world then withholds HIL_SENSOR, so the
autopilot itself detects the plant-link loss ("Simulator link lost" after 1 s of wall time).
"""
from __future__ import annotations

import math
import time
from typing import Callable, Sequence

from ..xplane import protocol as xp
from ..xplane.client import (HelicopterControls, LinkStatus, UgvControls, Vehicle, XPlaneLink,
                             XPlaneLinkConfig)
from ..xplane.frames import euler_from_quat
from .state import TruthState
from .ugv import UgvParams, thrust_n

# Same control rates as the internal plants, so the world's base step does not change with the plant.
RATE_HZ = {"rover": 200, "heli": 400}
LINK_VEHICLE = {"rover": Vehicle.UGV, "heli": Vehicle.HELICOPTER}
# X-Plane reports no battery of ours: a full pack, as the internal plants start (rover 6S, heli 12S).
NOMINAL_BATTERY_V = {"rover": 25.2, "heli": 50.4}
USABLE = (LinkStatus.FRESH, LinkStatus.HOLD)
# Link counters worth a log line when they move (problems and recoveries).
REPORTED_COUNTERS = ("link_lost", "link_recoveries", "resubscriptions", "reanchors", "drift_resets",
                     "sim_time_resets", "flight_time_resets", "malformed", "foreign_index", "foreign_source",
                     "reordered_packets", "nonfinite_command", "beacon_new_instance")
REPORT_PERIOD_S = 1.0


def _finite(value: float, low: float, high: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return 0.0
    return min(high, max(low, value)) if math.isfinite(value) else 0.0


def ugv_controls(actuators: Sequence[float], params: UgvParams = UgvParams()) -> UgvControls:
    """Channels 0..3 (thruster u, 1-2 left, 3-4 right) -> the thrust F(u) each should give -> X-Plane
    throttles through the link's inverse of F(u) = 5.5u^2 + 30u + 1.52 (reference §3.3).

    A side without thrust is braked: the paper's tyres drag with Coulomb friction, which stops the
    vehicle when the controller cuts thrust; an aircraft's wheels roll free.
    """
    thrust = [thrust_n(params, _finite(actuators[i] if i < len(actuators) else 0.0, 0.0, 1.0)) for i in range(4)]
    left_idle, right_idle = thrust[0] + thrust[1] <= 0.0, thrust[2] + thrust[3] <= 0.0
    return UgvControls.from_thrust(thrust, brake_left=float(left_idle), brake_right=float(right_idle))


def helicopter_controls(actuators: Sequence[float]) -> HelicopterControls:
    """Channels 0-2 cyclic and tail rotor (-1..1) -> yoke roll, pitch, heading; 3 collective (-1..1) ->
    prop ratio (0..1); 4 throttle (0..1) -> ENGN_thro_use[0] (reference §3.2)."""
    a = [_finite(actuators[i] if i < len(actuators) else 0.0, -1.0, 1.0) for i in range(5)]
    return HelicopterControls(cyclic_roll=a[0], cyclic_pitch=a[1], tail_rotor=a[2],
                              collective=(a[3] + 1.0) / 2.0, throttle=max(0.0, a[4]))


def scaled_wall_clock(speedup: float) -> Callable[[], float]:
    """Seconds of the wall clock times speedup, from now."""
    start = time.monotonic()
    return lambda: (time.monotonic() - start) * speedup


class XPlanePlant:
    """A world plant backed by one X-Plane instance (see the module docstring)."""
    free_running = True

    def __init__(self, kind: str, config: XPlaneLinkConfig, label: str = "", log=print,
                 speedup: float = 1.0, clock: Callable[[], float] | None = None):
        if kind not in RATE_HZ:
            raise ValueError(f"unknown vehicle kind {kind!r}: 'rover' or 'heli'")
        if LINK_VEHICLE[kind] is not config.vehicle:
            raise ValueError(f"a {kind} needs an XPlaneLinkConfig for vehicle {LINK_VEHICLE[kind].value!r}")
        self.kind, self.name, self.label, self.log = kind, f"xplane-{kind}", label or kind, log
        self.rate_hz = RATE_HZ[kind]
        self.link = XPlaneLink(config)
        self.speedup = speedup
        self.clock = clock                      # None: the scaled wall clock, from the first step on
        self.clock_s = 0.0
        self.has_fix = False
        self._truth = TruthState(battery_voltage_v=NOMINAL_BATTERY_V[kind])
        self._last_status: LinkStatus | None = None
        self._reported = {name: 0 for name in REPORTED_COUNTERS}
        self._next_report_s = REPORT_PERIOD_S

    @property
    def truth(self) -> TruthState:
        return self._truth

    @property
    def status(self) -> LinkStatus:
        return self.link.state.link

    @property
    def sensors_valid(self) -> bool:
        """Data fresh enough to feed the autopilot (FRESH, or HOLD: extrapolated for < 200 ms)."""
        state = self.link.state
        return state.ready and state.link in USABLE and self.has_fix

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        """Nothing to do: X-Plane owns the pose; the vehicle starts where its aircraft stands in X-Plane."""

    def step(self, controls: Sequence[float], dt: float) -> None:
        if self.clock is None:
            self.clock = scaled_wall_clock(self.speedup)   # starts with the world, so log times agree
        self.clock_s = self.clock()
        self._count_nonfinite(controls)
        mapped = ugv_controls(controls) if self.kind == "rover" else helicopter_controls(controls)
        self.link.send_controls(mapped)
        state = self.link.poll(self.clock_s)
        if state.pos_ned_m is not None and state.quat_wxyz is not None:
            self._update_truth(state)
        self._report(state)

    def show_traffic(self, poses: Sequence[tuple]) -> None:
        """Other vehicles as X-Plane AI aircraft p = 1..19 (VEHX: kinematic puppets, reference §2 item 6).

        poses: (lat_deg, lon_deg, alt_msl_m, heading_deg, pitch_deg, roll_deg) per other vehicle.
        """
        for aircraft, pose in enumerate(poses[:xp.VEHX_MAX_AIRCRAFT], start=1):
            self.link.send_position_override(xp.VehiclePose(aircraft, *pose))

    def close(self) -> None:
        """Neutral controls, overrides released, every subscription stopped (reference §3.1 shutdown)."""
        counts = {k: v for k, v in self.link.counters.items() if v}
        self.link.close()
        self.log(f"[xplane] {self.label}: link closed; counters " +
                 ", ".join(f"{k}={v}" for k, v in sorted(counts.items())))

    # --- internals --------------------------------------------------------------------------------
    def _count_nonfinite(self, controls: Sequence[float]) -> None:
        """NaN/Inf channels become neutral in the mappings; count them with the link's own such commands."""
        used = controls[:4] if self.kind == "rover" else controls[:5]
        bad = sum(1 for c in used if not (isinstance(c, (int, float)) and math.isfinite(c)))
        if bad:
            self.link.counters["nonfinite_command"] += bad

    def _update_truth(self, state) -> None:
        t = self._truth
        t.pos_ned_m[:] = state.pos_ned_m
        t.vel_ned_m_s[:] = state.vel_ned_m_s or (0.0, 0.0, 0.0)
        t.quat_wxyz[:] = state.quat_wxyz
        t.omega_body_rad_s[:] = state.omega_body_rad_s or (0.0, 0.0, 0.0)
        if state.specific_force_body_m_s2 is not None:
            t.specific_force_body_m_s2[:] = state.specific_force_body_m_s2
        t.on_ground = bool(state.on_ground)
        self.has_fix = True

    def _report(self, state) -> None:
        """Log status changes (HOLD, the normal gap between frames, counts as FRESH once the link is ready)
        and, at most once a second, the problem counters that moved."""
        status = state.link
        if status is LinkStatus.HOLD:
            status = LinkStatus.FRESH if state.ready else LinkStatus.STARTING
        if status is not self._last_status:
            self._last_status = status
            where = f"{self.link.host}:{self.link.port}" if self.link.host else "discovering"
            extra = f" (X-Plane {state.xplane_version})" if status is LinkStatus.FRESH and state.xplane_version else ""
            self.log(f"[xplane] {self.label} {where}: link {status.value} at t={self.clock_s:.2f}s{extra}")
            for warning in state.warnings:
                self.log(f"[xplane] {self.label}: warning: {warning}")
        if self.clock_s < self._next_report_s:
            return
        self._next_report_s = self.clock_s + REPORT_PERIOD_S
        counters = self.link.counters
        moved = {name: counters[name] - seen for name, seen in self._reported.items() if counters[name] != seen}
        if moved:
            self._reported.update({name: counters[name] for name in moved})
            self.log(f"[xplane] {self.label}: " + ", ".join(f"{name} +{n}" for name, n in moved.items())
                     + (" (re-anchored: X-Plane's reference point moved)" if "reanchors" in moved else ""))


class TrafficFeed:
    """World observer: shows every other vehicle in each X-Plane as an AI aircraft (reference §8.4),
    at `rate_hz` of world time. Other vehicles get slots p = 1, 2, ... in vehicle order."""

    def __init__(self, rate_hz: float = 20.0):
        self.period_s = 1.0 / rate_hz
        self._next_s = 0.0

    def __call__(self, world) -> None:
        if world.time_s < self._next_s:
            return
        self._next_s = world.time_s + self.period_s
        poses = [self._pose(world, slot) for slot in world.slots]
        for i, slot in enumerate(world.slots):
            plant = getattr(slot, "plant", None)
            if isinstance(plant, XPlanePlant):
                plant.show_traffic([p for j, p in enumerate(poses) if j != i and p is not None])

    @staticmethod
    def _pose(world, slot):
        plant = getattr(slot, "plant", None)
        if isinstance(plant, XPlanePlant) and not plant.has_fix:
            return None
        t = slot.truth
        lat, lon, alt = world.frame.to_geodetic(*t.pos_ned_m)
        roll, pitch, yaw = (math.degrees(a) for a in euler_from_quat(t.quat_wxyz))
        return lat, lon, alt, yaw % 360.0, pitch, roll


# --- bring-up: command-line options and plant construction -------------------------------------------

XPLANE_PORT = 49000
BEACON_GROUP, BEACON_PORT = "239.255.1.1", 49707


def parse_host_port(text: str, default_port: int) -> tuple[str, int]:
    host, sep, port = text.strip().rpartition(":")
    if not sep:
        return text.strip(), default_port
    try:
        return host, int(port)
    except ValueError:
        raise ValueError(f"{text!r}: expected HOST[:PORT]") from None


def add_arguments(parser) -> None:
    parser.add_argument("--plant", default="internal",
                        help="internal (default) or xplane; or one per vehicle, e.g. internal,xplane")
    parser.add_argument("--xplane", metavar="HOST[:PORT],...",
                        help="the X-Plane of each X-Plane vehicle, in vehicle order (port default 49000)")
    parser.add_argument("--xplane-version", type=int, choices=[11, 12],
                        help="skip X-Plane version detection (default: detect)")
    parser.add_argument("--xplane-discover", nargs="?", const="", metavar="NAME,...",
                        help="find X-Plane by its beacon (BECN); NAME per vehicle = X-Plane's computer name "
                             "(default: the first X-Plane heard, one vehicle only)")
    parser.add_argument("--xplane-beacon", metavar="HOST:PORT",
                        help=f"listen for beacons here, unicast (default multicast {BEACON_GROUP}:{BEACON_PORT})")


def plant_kinds(args) -> list[str]:
    """'internal' or 'xplane' per vehicle, from --plant."""
    plants = [p.strip() for p in args.plant.split(",") if p.strip()]
    if len(plants) == 1:
        plants = plants * len(args.vehicles)
    if len(plants) != len(args.vehicles) or any(p not in ("internal", "xplane") for p in plants):
        raise ValueError(f"--plant {args.plant}: internal|xplane, once or once per vehicle")
    return plants


def link_configs(args, local_ports: Sequence[int]) -> list[XPlaneLinkConfig]:
    """One link configuration per X-Plane vehicle, in vehicle order."""
    indices = [i for i, p in enumerate(plant_kinds(args)) if p == "xplane"]
    if not indices:
        return []
    common = dict(home=args.home, xplane_version=args.xplane_version)
    if args.xplane_discover is not None:
        names = [n.strip() for n in args.xplane_discover.split(",") if n.strip()]
        if len(names) not in (0, len(indices)) or (not names and len(indices) > 1):
            raise ValueError("--xplane-discover: name one X-Plane (its computer name) per X-Plane vehicle")
        if args.xplane_beacon:
            beacon_host, beacon_port = parse_host_port(args.xplane_beacon, BEACON_PORT)
            beacon = dict(beacon_port=beacon_port, beacon_host=beacon_host, beacon_multicast_group=None)
        else:
            beacon = dict(beacon_port=BEACON_PORT, beacon_host="0.0.0.0", beacon_multicast_group=BEACON_GROUP)
        return [XPlaneLinkConfig(vehicle=LINK_VEHICLE[args.vehicles[i]], host=None, local_host="0.0.0.0",
                                 local_port=local_ports[i], computer_name=names[n] if names else None,
                                 **beacon, **common)
                for n, i in enumerate(indices)]
    hosts = [h for h in (args.xplane or "").split(",") if h.strip()]
    if len(hosts) != len(indices):
        raise ValueError(f"--xplane: {len(indices)} X-Plane vehicle(s) need {len(indices)} HOST[:PORT] "
                         f"(or --xplane-discover), got {len(hosts)}")
    configs = []
    for text, i in zip(hosts, indices):
        host, port = parse_host_port(text, XPLANE_PORT)
        loopback = host in ("localhost",) or host.startswith("127.")
        configs.append(XPlaneLinkConfig(vehicle=LINK_VEHICLE[args.vehicles[i]], host=host, port=port,
                                        local_host="127.0.0.1" if loopback else "0.0.0.0",
                                        local_port=local_ports[i], **common))
    return configs


def make_plants(args, local_ports: Sequence[int], log=print) -> dict[int, XPlanePlant]:
    """vehicle index -> XPlanePlant for the vehicles --plant puts on X-Plane."""
    indices = [i for i, p in enumerate(plant_kinds(args)) if p == "xplane"]
    if indices and math.isinf(args.speedup):
        raise ValueError("X-Plane free-runs: --speedup must be a number (X-Plane's own sim speed), not max")
    if indices and args.speedup != 1:
        log(f"[xplane] --speedup {args.speedup:g}: every X-Plane must run {args.speedup:g}x real time as well")
    return {i: XPlanePlant(args.vehicles[i], config, label=f"{args.vehicles[i]}{i}", log=log, speedup=args.speedup)
            for i, config in zip(indices, link_configs(args, local_ports))}

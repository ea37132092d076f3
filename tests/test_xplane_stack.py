"""The whole stack flying "in X-Plane": `python -m bridge up --plant xplane` (the real world and autopilot
processes) against X-Plane TEST DOUBLES on 127.0.0.1 with OUR plants behind them, free-running on the
wall clock in this process; pymavlink and MAVSDK clients on the autopilot's links.

Every vehicle state the autopilot sees here went through X-Plane's protocol: RREF/RPOS float32 values in
X-Plane's OpenGL frame, frames at 60 fps of simulated time, DREF controls; the world does not step the
plant. The doubles run S times faster than real time, as the world does (--speedup S).
"""
import math
import os
import socket
import struct
import subprocess
import sys
import time

import pytest
from mavsdk.plugins.action import Action
from mavsdk.plugins.mission import Mission
from mavsdk.plugins.telemetry import FlightMode, Telemetry
from pymavlink import mavutil

from bridge.xplane import protocol as xp
from geodesy import distance_m
from tests.conftest import ROOT, start_stack
from tests.mavclient import Client
from tests.mavsdk_driver import (WireRecorder, dist_to, mavsdk_system, wait_healthy_and_armable, wait_mode,
                                 wait_until)
from tests.test_mavsdk_rover import STOP_INDEX, WAYPOINTS, WAYPOINTS_DEG, longest_stop_s, mission_plan
from tests.xplane_rig import (HOME, XPlaneRig, bridge_port, ned_of, next_offset, read_truth_log, stack_log_counters,
                              start_xplane_stack, trajectory_difference, write_course)

M = mavutil.mavlink
OVR = "sim/operation/override/"
COURSE9 = os.path.join(ROOT, "missions", "ugv_course9.plan")
COURSE9_NE = [(10, 0), (20, 0), (20, 10), (10, 10), (0, 10), (0, 20), (10, 20), (20, 20), (30, 20)]
P7_STD_LIMIT_M = 0.29          # the paper's theoretical model vs X-Plane


@pytest.fixture
def cluster(tmp_path):
    """Makes X-Plane rigs and stacks; stops the stacks first, then the doubles."""
    made = {"rigs": [], "stacks": []}

    class Cluster:
        def rig(self, *args, **kwargs):
            made["rigs"].append(XPlaneRig(*args, **kwargs))
            return made["rigs"][-1]

        def stack(self, rigs, **kwargs):
            made["stacks"].append(start_xplane_stack(tmp_path, rigs, **kwargs))
            return made["stacks"][-1]
    yield Cluster()
    for stack in made["stacks"]:
        stack.stop()
    for rig in made["rigs"]:
        rig.close()


def wait_for(condition, timeout_s, describe):
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s: {describe()}")
        time.sleep(0.05)


# --- (1) the UGV mission through X-Plane packets, checked with MAVSDK ----------------------------------

@pytest.mark.timeout(150)
def test_ugv_mission_through_xplane_passes_the_mavsdk_check(cluster):
    speed = 2
    rig = cluster.rig("rover", speed=speed)
    # RTK-grade GPS: the autopilot's stop-arrival check (within 0.3 m, below 0.15 m/s) against default GPS
    # noise (0.3 m random walk) once kept the rover waiting at the hold waypoint for good; this test is
    # about the plant path, not the firmware's arrival logic.
    stack = cluster.stack([rig], speedup=speed, extra=["--noise", "rtk"])
    wire = WireRecorder(stack.gcs_url())
    wire.start()
    try:
        with mavsdk_system(stack) as system:
            telemetry, action, mission = Telemetry(system), Action(system), Mission(system)
            wait_healthy_and_armable(telemetry)
            mission.upload_mission(mission_plan())
            action.arm()
            wait_until(telemetry.armed, 3.0, lambda: f"not armed; {wire.summary()}")
            home = telemetry.home()
            assert distance_m(home.latitude_deg, home.longitude_deg, HOME[0], HOME[1]) < 3.0
            mission.start_mission()
            wait_mode(telemetry, FlightMode.MISSION, wire=wire)
            wait_until(mission.is_mission_finished, 60.0,
                       lambda: f"mission not finished: {mission.mission_progress()}; {wire.summary()}", interval=0.2)
            last_lat, last_lon = WAYPOINTS_DEG[-1]
            assert dist_to(telemetry.position(), last_lat, last_lon) < 2.0
            track = wire.of("GLOBAL_POSITION_INT")
            for i, (lat, lon) in enumerate(WAYPOINTS_DEG):
                closest = min(distance_m(m.lat * 1e-7, m.lon * 1e-7, lat, lon) for m in track)
                assert closest < 2.0, f"never within 2 m of waypoint {i} (closest {closest:.1f} m)"
            # It stops at the waypoint with a hold time. (How long: the autopilot holds ~1.5 s of the 4 s on
            # the internal plant as well at present, so tests/test_mavsdk_rover.py's 80 % check is the
            # firmware's to meet; here the stop itself, which the X-Plane path must reproduce.)
            stopped = longest_stop_s(track, *WAYPOINTS_DEG[STOP_INDEX])
            assert stopped >= 0.5, f"stood still only {stopped:.1f} s at the stop"
            # It drove in "X-Plane": our plant behind the double's datarefs is at the last waypoint as well.
            assert math.dist(rig.plant_ned()[:2], WAYPOINTS[-1][:2]) < 2.0

            action.return_to_launch()
            wait_mode(telemetry, FlightMode.RETURN_TO_LAUNCH, wire=wire)
            wait_until(lambda: dist_to(telemetry.position(), home.latitude_deg, home.longitude_deg) < 2.0, 30.0,
                       lambda: f"RTL: not home; {wire.summary()}", interval=0.2)
            action.hold()
            wait_mode(telemetry, FlightMode.HOLD, wire=wire)
            action.disarm()
            wait_until(lambda: not telemetry.armed(), 3.0, lambda: "still armed after disarm()")
        assert not any("Simulator link" in t for t in wire.statustexts()), wire.statustexts()
    finally:
        wire.close()
    port = ("127.0.0.1", bridge_port(stack.offset))
    assert rig.subscribers() == {port}                             # the bridge's fixed per-vehicle port
    assert rig.value(OVR + "override_throttles") == 1
    stack.stop()
    wait_for(lambda: not rig.subscribers() and not rig.rpos_subscribers(), 2.0,
             lambda: f"still subscribed after exit: {rig.subscribers()}")
    assert rig.value(OVR + "override_throttles") == 0 and rig.value(OVR + "override_joystick") == 0


# --- (1) + (3) course 9 to completion through X-Plane, and plant equivalence (P7) ------------------------

def run_internal_course(tmp_path, offset, duration_s, seed):
    truth = os.path.join(tmp_path, "internal.csv")
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", "rover", "--speedup", "max", "--seed", str(seed),
           "--noise", "truth", "--duration", str(duration_s), "--mission", COURSE9, "--autostart",
           "--truth-log", truth, "--quiet", "--instance-offset", str(offset), "--gcs-port", str(15000 + offset),
           "--param-dir", os.path.join(tmp_path, "internal-params")]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    return read_truth_log(truth)


def passes_every_waypoint(track, waypoints, within_m):
    return all(min(math.hypot(n - wn, e - we) for _, n, e, _ in track) < within_m for wn, we in waypoints)


@pytest.mark.timeout(200)
def test_course9_through_xplane_and_plant_equivalence_with_the_internal_model(tmp_path, cluster):
    """The same autopilot, mission and sensors (noise-free, so only the plant path differs) on the internal
    lockstep UGV model and on the X-Plane path (the double with the same UgvPlant behind it)."""
    speed, seed = 2, 5
    rig = cluster.rig("rover", speed=speed)
    truth_path = os.path.join(tmp_path, "xplane.csv")
    stack = cluster.stack([rig], speedup=speed, extra=["--mission", COURSE9, "--autostart", "--noise", "truth",
                                                       "--seed", str(seed), "--truth-log", truth_path])
    wire = WireRecorder(stack.gcs_url())
    wire.start()
    complete = lambda: any(m.mission_state == M.MISSION_STATE_COMPLETE for m in wire.of("MISSION_CURRENT"))
    try:
        # 62 s simulated; X-Plane free-runs on the wall clock and falls behind it on a loaded machine.
        wait_for(complete, 160 / speed, lambda: f"course 9 not complete; {wire.summary()}")
        time.sleep(1.0)
    finally:
        wire.close()
        stack.stop()
    assert stack.proc.returncode == 0, stack.log()[-3000:]
    reached = {m.seq for m in wire.of("MISSION_ITEM_REACHED")}
    assert set(range(1, 10)) <= reached, f"items reached {sorted(reached)}; {wire.summary()}"
    assert any(m.mission_state == M.MISSION_STATE_COMPLETE for m in wire.of("MISSION_CURRENT"))
    assert "HIL_SENSOR withheld at t=0.00s" in stack.log()        # nothing fed before X-Plane's data was there

    # Trajectories: the internal plant's truth, and X-Plane's own (our UgvPlant inside the double, every
    # frame); the bridge's view of X-Plane (its truth log: extrapolated between frames) is printed too.
    xplane_own, bridge_view = rig.track(), read_truth_log(truth_path)
    internal = run_internal_course(str(tmp_path), next_offset(), 70.0, seed)
    for track in (internal, xplane_own, bridge_view):
        assert passes_every_waypoint(track, COURSE9_NE, 1.1)
        assert math.hypot(track[-1][1] - 30.0, track[-1][2] - 20.0) < 1.0
    figures = trajectory_difference(internal, xplane_own)
    print("P7 internal vs X-Plane: " + ", ".join(f"{k}={v}" for k, v in figures.items()))
    print("   internal vs the bridge's view: " + ", ".join(f"{k}={v}" for k, v in
                                                       trajectory_difference(internal, bridge_view).items()))
    assert figures["arc_std_m"] <= P7_STD_LIMIT_M
    assert figures["nearest_mean_m"] < 0.05 and figures["nearest_max_m"] < 0.4    # the same path, not just similar
    assert abs(figures["length_m"][0] - figures["length_m"][1]) < 1.0


# --- (2) helicopter: takeoff, hover, landing through X-Plane packets ----------------------------------------

@pytest.mark.timeout(120)
def test_helicopter_takes_off_hovers_and_lands_through_xplane(cluster):
    speed = 2
    rig = cluster.rig("heli", speed=speed)
    stack = cluster.stack([rig], vehicles=("heli",), speedup=speed)
    gcs = Client(stack.gcs_url())
    try:
        assert gcs.wait_heartbeat().type == M.MAV_TYPE_HELICOPTER
        gcs.wait_ready(30)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 3.0)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert gcs.recv("STATUSTEXT", 30 / speed, lambda m: "Takeoff complete" in m.text) is not None
        start = gcs.recv("GLOBAL_POSITION_INT", 2)
        hover = []
        while True:
            msg = gcs.recv("GLOBAL_POSITION_INT", 2)
            hover.append(msg)
            if msg.time_boot_ms - start.time_boot_ms > 6000:            # 6 s of simulated hover
                break
        altitudes = [m.relative_alt / 1000 for m in hover]
        drift = max(distance_m(m.lat * 1e-7, m.lon * 1e-7, start.lat * 1e-7, start.lon * 1e-7) for m in hover)
        # Estimated position (default GPS noise: a 0.3 m random walk): height held, no wandering off.
        assert min(altitudes) > 2.5 and max(altitudes) < 3.6 and drift < 1.5, (min(altitudes), max(altitudes), drift)
        inside = rig.truth()                                           # our HeliPlant behind X-Plane's datarefs
        north, east, down = inside["pos_ned_m"]
        assert not inside["on_ground"] and 2.5 < -down - 0.29 < 3.7 and math.hypot(north, east) < 1.5, inside
        assert gcs.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        # Streamed state, not the one-shot "Landed" text: a busy client's socket may drop a datagram.
        landed = gcs.recv("EXTENDED_SYS_STATE", 30 / speed, lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
        assert landed is not None, "no landing reported (EXTENDED_SYS_STATE) after NAV_LAND"
        assert rig.truth()["on_ground"]
        disarmed = gcs.recv("HEARTBEAT", 10, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert disarmed is not None, "no auto-disarm after the landing"
    finally:
        gcs.close()


# --- (4) faults of the double, survived by the running stack ------------------------------------------------

FAR_REFERENCE = (HOME[0] + 0.15, HOME[1] - 0.2)          # about 17 km north, 17 km west of home


@pytest.mark.timeout(150)
def test_loss_delay_scenery_reload_pause_and_restart_are_survived(tmp_path, cluster):
    speed = 2
    rig = cluster.rig("rover", speed=speed)
    plan = write_course(tmp_path / "long.plan", [(400.0, 0.0)])
    truth_path = os.path.join(tmp_path, "truth.csv")
    stack = cluster.stack([rig], speedup=speed, extra=["--mission", plan, "--autostart", "--truth-log", truth_path])
    wire = WireRecorder(stack.gcs_url())
    wire.start()
    lost = lambda: sum("Simulator link lost" in t for t in wire.statustexts())
    restored = lambda: sum("Simulator link restored" in t for t in wire.statustexts())
    moving = lambda: rig.plant_speed_m_s() > 1.0
    try:
        wait_for(moving, 20, lambda: f"never drove; {wire.summary()}")

        # Packet loss both ways (20 %) and then delay with jitter (reordering): degraded, never lost.
        for direction in ("in", "out"):
            rig.set_faults(direction, loss_probability=0.2)
        time.sleep(2.0)
        for direction in ("in", "out"):
            rig.set_faults(direction, loss_probability=0.0)
        rig.set_faults("out", delay_s=0.05, delay_jitter_s=0.04)
        time.sleep(2.0)
        rig.set_faults("out", delay_s=0.0, delay_jitter_s=0.0)
        assert lost() == 0 and moving(), wire.summary()

        # Scenery reload: X-Plane's local origin moves ~24 km; lat/lon stay (the truth log is checked below).
        rig.scenery_shift(FAR_REFERENCE)
        time.sleep(1.5)
        assert moving() and lost() == 0

        # Pause: frames freeze, RREF keeps streaming. HIL_SENSOR is withheld: the autopilot sees the loss.
        # The position is read once the pause has taken effect (pause() returns after it has): a frame the
        # double stepped between a read and the pause is not a frame stepped while paused.
        rig.pause(True)
        frozen = rig.plant_ned()
        wait_for(lambda: lost() == 1, 3, lambda: f"no link-lost report during pause; {wire.summary()}")
        assert rig.plant_ned() == frozen
        rig.pause(False)
        wait_for(lambda: restored() == 1, 3, lambda: f"not restored after pause; {wire.summary()}")
        wait_for(moving, 5, lambda: "did not drive on after the pause")

        # X-Plane restart: every subscription gone, aircraft back at its start. Lost, re-subscribed, restored.
        rig.restart(downtime_s=1.5 * speed)
        wait_for(lambda: lost() == 2, 4, lambda: f"no link-lost report after restart; {wire.summary()}")
        wait_for(lambda: restored() == 2, 8, lambda: f"not restored after restart; {wire.summary()}")
        assert rig.subscribers() == {("127.0.0.1", bridge_port(stack.offset))}
        assert rig.value(OVR + "override_throttles") == 1 and rig.value(OVR + "override_toe_brakes") == 1
        wait_for(moving, 8, lambda: "did not drive on after the restart")
    finally:
        wire.close()
        stack.stop()
        print("\n".join(ln for ln in stack.log().splitlines() if ln.startswith(("[xplane]", "[world] rover0: HIL"))))
    assert "reanchors +1" in stack.log() and "link_lost +1" in stack.log()
    # The world's truth (what it fed the autopilot) has exactly one jump: the restart's return to the start.
    track = read_truth_log(truth_path)
    jumps = [(a, b) for a, b in zip(track, track[1:]) if math.hypot(b[1] - a[1], b[2] - a[2]) > 1.0]
    assert len(jumps) == 1, jumps
    (_, north_before, _, _), (_, north_after, east_after, _) = jumps[0]
    assert north_before > 10.0 and math.hypot(north_after, east_after) < 1.0


# --- (5) bad input to the running bridge; X-Plane found by its beacon --------------------------------------

def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.timeout(90)
def test_discovered_xplane_stale_subscriptions_and_bad_packets_to_the_running_bridge(tmp_path, cluster):
    speed, beacon_port, offset = 2, free_udp_port(), next_offset()
    rig = cluster.rig("rover", speed=speed, beacon_destination=("127.0.0.1", beacon_port), computer_name="sim-pc-1")
    # A crashed run on the same fixed port left a subscription behind; X-Plane keeps streaming it.
    crashed = ("127.0.0.1", bridge_port(offset))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as old_run:
        old_run.bind(crashed)
        old_run.sendto(xp.encode_rref_request(20, 200, "sim/time/paused"), ("127.0.0.1", rig.port))
        wait_for(lambda: (crashed, 200) in rig.subscriptions(), 2, lambda: "the stale subscription did not take")
    plan = write_course(tmp_path / "line.plan", [(300.0, 0.0)])
    stack = start_stack(str(tmp_path), vehicles=("rover",), speedup=speed, offset=offset,
                        extra=["--plant", "xplane", "--xplane-discover", "sim-pc-1", "--xplane-beacon",
                               f"127.0.0.1:{beacon_port}", "--mission", plan, "--autostart"])
    wire = WireRecorder(stack.gcs_url())
    wire.start()
    try:
        wait_for(lambda: rig.plant_speed_m_s() > 1.0, 20, lambda: f"never drove; {stack.log()[-1500:]}")
        assert (crashed, 200) not in rig.subscriptions()                 # flushed at start-up
        assert {index for dest, index in rig.subscriptions() if dest == crashed} >= {1, 10, 11, 12}
        garbage = [b"", b"RRE", b"RREF," + struct.pack("<if", 10, 1.0) + b"\x07",        # runt, truncated
                   b"RREF," + bytes(65499), b"RPOS4" + bytes(30),                           # huge / short, bad length
                   b"RREF," + struct.pack("<if", 10, math.nan), b"RPOS4" + struct.pack("<3d10f", *[math.nan] * 13),
                   b"RREF," + struct.pack("<if", 201, 1.0), b"QQQQ\x00abc", bytes(range(256))]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            for _ in range(20):
                for packet in garbage:
                    raw.sendto(packet, ("127.0.0.1", bridge_port(stack.offset)))
                time.sleep(0.05)
        time.sleep(1.5)
        assert stack.proc.poll() is None and rig.plant_speed_m_s() > 1.0
        assert not any("Simulator link" in t for t in wire.statustexts()), wire.statustexts()
    finally:
        wire.close()
        stack.stop()
    assert stack.proc.returncode == 0, stack.log()[-2000:]
    counters = stack_log_counters(stack)
    assert counters is not None, stack.log()[-2000:]
    assert counters["malformed"] >= 20 * (len(garbage) - 2) and counters["foreign_index"] >= 20, counters
    assert counters["beacons"] >= 1 and counters["frames"] > 100
    assert not rig.subscribers() and not rig.rpos_subscribers()     # clean unsubscription on exit


# --- the paper's cluster: two vehicles, two X-Planes, each showing the other --------------------------------

@pytest.mark.timeout(90)
def test_rover_and_helicopter_each_in_its_own_xplane_see_each_other(cluster):
    speed = 2
    rover = cluster.rig("rover", speed=speed)
    heli = cluster.rig("heli", speed=speed, spawn_ned_m=(4.0, 3.0, 0.0))
    stack = cluster.stack([rover, heli], vehicles=("rover", "heli"), speedup=speed, extra=["--xplane-version", "12"])
    wait_for(lambda: stack.log().count("HIL_SENSOR resumed") >= 2 and 1 in rover.puppets() and 1 in heli.puppets(),
             15, lambda: stack.log()[-2000:])
    time.sleep(0.5)
    for rig, index, other in ((rover, 0, heli), (heli, 1, rover)):
        assert rig.subscribers() == {("127.0.0.1", bridge_port(stack.offset, index))}
        assert rig.value(OVR + "override_planepath[1]") == 1
        pose = rig.puppets()[1]
        assert ned_of(pose.lat_deg, pose.lon_deg, pose.ele_m) == pytest.approx(other.plant_ned(), abs=0.1)
    assert rover.value(OVR + "override_joystick") == 1 and heli.value(OVR + "override_prop_pitch") == 0
    assert stack.log().count("(X-Plane 120000)") >= 2           # --xplane-version 12: no detection round trip

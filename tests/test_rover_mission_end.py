"""How a rover mission ends, as MAVSDK sees it on PX4's rover (MAVSDK 4.x against the rover stack):

- MAVSDK-Python's examples/mission.py shape (our own code, the same logic): RTL after the mission,
  arm, start, print mission_progress, and stop when telemetry in_air has gone true and then false.
  PX4's RoverLandDetector calls an armed rover "in air", and "landed" once Return mode has brought it
  home; its commander then disarms it after COM_DISARM_LAND (2 s). So the script ends by itself, with
  progress total/total and is_mission_finished() true (PX4 sends no MISSION_ITEM_REACHED for the RTL
  item, which MAVSDK's is_mission_finished counts on).
- Without the RTL, the rover holds at the last waypoint, armed and "in air": PX4's rover never disarms
  at a mission's end. Progress reaches total/total, is_mission_finished() is true, and the script
  disarms it itself, which lands it (in_air false).
"""
import contextlib
import math
import threading

import pytest
from mavsdk.plugins.action import Action
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
from pymavlink import mavutil

from tests.conftest import start_stack
from tests.mavsdk_driver import WireRecorder, dist_to, mavsdk_system, wait_healthy_and_armable, wait_until

M = mavutil.mavlink
HOME = (39.6766, -104.9619)          # the world origin: the rover spawns there
EARTH_R = 6378137.0
WAYPOINTS_NE = [(10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]


def offset_deg(north_m, east_m):
    return (HOME[0] + math.degrees(north_m / EARTH_R),
            HOME[1] + math.degrees(east_m / (EARTH_R * math.cos(math.radians(HOME[0])))))


def plan():
    return MissionPlan([MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=0.0,
                                    is_fly_through=True, acceptance_radius_m=1.0)
                        for lat, lon in (offset_deg(n, e) for n, e in WAYPOINTS_NE)])


class Wire(WireRecorder):
    TYPES = WireRecorder.TYPES + ["EXTENDED_SYS_STATE"]
    SUMMARY_KINDS = ("HEARTBEAT", "MISSION_CURRENT", "EXTENDED_SYS_STATE")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    stack = start_stack(str(tmp_path_factory.mktemp("mission-end")), speedup="8")
    yield stack
    stack.stop()


class ExampleScript:
    """The example's two observers: mission_progress printed (kept), and in_air watched until it has been
    true and then false (`ended`)."""

    def __init__(self, mission, telemetry):
        self.progress, self.in_air = [], []
        self.ended = threading.Event()
        self.was_in_air = False
        mission.subscribe_mission_progress(self._on_progress)
        telemetry.subscribe_in_air(self._on_in_air)

    def _on_progress(self, progress, _):
        self.progress.append((progress.current, progress.total))
        print(f"Mission progress: {progress.current}/{progress.total}")

    def _on_in_air(self, in_air, _):
        self.in_air.append(bool(in_air))
        self.was_in_air = self.was_in_air or in_air
        if self.was_in_air and not in_air:
            self.ended.set()


@contextlib.contextmanager
def mission_example(stack, return_to_launch):
    """The example's first steps: the plan uploaded (with or without its RTL), the rover armable. Yields
    (mission, telemetry, action, script, wire)."""
    wire = Wire(stack.gcs_url())
    wire.start()
    try:
        with mavsdk_system(stack) as system:
            mission, telemetry, action = Mission(system), Telemetry(system), Action(system)
            script = ExampleScript(mission, telemetry)
            mission.set_return_to_launch_after_mission(return_to_launch)
            mission.upload_mission(plan())
            wait_healthy_and_armable(telemetry)
            yield mission, telemetry, action, script, wire
    finally:
        wire.close()


@pytest.mark.timeout(60)
def test_mission_example_with_rtl_ends_by_itself(stack):
    with mission_example(stack, return_to_launch=True) as (mission, telemetry, action, script, wire):
        assert not telemetry.in_air() and telemetry.landed_state() == LandedState.ON_GROUND
        home = telemetry.home()
        action.arm()
        wait_until(lambda: telemetry.landed_state() == LandedState.IN_AIR, 3.0,
                   lambda: f"an armed PX4 rover is 'in air'; {wire.summary()}")
        mission.start_mission()
        assert script.ended.wait(40.0), \
            f"in_air never went true then false: {script.in_air}; progress {script.progress}; {wire.summary()}"

        total = len(WAYPOINTS_NE)
        assert script.progress[-1] == (total, total), f"progress ended at {script.progress[-1]}"
        assert mission.is_mission_finished(), f"is_mission_finished() false; {wire.summary()}"
        currents = [c for c, _ in script.progress]
        assert currents == sorted(currents), f"progress went backwards: {script.progress}"
        assert telemetry.flight_mode() == FlightMode.RETURN_TO_LAUNCH
        assert telemetry.landed_state() == LandedState.ON_GROUND
        assert dist_to(telemetry.position(), home.latitude_deg, home.longitude_deg) < 1.5, "landed away from home"
        wait_until(lambda: not telemetry.armed(), 5.0,
                   lambda: f"no auto-disarm after COM_DISARM_LAND at home; {wire.summary()}")

        # On the wire: the RTL item (seq 3) is never "reached"; MISSION_CURRENT says complete, of 4 items.
        reached = [m.seq for m in wire.of("MISSION_ITEM_REACHED")]
        assert reached == list(range(total)), f"MISSION_ITEM_REACHED seqs {reached}"
        done = wire.latest("MISSION_CURRENT")
        assert done.mission_state == M.MISSION_STATE_COMPLETE and done.total == total + 1, f"{done}"
        landed = [m.landed_state for m in wire.of("EXTENDED_SYS_STATE")]
        changes = [s for i, s in enumerate(landed) if i == 0 or s != landed[i - 1]]
        assert changes == [M.MAV_LANDED_STATE_ON_GROUND, M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_ON_GROUND], \
            f"landed_state went {changes}"
        texts = wire.statustexts()
        assert "Auto-disarm: landed" in texts, texts


@pytest.mark.timeout(60)
def test_mission_without_rtl_holds_armed_until_the_script_disarms(stack):
    with mission_example(stack, return_to_launch=False) as (mission, telemetry, action, script, wire):
        action.arm()
        mission.start_mission()
        wait_until(mission.is_mission_finished, 40.0,
                   lambda: f"is_mission_finished() false; progress {mission.mission_progress()}; {wire.summary()}",
                   interval=0.1)
        total = len(WAYPOINTS_NE)
        wait_until(lambda: script.progress and script.progress[-1] == (total, total), 3.0,
                   lambda: f"progress {script.progress}")
        last_lat, last_lon = offset_deg(*WAYPOINTS_NE[-1])
        assert dist_to(telemetry.position(), last_lat, last_lon) < 1.5, "finished away from the last waypoint"
        # PX4's rover holds there, armed and "in air": it does not disarm at a mission's end.
        wire.wait_sim_s(4.0)
        assert telemetry.armed() and telemetry.in_air(), "the rover disarmed by itself at the mission's end"
        assert telemetry.landed_state() == LandedState.IN_AIR and not script.ended.is_set()
        assert wire.latest("MISSION_CURRENT").mission_state == M.MISSION_STATE_COMPLETE
        action.disarm()
        assert script.ended.wait(5.0), f"disarming did not end the script: in_air {script.in_air}"
        assert telemetry.landed_state() == LandedState.ON_GROUND and not telemetry.armed()

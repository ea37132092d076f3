"""Bad and ill-timed input to the helicopter autopilot (pymavlink on the stack's GCS UDP link).

Each command must be answered by exactly one COMMAND_ACK with the right result, a refusal with a
STATUSTEXT saying why, and a refused command must change nothing: the helicopter stays on the ground
or keeps flying as it did. Mission items a helicopter cannot fly are refused with the matching
MAV_MISSION_RESULT and leave the stored mission as it was. Finally the plant link: the world (the
`python -m bridge up` process, which runs the simulator in-process) is frozen with SIGSTOP; the
autopilot, its own child process, must say so, report itself CRITICAL and unhealthy, keep answering,
and recover after SIGCONT.

Runs at speed-up 5 on instance offsets 91-93.
"""
import math
import os
import signal
import time

import pytest
from pymavlink import mavutil

from tests.mavclient import Link

M = mavutil.mavlink
NAN = math.nan
HOME = (39.6766, -104.9619, 1640.0)
EARTH_R = 6378137.0
SPEEDUP = "5"
AUTO = 4
SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND = 2, 3, 5, 6
ACK_SETTLE_S = 1.0          # after the first ACK, listen this long for a duplicate


def px4_mode(custom_mode):
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def result_name(result):
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name if entry else str(result)


def mission_result_name(result):
    entry = M.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry else str(result)


def offset_deg(north_m, east_m):
    lat = HOME[0] + math.degrees(north_m / EARTH_R)
    lon = HOME[1] + math.degrees(east_m / (EARTH_R * math.cos(math.radians(HOME[0]))))
    return lat, lon


def join_statustexts(msgs):
    """STATUSTEXT messages as texts, long ones reassembled from their chunks (MAVLink 2 `id` and
    `chunk_seq`: id 0 is a text of its own; a chunk shorter than 50 characters ends its text)."""
    texts, pending = [], {}
    for m in msgs:
        if not m.id:
            texts.append(m.text)
            continue
        parts = pending.setdefault(m.id, [])
        if m.chunk_seq == 0 and parts:          # a new text under an id still open: keep what we had
            texts.append("".join(parts))
            parts.clear()
        parts.append(m.text)
        if len(m.text) < 50:
            texts.append("".join(pending.pop(m.id)))
    texts.extend("".join(parts) for parts in pending.values())
    return texts


class Gcs(Link):
    """A recording pymavlink GCS (from the first HEARTBEAT on) that sends commands, parameters and missions."""

    SUMMARY_KINDS = ("HEARTBEAT", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT")

    def __init__(self, stack):
        super().__init__(stack.gcs_url())
        self.stack = stack

    def texts(self, mark):
        return join_statustexts(self.since(mark, "STATUSTEXT"))

    def summary(self):
        texts = join_statustexts(self.since(max(0, self.mark() - 3000), "STATUSTEXT"))
        return f"{super().summary()}; recent STATUSTEXTs {texts[-10:]}"

    # --- commands ------------------------------------------------------------------------------------
    def command(self, command, *params, as_int=False, frame=M.MAV_FRAME_GLOBAL, x=0, y=0, z=0.0, timeout=3.0,
                settle=ACK_SETTLE_S):
        """Send one COMMAND_LONG (or COMMAND_INT); return (the single ACK, STATUSTEXTs seen meanwhile).

        Fails unless exactly one COMMAND_ACK for this command id, addressed to us, arrives: none within
        `timeout`, or a second one within `settle` seconds of the first."""
        mark = self.send_command(command, *params, frame=frame if as_int else None, x=x, y=y, z=z)
        name = M.enums["MAV_CMD"][command].name

        def ours(m):
            return m.command == command and m.target_system in (0, 250)
        first = self.wait("COMMAND_ACK", ours, timeout, since=mark, what=f"COMMAND_ACK for {name}")
        time.sleep(settle)
        acks = [m for m in self.since(mark, "COMMAND_ACK") if ours(m)]
        assert len(acks) == 1, f"{name}: {len(acks)} COMMAND_ACKs for one command: {acks}"
        return first, self.texts(mark)

    def expect(self, command, result, *params, text=None, **kw):
        """command(); assert its result and, for a refusal, a STATUSTEXT containing `text`."""
        ack, texts = self.command(command, *params, **kw)
        name = M.enums["MAV_CMD"][command].name
        assert ack.result == result, \
            (f"{name} {params} {kw or ''}: {result_name(ack.result)}, expected {result_name(result)}; "
             f"STATUSTEXTs {texts}; {self.summary()}")
        if text is not None:
            assert any(text in t for t in texts), f"{name}: no STATUSTEXT containing {text!r}; got {texts}"
        return ack, texts

    # --- state ---------------------------------------------------------------------------------------
    def heartbeat(self, condition=None, timeout=5.0, what="HEARTBEAT"):
        return self.wait("HEARTBEAT", condition, timeout, what=what)

    def wait_mode(self, sub, timeout=5.0):
        return self.heartbeat(lambda hb: px4_mode(hb.custom_mode) == (AUTO, sub), timeout,
                              f"HEARTBEAT in AUTO sub-mode {sub}")

    def armed(self):
        hb = self.heartbeat()
        return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def rel_alt(self):
        return self.wait("GLOBAL_POSITION_INT").relative_alt / 1000.0

    def landed_state(self):
        return self.wait("EXTENDED_SYS_STATE", timeout=5.0).landed_state

    def wait_alt(self, condition, timeout, what):
        return self.wait("GLOBAL_POSITION_INT", lambda m: condition(m.relative_alt / 1000.0), timeout, what=what)

    def set_param(self, name, value):
        ts, tc = self.target
        mark = self.mark()
        self.mav.param_set_send(ts, tc, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        echo = self.wait("PARAM_VALUE", lambda m: m.param_id == name, 3.0, since=mark, what=f"PARAM_VALUE {name}")
        assert echo.param_value == pytest.approx(value), f"{name} set to {value}, echoed {echo.param_value}"

    def take_off(self, alt_m):
        self.expect(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, 1)
        self.expect(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED, 0, 0, 0, NAN, NAN, NAN, alt_m)
        self.wait_mode(SUB_LOITER, timeout=30.0)       # AUTO.TAKEOFF hands over to AUTO.LOITER at the top
        self.wait_alt(lambda a: abs(a - alt_m) < 1.0, 5.0, f"hover at {alt_m} m")

    # --- mission upload ------------------------------------------------------------------------------
    def upload(self, items, timeout=3.0):
        """Upload MISSION_ITEM_INTs (tuples: frame, command, p1..p4, lat, lon, alt); returns the MISSION_ACK."""
        ts, tc = self.target
        mark = self.mark()
        self.mav.mission_count_send(ts, tc, len(items), M.MAV_MISSION_TYPE_MISSION)
        sent = set()
        deadline = time.monotonic() + timeout * (len(items) + 1)
        i = mark
        while time.monotonic() < deadline:
            msg = self.wait_any(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), i, deadline)
            if msg is None:
                break
            i = msg[0]
            msg = msg[1]
            if msg.get_type() == "MISSION_ACK":
                return msg
            assert msg.get_type() == "MISSION_REQUEST_INT", f"vehicle asked with legacy {msg}"
            assert (msg.target_system, msg.target_component) == (250, 190), f"request not addressed to us: {msg}"
            frame, command, p1, p2, p3, p4, lat, lon, alt = items[msg.seq]
            self.mav.mission_item_int_send(ts, tc, msg.seq, frame, command, int(msg.seq == 0), 1, p1, p2, p3, p4,
                                           round(lat * 1e7), round(lon * 1e7), alt, M.MAV_MISSION_TYPE_MISSION)
            sent.add(msg.seq)
        raise AssertionError(f"mission upload of {len(items)} items got no MISSION_ACK (sent {sorted(sent)}); "
                             f"{self.summary()}")

    def wait_any(self, kinds, i, deadline):
        with self.cond:
            while True:
                while i < len(self.msgs):
                    msg = self.msgs[i]
                    i += 1
                    if msg.get_type() in kinds:
                        return i, msg
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.2))

    def mission_count(self):
        ts, tc = self.target
        mark = self.mark()
        self.mav.mission_request_list_send(ts, tc, M.MAV_MISSION_TYPE_MISSION)
        count = self.wait("MISSION_COUNT", None, 3.0, since=mark)
        self.mav.mission_ack_send(ts, tc, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)  # no download
        return count.count


def waypoint(north, east, alt, command=M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
             p1=0.0, p2=0.0, p3=0.0, p4=0.0):
    lat, lon = offset_deg(north, east)
    return (frame, command, p1, p2, p3, p4, lat, lon, alt)


@pytest.fixture
def gcs_for(stack_factory):
    made = []

    def make(offset):
        stack = stack_factory(vehicles=("heli",), speedup=SPEEDUP, offset=offset)
        gcs = Gcs(stack)
        made.append(gcs)
        gcs.wait_ready()
        return gcs
    yield make
    for gcs in made:
        gcs.close()
        print(f"--- stack log (tail) ---\n{gcs.stack.log()[-3000:]}")


# --- on the ground ---------------------------------------------------------------------------------------

@pytest.mark.timeout(90)
def test_refusals_on_the_ground_and_unflyable_mission_items(gcs_for):
    gcs = gcs_for(91)
    cmd = M

    # Takeoff while disarmed is QGC's takeoff button: accepted, AUTO.TAKEOFF until armed (then back to hold).
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_ACCEPTED, 0, 0, 0, NAN, NAN, NAN, 5.0)
    gcs.expect(cmd.MAV_CMD_DO_SET_MODE, cmd.MAV_RESULT_ACCEPTED, 129, AUTO, SUB_LOITER)
    # An orbit on the ground, disarmed (COMMAND_INT as MAVSDK and QGC send it, centre = here).
    gcs.expect(cmd.MAV_CMD_DO_ORBIT, cmd.MAV_RESULT_DENIED, 10.0, 2.0, 0, NAN, as_int=True,
               frame=cmd.MAV_FRAME_GLOBAL_INT, z=NAN, text="Orbit denied")

    # Missions: a valid one first, then uploads that must be refused and leave it stored.
    good = [waypoint(10, 0, 8), waypoint(10, 10, 8), waypoint(0, 0, 0, command=cmd.MAV_CMD_NAV_LAND)]
    ack = gcs.upload(good)
    assert ack.type == cmd.MAV_MISSION_ACCEPTED, f"valid mission refused: {mission_result_name(ack.type)}"
    assert gcs.mission_count() == len(good), "valid mission not stored"
    bad_uploads = [
        ("VTOL_TAKEOFF (84)", [waypoint(5, 0, 8), waypoint(5, 5, 8, command=cmd.MAV_CMD_NAV_VTOL_TAKEOFF)],
         cmd.MAV_MISSION_UNSUPPORTED),
        ("LOITER_TO_ALT (31)", [waypoint(5, 0, 8), waypoint(5, 5, 20, command=cmd.MAV_CMD_NAV_LOITER_TO_ALT)],
         cmd.MAV_MISSION_UNSUPPORTED),
        ("VTOL_LAND (85)", [waypoint(5, 0, 8), waypoint(0, 0, 0, command=cmd.MAV_CMD_NAV_VTOL_LAND)],
         cmd.MAV_MISSION_UNSUPPORTED),
        ("LOITER_TURNS with 0 turns", [waypoint(5, 0, 8, command=cmd.MAV_CMD_NAV_LOITER_TURNS, p1=0.0, p3=5.0)],
         cmd.MAV_MISSION_INVALID_PARAM1),
        ("waypoint in MAV_FRAME_LOCAL_NED", [waypoint(5, 0, 8), (cmd.MAV_FRAME_LOCAL_NED, cmd.MAV_CMD_NAV_WAYPOINT,
                                                                 0, 0, 0, 0, 0.0, 0.0, -8.0)],
         cmd.MAV_MISSION_UNSUPPORTED_FRAME),
    ]
    for what, items, expected in bad_uploads:
        mark = gcs.mark()
        ack = gcs.upload(items)
        assert ack.type == expected, \
            f"{what}: MISSION_ACK {mission_result_name(ack.type)}, expected {mission_result_name(expected)}"
        assert (ack.target_system, ack.target_component) == (250, 190), f"{what}: ACK not addressed to us: {ack}"
        time.sleep(0.3)
        assert any("refused" in t for t in gcs.texts(mark)), f"{what}: no STATUSTEXT: {gcs.texts(mark)}"
        assert gcs.mission_count() == len(good), f"{what}: the refused upload replaced the stored mission"

    # Armed but on the ground: impossible takeoff altitudes, then an orbit.
    gcs.expect(cmd.MAV_CMD_COMPONENT_ARM_DISARM, cmd.MAV_RESULT_ACCEPTED, 1)
    # 5000: >= home AMSL - 1, so read as AMSL (QGC's convention): 3360 m above home.
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_DENIED, 0, 0, 0, NAN, NAN, NAN, 5000.0, text="outside")
    # 200: relative (MAVProxy's convention), above the 120 m limit.
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_DENIED, 0, 0, 0, NAN, NAN, NAN, 200.0, text="outside")
    # 0.2 m relative, and 1639.5 AMSL (0.5 m below home): too low to be a takeoff.
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_DENIED, 0, 0, 0, NAN, NAN, NAN, 0.2, text="outside")
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_DENIED, 0, 0, 0, NAN, NAN, NAN, HOME[2] - 0.5,
               text="outside")
    gcs.expect(cmd.MAV_CMD_DO_ORBIT, cmd.MAV_RESULT_DENIED, 10.0, 2.0, 0, NAN, as_int=True,
               frame=cmd.MAV_FRAME_GLOBAL_INT, z=NAN, text="not flying")
    # Nothing of it moved the helicopter: still on the ground, armed, in hold.
    time.sleep(1.0)
    hb = gcs.heartbeat()
    assert px4_mode(hb.custom_mode) == (AUTO, SUB_LOITER), f"refused takeoffs changed the mode: {hb}"
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, f"disarmed by itself: {hb}"
    assert gcs.landed_state() == M.MAV_LANDED_STATE_ON_GROUND, f"not on the ground: {gcs.summary()}"
    assert abs(gcs.rel_alt()) < 0.3, f"left the ground: {gcs.summary()}"
    # Disarming on the ground needs no force.
    gcs.expect(cmd.MAV_CMD_COMPONENT_ARM_DISARM, cmd.MAV_RESULT_ACCEPTED, 0)
    gcs.heartbeat(lambda hb: not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 3.0, "a disarmed HEARTBEAT")


# --- in the air and while landing ----------------------------------------------------------------------------

@pytest.mark.timeout(120)
def test_refusals_in_flight_and_commands_during_landing(gcs_for):
    gcs = gcs_for(92)
    cmd = M
    gcs.set_param("RTL_RETURN_ALT", 12.0)
    gcs.take_off(10.0)

    # A second takeoff while flying.
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_DENIED, 0, 0, 0, NAN, NAN, NAN, 15.0, text="already flying")
    # Orbits with an impossible radius (0, 0.5 m) or speed (above MPC_XY_VEL_MAX 12 m/s).
    gcs.expect(cmd.MAV_CMD_DO_ORBIT, cmd.MAV_RESULT_DENIED, 0.0, 2.0, 0, NAN, as_int=True,
               frame=cmd.MAV_FRAME_GLOBAL_INT, z=NAN, text="radius")
    gcs.expect(cmd.MAV_CMD_DO_ORBIT, cmd.MAV_RESULT_DENIED, 0.5, 2.0, 0, NAN, as_int=True,
               frame=cmd.MAV_FRAME_GLOBAL_INT, z=NAN, text="radius")
    gcs.expect(cmd.MAV_CMD_DO_ORBIT, cmd.MAV_RESULT_DENIED, 10.0, 50.0, 0, NAN, as_int=True,
               frame=cmd.MAV_FRAME_GLOBAL_INT, z=NAN, text="speed")
    # Disarm in the air without force: refused, and it keeps flying.
    gcs.expect(cmd.MAV_CMD_COMPONENT_ARM_DISARM, cmd.MAV_RESULT_DENIED, 0, text="not landed")
    mark = gcs.mark()
    time.sleep(2.0)                                  # ~8-10 s simulated
    hover = gcs.since(mark, "GLOBAL_POSITION_INT")
    beats = gcs.since(mark, "HEARTBEAT")
    assert hover and beats, f"no telemetry after the refused disarm; {gcs.summary()}"
    assert all(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED for hb in beats), "disarmed in the air"
    assert all(px4_mode(hb.custom_mode) == (AUTO, SUB_LOITER) for hb in beats), \
        f"refused commands changed the mode: {beats[-1]}"
    alts = [m.relative_alt / 1000.0 for m in hover]
    speeds = [math.hypot(m.vx, m.vy) / 100.0 for m in hover]
    print(f"hover after refusals: altitude {min(alts):.2f}..{max(alts):.2f} m, max speed {max(speeds):.2f} m/s")
    assert min(alts) > 9.0 and max(alts) < 11.0, f"hover at 10 m left 9..11 m: {min(alts):.2f}..{max(alts):.2f}"
    assert max(speeds) < 1.0, f"refused orbit commands made it move: {max(speeds):.2f} m/s"

    # Land; mid-descent (0.5 m/s: ~4 s wall from 10 m to 8 m at speed-up 5): takeoff refused, reposition
    # without the change-mode flag refused, land again accepted (idempotent), then RTL accepted: it climbs
    # back to RTL_RETURN_ALT and lands at home.
    gcs.expect(cmd.MAV_CMD_NAV_LAND, cmd.MAV_RESULT_ACCEPTED, 0, 0, 0, NAN, NAN, NAN, NAN, settle=0.3)
    gcs.wait_mode(SUB_LAND)
    gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == cmd.MAV_LANDED_STATE_LANDING, 5.0,
             what="landed_state LANDING")
    gcs.wait_alt(lambda a: a < 8.5, 20.0, "the descent below 8.5 m")
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_DENIED, 0, 0, 0, NAN, NAN, NAN, 10.0, text="already flying",
               settle=0.15)
    lat, lon = offset_deg(10, 10)
    gcs.expect(cmd.MAV_CMD_DO_REPOSITION, cmd.MAV_RESULT_DENIED, -1, 0, 0, NAN, as_int=True,
               frame=cmd.MAV_FRAME_GLOBAL_INT, x=round(lat * 1e7), y=round(lon * 1e7), z=HOME[2] + 5,
               text="not in hold mode", settle=0.15)
    gcs.expect(cmd.MAV_CMD_NAV_LAND, cmd.MAV_RESULT_ACCEPTED, 0, 0, 0, NAN, NAN, NAN, NAN, settle=0.15)
    hb = gcs.heartbeat()
    assert px4_mode(hb.custom_mode) == (AUTO, SUB_LAND), f"refusals mid-descent changed the mode: {hb}"
    low = gcs.rel_alt()
    assert 1.0 < low < 8.5, f"the landing went on too fast or not at all: at {low:.2f} m"
    gcs.expect(cmd.MAV_CMD_NAV_RETURN_TO_LAUNCH, cmd.MAV_RESULT_ACCEPTED, settle=0.15)
    gcs.wait_mode(SUB_RTL)
    top = gcs.wait_alt(lambda a: a > 11.5, 20.0, "the RTL climb back to RTL_RETURN_ALT 12 m")
    print(f"RTL mid-descent at {low:.2f} m: climbed back to {top.relative_alt / 1000:.2f} m")
    gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == cmd.MAV_LANDED_STATE_ON_GROUND, 60.0,
             what="landed_state ON_GROUND after the RTL")
    gcs.heartbeat(lambda hb: not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10.0,
                  "a disarmed HEARTBEAT after the RTL landing")


# --- lost plant link -------------------------------------------------------------------------------------------

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG |
           M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)


@pytest.mark.timeout(90)
def test_plant_link_lost_and_restored(gcs_for):
    gcs = gcs_for(93)
    cmd = M
    status = gcs.wait("SYS_STATUS", since=0)
    assert status.onboard_control_sensors_health & SENSORS == SENSORS, f"unhealthy before the test: {status}"
    hb = gcs.heartbeat()
    assert hb.system_status == cmd.MAV_STATE_STANDBY, f"system_status {hb.system_status} before the test"

    world = gcs.stack.proc.pid          # `python -m bridge up`: the world runs in this process
    mark = gcs.mark()
    stopped_at = time.monotonic()
    os.kill(world, signal.SIGSTOP)
    try:
        lost = gcs.wait("STATUSTEXT", lambda m: "Simulator link lost" in m.text, 3.0, since=mark,
                        what="STATUSTEXT 'Simulator link lost'")
        assert lost.severity <= cmd.MAV_SEVERITY_CRITICAL, f"link loss announced at severity {lost.severity}"
        gcs.heartbeat(lambda hb: hb.system_status == cmd.MAV_STATE_CRITICAL, 3.0, "HEARTBEAT system_status CRITICAL")
        # Still answering: AUTOPILOT_VERSION and SYS_STATUS on request.
        req = gcs.mark()
        gcs.expect(cmd.MAV_CMD_REQUEST_MESSAGE, cmd.MAV_RESULT_ACCEPTED, cmd.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        gcs.wait("AUTOPILOT_VERSION", None, 2.0, since=req, what="AUTOPILOT_VERSION while the world is stopped")
        req = gcs.mark()
        gcs.expect(cmd.MAV_CMD_REQUEST_MESSAGE, cmd.MAV_RESULT_ACCEPTED, cmd.MAVLINK_MSG_ID_SYS_STATUS)
        sys_status = gcs.wait("SYS_STATUS", None, 2.0, since=req, what="SYS_STATUS while the world is stopped")
        assert not sys_status.onboard_control_sensors_health & SENSORS, \
            f"sensors still reported healthy without a simulator: {sys_status}"
        assert not sys_status.onboard_control_sensors_health & cmd.MAV_SYS_STATUS_PREARM_CHECK, \
            f"PREARM_CHECK healthy without a simulator: {sys_status}"
        # And refusing to arm, saying why.
        gcs.expect(cmd.MAV_CMD_COMPONENT_ARM_DISARM, cmd.MAV_RESULT_DENIED, 1, text="simulator")
        # Parameters still work.
        gcs.set_param("MIS_TAKEOFF_ALT", 4.0)
        time.sleep(max(0.0, 3.0 - (time.monotonic() - stopped_at)))
        beats = gcs.since(mark, "HEARTBEAT")
        assert len(beats) >= 2, f"only {len(beats)} HEARTBEATs in {time.monotonic() - stopped_at:.1f} s of stop"
        # Heartbeats already in flight when the world stopped may still say STANDBY; none after the report.
        stopped = gcs.since(mark)
        after_report = [m for m in stopped[stopped.index(lost) + 1:] if m.get_type() == "HEARTBEAT"]
        assert after_report and all(hb.system_status == cmd.MAV_STATE_CRITICAL for hb in after_report), \
            f"HEARTBEAT system_status during the stop: {[hb.system_status for hb in beats]}"
        streamed = len(gcs.since(mark, "SYS_STATUS")) - 1          # less the one we asked for
        print(f"during the stop: {len(beats)} HEARTBEATs (status {[hb.system_status for hb in beats]}), "
              f"{streamed} SYS_STATUS streamed unasked")
    finally:
        mark = gcs.mark()               # before the world runs again: the restore may be reported at once
        os.kill(world, signal.SIGCONT)
    stop_s = time.monotonic() - stopped_at
    gcs.wait("STATUSTEXT", lambda m: "Simulator link restored" in m.text, 5.0, since=mark,
             what="STATUSTEXT 'Simulator link restored'")
    gcs.heartbeat(lambda hb: hb.system_status == cmd.MAV_STATE_STANDBY, 5.0, "HEARTBEAT back to STANDBY")
    gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & (SENSORS | cmd.MAV_SYS_STATUS_PREARM_CHECK)
             == SENSORS | cmd.MAV_SYS_STATUS_PREARM_CHECK, 10.0, since=mark, what="a healthy SYS_STATUS again")
    print(f"world stopped {stop_s:.1f} s wall; texts {gcs.texts(0)}")
    assert gcs.texts(0).count("Simulator link lost: actuators off, sensors unhealthy") == 1, gcs.texts(0)
    # Long texts come in chunks; each text needs an id of its own, or a receiver splices them together.
    firsts = [(m.id, m.text) for m in gcs.since(0, "STATUSTEXT") if m.id and m.chunk_seq == 0]
    ids = [i for i, _ in firsts]
    problems = []
    if len(set(ids)) != len(ids):
        problems.append(f"distinct multi-chunk STATUSTEXTs share an id (MAVLink: 'unique identifier for this "
                        f"statustext message'): first chunks (id, text) {firsts}")
    # It flies again: arm, take off to the MIS_TAKEOFF_ALT set while the world was stopped, land.
    gcs.expect(cmd.MAV_CMD_COMPONENT_ARM_DISARM, cmd.MAV_RESULT_ACCEPTED, 1)
    gcs.expect(cmd.MAV_CMD_NAV_TAKEOFF, cmd.MAV_RESULT_ACCEPTED, 0, 0, 0, NAN, NAN, NAN, NAN)
    gcs.wait_mode(SUB_LOITER, timeout=30.0)
    gcs.wait_alt(lambda a: abs(a - 4.0) < 1.0, 5.0, "hover at MIS_TAKEOFF_ALT 4 m")
    gcs.expect(cmd.MAV_CMD_NAV_LAND, cmd.MAV_RESULT_ACCEPTED, 0, 0, 0, NAN, NAN, NAN, NAN)
    gcs.heartbeat(lambda hb: not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 40.0, "disarmed after landing")
    assert not problems, "\n".join(problems)

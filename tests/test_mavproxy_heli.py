"""The real MAVProxy (1.8.75) flying the helicopter stack over the autopilot's TCP link.

MAVProxy runs as a child process driven through a stdin pipe (its `--non-interactive` mode does not
read stdin); we wait for the lines it prints. A pymavlink recorder on the stack's GCS UDP link checks
what the vehicle really did: the altitude of `takeoff 6` (relative, MAVProxy's convention; reference
mavlink-clients.md 1.1), the waypoints of the `wp load`ed QGC WPL 110 file flown, the landing, the
disarm. Mode-by-name is broken for PX4 identity in MAVProxy (reference section 8), so the mission is
started with `long DO_SET_MODE 129 4 4`.

The WPL file has MAVProxy's home line 0 (absolute altitude), as `wp save` writes it and as every WPL
file has. Reference 1.1 and 6.7: a PX4-identity SITL should treat that seq-0 waypoint equal to home
as home, not as a waypoint at ground level; the test asserts the helicopter did not descend towards
the ground before the NAV_LAND item.

Speed-up 5. Flown twice: by a lone helicopter (instance offset 86), and by the helicopter of a
`--vehicles rover,heli` stack (offsets 89-90), where it is vehicle 1, starts on the rover's deck and
shares the GCS link with the rover; MAVProxy is then connected to the helicopter's TCP port.
"""
import math
import time

import pytest
from pymavlink import mavutil

from geodesy import distance_m
from tests.mavclient import Link
from tests.mavproxy_driver import MavProxy, write_wpl

M = mavutil.mavlink
HOME = (39.6766, -104.9619, 1640.0)
EARTH_R = 6378137.0
AUTO_LOITER = (4 << 16) | (3 << 24)
AUTO_MISSION = (4 << 16) | (4 << 24)
TAKEOFF_ALT = 6.0
POS_TOL_M, ALT_TOL_M = 2.0, 1.0


def offset_deg(north_m, east_m):
    lat = HOME[0] + math.degrees(north_m / EARTH_R)
    lon = HOME[1] + math.degrees(east_m / (EARTH_R * math.cos(math.radians(HOME[0]))))
    return lat, lon


# (north m, east m, relative altitude m) of the waypoints, then the NAV_LAND point.
WAYPOINTS = [(10.0, 0.0, 6.0), (10.0, 10.0, 7.0), (0.0, 10.0, 8.0)]
LAND_AT = (0.0, 4.0)


def wpl_rows():
    """QGC WPL 110 rows: (seq, current, frame, command, p1, p2, p3, p4, lat, lon, alt, autocontinue)."""
    rows = [(0, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, HOME[0], HOME[1], HOME[2], 1)]
    for n, e, alt in WAYPOINTS:
        lat, lon = offset_deg(n, e)
        rows.append((len(rows), 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 0, 1.0, 0, 0,
                     round(lat, 7), round(lon, 7), alt, 1))
    lat, lon = offset_deg(*LAND_AT)
    rows.append((len(rows), 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0,
                 round(lat, 7), round(lon, 7), 0.0, 1))
    return rows


class HeliRecorder(Link):
    """The flight as the autopilot streams it to the GCS UDP link (recording starts after its first HEARTBEAT)."""

    SUMMARY_KINDS = ("HEARTBEAT", "MISSION_CURRENT", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT")

    def summary(self):
        texts = [m.text for m in self.since(0, "STATUSTEXT")]
        return f"{super().summary()}; STATUSTEXTs {texts[-10:]}"

    def track_text(self, since=0, every_s=2.0):
        lines, next_t, seq = [], -1.0, None
        for m in self.since(since):
            kind = m.get_type()
            if kind == "MISSION_CURRENT":
                seq = f"{m.seq}/{m.mission_state}"
            elif kind == "STATUSTEXT":
                lines.append(f"    STATUSTEXT {m.text!r}")
            elif kind == "GLOBAL_POSITION_INT" and m.time_boot_ms / 1000.0 >= next_t:
                next_t = m.time_boot_ms / 1000.0 + every_s
                n = math.radians(m.lat * 1e-7 - HOME[0]) * EARTH_R
                e = math.radians(m.lon * 1e-7 - HOME[1]) * EARTH_R * math.cos(math.radians(HOME[0]))
                lines.append(f"  t={m.time_boot_ms / 1000:7.1f} N={n:6.1f} E={e:6.1f} rel={m.relative_alt / 1000:6.2f}"
                             f" mission={seq}")
        return "\n".join(lines)


def per_sample_current(rec, mark):
    """[(GLOBAL_POSITION_INT, MISSION_CURRENT.seq last seen before it)] from mark on."""
    seq, out = None, []
    for m in rec.since(mark):
        if m.get_type() == "MISSION_CURRENT":
            seq = m.seq
        elif m.get_type() == "GLOBAL_POSITION_INT":
            out.append((m, seq))
    return out


@pytest.mark.timeout(150)
@pytest.mark.parametrize("vehicles, offset", [(("heli",), 86), (("rover", "heli"), 89)], ids=["heli", "rover,heli"])
def test_mavproxy_arm_takeoff_wp_load_mission_and_land(stack_factory, tmp_path, vehicles, offset):
    stack = stack_factory(vehicles=vehicles, speedup="5", offset=offset)
    index = vehicles.index("heli")
    rows = wpl_rows()
    wpl = tmp_path / "heli_mission.txt"
    write_wpl(wpl, rows)
    rec = HeliRecorder(stack.gcs_url(), stack.sysid(index))
    mp = None
    report = []
    flight_mark = 0
    try:
        rec.wait_ready(timeout=20)
        started = time.monotonic()
        mp = MavProxy(stack.tcp_url(index), tmp_path)
        m = mp.expect(r"Detected vehicle (\d+):(\d+)", 20, what="Detected vehicle")
        assert (int(m.group(1)), int(m.group(2))) == (stack.sysid(index), 1), f"MAVProxy picked {m.group(0)}"
        mp.expect(r"Received (\d+) parameters", 20, what="Received N parameters")

        # Arm.
        mark = mp.mark()
        mp.send("arm throttle")
        m = mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: (\w+)", 10, mark, "the ARM_DISARM ack")
        assert m.group(1) == "ACCEPTED", f"arming refused: {m.group(0)}\n{mp.tail(mark)}"
        rec.wait("HEARTBEAT", lambda hb: hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 5, what="an armed HEARTBEAT")

        # takeoff 6: NAV_TAKEOFF p7 = 6, relative to home.
        flight_mark = rec.mark()
        mark = mp.mark()
        mp.send(f"takeoff {TAKEOFF_ALT:g}")
        m = mp.expect(r"COMMAND_ACK: NAV_TAKEOFF: (\w+)", 10, mark, "the NAV_TAKEOFF ack")
        assert m.group(1) == "ACCEPTED", f"takeoff refused: {m.group(0)}\n{mp.tail(mark)}"
        rec.wait("HEARTBEAT", lambda hb: hb.custom_mode == AUTO_LOITER, 30,
                 what="AUTO.LOITER after the takeoff (rotor run-up ~6 s simulated, then the climb)")
        hover = rec.wait("GLOBAL_POSITION_INT", lambda p: True, 3, what="GLOBAL_POSITION_INT")
        report.append(f"takeoff {TAKEOFF_ALT:g}: hover at {hover.relative_alt / 1000:.2f} m relative")
        assert abs(hover.relative_alt / 1000.0 - TAKEOFF_ALT) < ALT_TOL_M, \
            (f"takeoff {TAKEOFF_ALT:g} hovers at {hover.relative_alt / 1000:.2f} m relative "
             f"(AMSL {hover.alt / 1000:.1f})")

        # wp load: every line, home included, as MISSION_ITEM_INT.
        mp.wp_load(wpl, len(rows))

        # Start it in mission mode (cmdlong), and wait for the end: landed and disarmed.
        mission_mark = rec.mark()
        mark = mp.mark()
        mp.send("long DO_SET_MODE 129 4 4")
        m = mp.expect(r"COMMAND_ACK: DO_SET_MODE: (\w+)", 10, mark, "the DO_SET_MODE ack")
        assert m.group(1) == "ACCEPTED", f"mission mode refused: {m.group(0)}\n{mp.tail(mark)}"
        rec.wait("HEARTBEAT", lambda hb: hb.custom_mode == AUTO_MISSION, 5, what="custom_mode AUTO.MISSION")
        # Waypoints first (~30 m of legs at 5 m/s: ~15 s simulated), until the NAV_LAND item is current.
        land_seq = len(rows) - 1
        rec.wait("MISSION_CURRENT", lambda c: c.seq == land_seq, 40,
                 what=f"MISSION_CURRENT seq {land_seq} (NAV_LAND)", since=mission_mark)
        samples = per_sample_current(rec, mission_mark)
        for i, (n, e, alt) in enumerate(WAYPOINTS, start=1):
            lat, lon = offset_deg(n, e)
            near = [p for p, _ in samples if distance_m(p.lat * 1e-7, p.lon * 1e-7, lat, lon) < POS_TOL_M]
            closest = min(distance_m(p.lat * 1e-7, p.lon * 1e-7, lat, lon) for p, _ in samples)
            assert near, f"never within {POS_TOL_M} m of waypoint {i} (closest {closest:.1f} m)"
            alt_err = min(abs(p.relative_alt / 1000.0 - alt) for p in near)
            report.append(f"waypoint {i}: closest {closest:.2f} m, altitude error there {alt_err:.2f} m")
            assert alt_err < ALT_TOL_M, f"waypoint {i} passed {alt_err:.1f} m off its altitude {alt} m"
        # Line 0 is MAVProxy's home line: the helicopter must not go down to it (checked at the end, so
        # that the landing is exercised too).
        problems = []
        lowest = min(p.relative_alt / 1000.0 for p, seq in samples if seq is not None and seq < land_seq)
        report.append(f"lowest altitude before the NAV_LAND item: {lowest:.2f} m")
        if lowest < TAKEOFF_ALT - 2 * ALT_TOL_M:
            seq0 = [p.relative_alt / 1000.0 for p, seq in samples if seq == 0]
            problems.append(f"before the NAV_LAND item the helicopter went down to {lowest:.2f} m relative (while "
                            f"seq 0 was current: {min(seq0, default=float('nan')):.2f} m): the WPL home line (seq 0, "
                            f"frame 0, alt {HOME[2]} m AMSL = home) was flown as a waypoint at ground level")

        # NAV_LAND: over its point, an ~8 m descent at 0.5 m/s (~20 s simulated), then disarm.
        at_land = rec.latest("GLOBAL_POSITION_INT")
        land_lat, land_lon = offset_deg(*LAND_AT)

        def land_state():
            p = rec.latest("GLOBAL_POSITION_INT")
            return (f"{distance_m(p.lat * 1e-7, p.lon * 1e-7, land_lat, land_lon):.1f} m from the NAV_LAND point at "
                    f"{p.relative_alt / 1000:.1f} m up (when the item became current: "
                    f"{distance_m(at_land.lat * 1e-7, at_land.lon * 1e-7, land_lat, land_lon):.1f} m, "
                    f"{at_land.relative_alt / 1000:.1f} m up)")
        try:
            done = rec.wait("MISSION_CURRENT", lambda c: c.mission_state == M.MISSION_STATE_COMPLETE, 45,
                            what="MISSION_CURRENT mission_state COMPLETE", since=mission_mark)
        except AssertionError as exc:
            raise AssertionError("\n".join([f"{exc}; {land_state()}"] + problems)) from None
        mp.expect(r"Mission finished", 5, mark, "the 'Mission finished' STATUSTEXT")
        assert done.seq == land_seq, f"mission complete at seq {done.seq}, the last item is {land_seq}"
        rec.wait("EXTENDED_SYS_STATE", lambda s: s.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 10,
                 what="EXTENDED_SYS_STATE landed_state ON_GROUND", since=mission_mark)
        rec.wait("HEARTBEAT", lambda hb: not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10,
                 what="a disarmed HEARTBEAT after the landing", since=mission_mark)
        mp.expect(r"\bDISARMED\b", 5, mark, "DISARMED")
        reached = [m.seq for m in rec.since(mission_mark, "MISSION_ITEM_REACHED")]
        report.append(f"MISSION_ITEM_REACHED {reached}")
        assert reached[-1:] == [land_seq], f"the NAV_LAND item was never reached: {reached}"
        last = rec.latest("GLOBAL_POSITION_INT")
        d_land = distance_m(last.lat * 1e-7, last.lon * 1e-7, land_lat, land_lon)
        report.append(f"landed {d_land:.2f} m from the NAV_LAND point, relative altitude "
                      f"{last.relative_alt / 1000:.2f} m")
        assert d_land < POS_TOL_M, f"landed {d_land:.1f} m from the NAV_LAND point"
        assert not problems, "\n".join(problems)
        report.append(f"MAVProxy session {time.monotonic() - started:.1f} s wall")
    finally:
        if mp is not None:
            mp.close()
            print("--- MAVProxy output ---\n" + mp.tail(limit=200))
        print("--- recorded flight (GCS link) ---\n" + rec.track_text(flight_mark))
        rec.close()
        print("\n".join(report))
        print(f"--- stack log (tail) ---\n{stack.log()[-3000:]}")

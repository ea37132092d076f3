"""The real MAVProxy (1.8.75) against the rover stack over the autopilot's TCP link.

MAVProxy runs as a child process whose stdin we drive through a pipe (its `--non-interactive` mode does
not read stdin at all); we wait for the lines it prints after each command. A separate pymavlink GCS on the
stack's UDP GCS link checks that the vehicle really holds what MAVProxy reported (mission, parameter,
arming, mode). Reference mavlink-clients.md section 8: mode-by-name is broken for PX4 identity in MAVProxy,
so the mission is started with `long DO_SET_MODE 129 4 4`.
"""
import math
import re
import time

import pytest
from pymavlink import mavutil

from geodesy import distance_m
from tests.mavclient import Client
from tests.mavproxy_driver import MavProxy, write_wpl

M = mavutil.mavlink
HOME = (39.6766, -104.9619, 1640.0)
EARTH_R = 6378137.0
AUTO_MISSION = (4 << 16) | (4 << 24)      # PX4 custom_mode AUTO.MISSION


def offset_deg(north_m, east_m):
    lat = HOME[0] + math.degrees(north_m / EARTH_R)
    lon = HOME[1] + math.degrees(east_m / (EARTH_R * math.cos(math.radians(HOME[0]))))
    return lat, lon


# QGC WPL 110 rows: (seq, current, frame, command, p1, p2, p3, p4, lat, lon, alt, autocontinue).
# Line 0 is home (MAVProxy's convention, absolute altitude); then three waypoints, one with a 3 s hold.
def wpl_rows():
    rows = [(0, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, HOME[0], HOME[1], HOME[2], 1)]
    for seq, (n, e, hold_s) in enumerate([(10, 0, 0), (10, 10, 3), (0, 10, 0)], start=1):
        lat, lon = offset_deg(n, e)
        rows.append((seq, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, hold_s, 1.0, 0, 0,
                     round(lat, 7), round(lon, 7), 0.0, 1))
    return rows


# Equivalent frames: MAVProxy may send the _INT variants of a frame in MISSION_ITEM_INT.
SAME_FRAME = {0: 0, 5: 0, 3: 3, 6: 3}


# --- pymavlink cross-checks --------------------------------------------------------------------------------------

def download_mission(gcs):
    ts, tc = gcs.target
    gcs.drain()
    gcs.mav.mission_request_list_send(ts, tc, M.MAV_MISSION_TYPE_MISSION)
    count = gcs.recv("MISSION_COUNT", 3)
    assert count is not None, "no MISSION_COUNT answer to MISSION_REQUEST_LIST"
    items = []
    for seq in range(count.count):
        gcs.mav.mission_request_int_send(ts, tc, seq, M.MAV_MISSION_TYPE_MISSION)
        item = gcs.recv("MISSION_ITEM_INT", 3, lambda m: m.seq == seq)
        assert item is not None, f"vehicle did not send mission item {seq} of {count.count}"
        items.append(item)
    gcs.mav.mission_ack_send(ts, tc, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
    return count.count, items


def read_param(gcs, name):
    ts, tc = gcs.target
    gcs.drain()
    gcs.mav.param_request_read_send(ts, tc, name.encode(), -1)
    msg = gcs.recv("PARAM_VALUE", 3, lambda m: m.param_id == name)
    assert msg is not None, f"no PARAM_VALUE for {name}"
    return msg


def wait_heartbeat_where(gcs, condition, timeout, what):
    hb = gcs.recv("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1 and condition(m))
    assert hb is not None, f"no vehicle HEARTBEAT with {what} within {timeout} s"
    return hb


# --- the test -------------------------------------------------------------------------------------------------------

WP_LINE = re.compile(r"(?:^|\s)(\d+) (\d+) (-?\d+\.\d+) (-?\d+\.\d+) (-?\d+\.\d+) "
                     r"p1=(\S+) p2=(\S+) p3=(\S+) p4=(\S+) cur=(\d) auto=(\d)")


@pytest.mark.timeout(120)
def test_mavproxy_arm_wp_load_list_param_and_mission(rover_stack, tmp_path):
    rows = wpl_rows()
    wpl = tmp_path / "rover_square.txt"
    write_wpl(wpl, rows)
    sysid = rover_stack.sysid()
    gcs = Client(rover_stack.gcs_url())
    mp = None
    try:
        gcs.wait_heartbeat()
        gcs.wait_ready()
        param_count = read_param(gcs, "MPC_XY_CRUISE").param_count

        mp = MavProxy(rover_stack.tcp_url(), tmp_path)
        m = mp.expect(r"Detected vehicle (\d+):(\d+)", 20, what="Detected vehicle")
        started = time.monotonic()          # MAVProxy's own start-up (2-5 s on a loaded machine) is not timed
        assert (int(m.group(1)), int(m.group(2))) == (sysid, 1), f"MAVProxy picked {m.group(0)}, expected {sysid}:1"
        # Parameters: MAVProxy asks MAVLink FTP for ArduPilot's @PARAM/param.pck first; the vehicle has
        # no such file (FileNotFound), so the PARAM_REQUEST_LIST fallback should finish well before
        # FTP's ~11 s timeout (reference 7, 1.4 item 4).
        m = mp.expect(r"Received (\d+) parameters", 20, what="Received N parameters")
        fetch_s = time.monotonic() - started
        assert int(m.group(1)) == param_count, f"MAVProxy got {m.group(1)} params, the vehicle has {param_count}"
        assert fetch_s < 10.0, f"parameter download took {fetch_s:.1f} s: the FTP fallback is slow"

        # Arm.
        mark = mp.mark()
        mp.send("arm throttle")
        m = mp.expect(r"COMMAND_ACK: COMPONENT_ARM_DISARM: (\w+)", 10, mark, "the ARM_DISARM ack")
        assert m.group(1) == "ACCEPTED", f"arming refused: {m.group(0)}\n{mp.tail(mark)}"
        mp.expect(r"\bARMED\b", 5, mark, "ARMED")
        wait_heartbeat_where(gcs, lambda hb: hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 5, "the armed flag")

        # wp load: MAVProxy sends every line, home included, as MISSION_ITEM_INT.
        mp.wp_load(wpl, len(rows))

        count, items = download_mission(gcs)
        assert count == len(rows), f"vehicle reports {count} mission items after wp load, MAVProxy sent {len(rows)}"
        for item, row in zip(items, rows):
            seq, _, frame, command, p1, p2, _, _, lat, lon, alt, _ = row
            assert item.command == command and SAME_FRAME.get(item.frame) == frame, \
                f"item {seq}: command/frame {item.command}/{item.frame}, loaded {command}/{frame}"
            assert abs(item.x - lat * 1e7) <= 1.5 and abs(item.y - lon * 1e7) <= 1.5, \
                f"item {seq} at {item.x}, {item.y}; loaded {lat}, {lon}"
            assert item.z == pytest.approx(alt, abs=1e-3) and item.param1 == pytest.approx(p1), \
                f"item {seq}: z {item.z} p1 {item.param1}; loaded {alt}, {p1}"

        # wp list: MAVProxy downloads it again and prints one line per item.
        mark = mp.mark()
        mp.send("wp list")
        mp.expect(rf"Saved {len(rows)} waypoints to", 15, mark, "Saved N waypoints")
        listed = [WP_LINE.search(line) for line in mp.since(mark)]
        listed = [x for x in listed if x]
        assert len(listed) == len(rows), f"wp list printed {len(listed)} items, expected {len(rows)}:\n{mp.tail(mark)}"
        for x, row in zip(listed, rows):
            seq, _, frame, command, p1, p2, _, _, lat, lon, alt, _ = row
            assert (int(x.group(1)), SAME_FRAME.get(int(x.group(2)))) == (command, frame), f"{x.group(0)} vs {row}"
            assert abs(float(x.group(3)) - lat) < 2e-7 and abs(float(x.group(4)) - lon) < 2e-7, \
                f"listed {x.group(0)}; loaded {lat}, {lon}"
            assert float(x.group(5)) == pytest.approx(alt, abs=1e-3), f"listed {x.group(0)}; loaded alt {alt}"
            assert float(x.group(6)) == pytest.approx(p1) and float(x.group(7)) == pytest.approx(p2), \
                f"listed {x.group(0)}; loaded p1 {p1} p2 {p2}"

        # Parameter set/show, then the value from the vehicle itself.
        mark = mp.mark()
        mp.send("param set MPC_XY_CRUISE 1.5")
        deadline = time.monotonic() + 5
        while read_param(gcs, "MPC_XY_CRUISE").param_value != pytest.approx(1.5) and time.monotonic() < deadline:
            time.sleep(0.2)
        value = read_param(gcs, "MPC_XY_CRUISE")
        assert value.param_value == pytest.approx(1.5) and value.param_type == M.MAV_PARAM_TYPE_REAL32, \
            f"the vehicle holds {value}; MAVProxy output:\n{mp.tail(mark)}"
        mp.send("param show MPC_XY_CRUISE")
        mp.expect(r"MPC_XY_CRUISE\s+1\.5\b", 5, mark, "MPC_XY_CRUISE 1.5")
        assert not any("Failed to set" in line for line in mp.since(mark)), mp.tail(mark)

        # Mission mode through the cmdlong module (mode-by-name is broken for PX4 identity), then run it.
        mark = mp.mark()
        mp.send("long DO_SET_MODE 129 4 4")
        m = mp.expect(r"COMMAND_ACK: DO_SET_MODE: (\w+)", 10, mark, "the DO_SET_MODE ack")
        assert m.group(1) == "ACCEPTED", f"mission mode refused: {m.group(0)}\n{mp.tail(mark)}"
        wait_heartbeat_where(gcs, lambda hb: hb.custom_mode == AUTO_MISSION, 5, "custom_mode AUTO.MISSION")
        mp.expect(r"Mode MISSION", 5, mark, "Mode MISSION")
        last = len(rows) - 1
        mp.expect(rf"\bwaypoint {last}\b", 40, mark, f"waypoint {last}")
        done = gcs.recv("MISSION_CURRENT", 40, lambda c: c.mission_state == M.MISSION_STATE_COMPLETE)
        assert done is not None, f"mission never reported complete; MAVProxy:\n{mp.tail(mark)}"
        mp.expect(r"Mission finished", 5, mark, "the 'Mission finished' STATUSTEXT")
        pos = gcs.recv("GLOBAL_POSITION_INT", 3)
        _, _, _, _, _, _, _, _, lat, lon, _, _ = rows[last]
        d = distance_m(pos.lat * 1e-7, pos.lon * 1e-7, lat, lon)
        assert d < 2.0, f"mission complete {d:.1f} m from the last waypoint"
        print(f"MAVProxy session: params after {fetch_s:.1f} s, total {time.monotonic() - started:.1f} s")
    finally:
        if mp is not None:
            mp.close()
            print("--- MAVProxy output ---\n" + mp.tail(limit=400))
        gcs.close()
        print(f"--- stack log (tail) ---\n{rover_stack.log()[-3000:]}")

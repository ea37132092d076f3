"""Recording a real run (`python -m bridge up --record`): every link of the vehicle with real clients
on it, read back by pymavlink's mavlogdump.py and the mcap library; determinism with and without
recording; a SIGKILL in the middle of a run; and `python -m gcs replay` onto a UDP port."""
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from mcap.reader import make_reader
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from records import open_recording
from records.mcapfile import CHUNK_INTERVAL_S
from records.frames import FrameSplitter, header
from records.tlog import read_tlog
from tests.conftest import ROOT

M = mavlink
PLAN = os.path.join(ROOT, "missions", "ugv_course9.plan")
MAVLOGDUMP = os.path.join(os.path.dirname(sys.executable), "mavlogdump.py")
OFFSET_CLIENTS, OFFSET_PLAIN, OFFSET_RECORDED, OFFSET_KILL = 71, 72, 73, 74
WATCH_FROM_S = 50.0


def bridge_cmd(offset, record_dir=None, seed=5, duration=None, speedup="max", extra=()):
    cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", "rover", "--speedup", str(speedup), "--seed", str(seed),
           "--mission", PLAN, "--autostart", "--instance-offset", str(offset), "--gcs-port", str(15000 + offset),
           "--param-dir", os.path.join(record_dir or "/tmp", f"params-{offset}"), "--quiet", *extra]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    if record_dir:
        cmd += ["--record", record_dir]
    return cmd


class UdpListener:
    """A GCS on the vehicle's GCS port: every datagram with its (monotonic) arrival time."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.datagrams, self.vehicle_address = [], None
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while self.running:
            try:
                data, addr = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            self.vehicle_address = addr
            self.datagrams.append((time.monotonic(), data))

    def frames(self):
        return [d for _, d in self.datagrams]

    def stop(self):
        self.running = False
        self.thread.join()
        self.sock.close()


def wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"{what} not within {timeout} s"
        time.sleep(0.02)


def gcs_heartbeat(mav):
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3).pack(mav)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A recorded mission with three clients: the GCS on the GCS port, a second GCS peer on the same
    link (so broadcasts go to two peers), and a TCP client (MAVProxy's --master tcp: link)."""
    directory = str(tmp_path_factory.mktemp("live"))
    offset = OFFSET_CLIENTS
    listener = UdpListener(15000 + offset)
    log = open(os.path.join(directory, "..", "live-stack.log"), "w")
    proc = subprocess.Popen(bridge_cmd(offset, directory, duration=40, speedup=8), cwd=ROOT, stdout=log,
                            stderr=subprocess.STDOUT)
    peer_mav = mavutil.mavlink.MAVLink(None, srcSystem=254, srcComponent=190)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.settimeout(0.05)
    peer_got, tcp_got, tcp_sent = [], bytearray(), []
    try:
        wait_for(lambda: listener.vehicle_address is not None, 30, "the vehicle's first datagram")
        tcp = socket.create_connection(("127.0.0.1", 5760 + 10 * offset), timeout=5)
        tcp.settimeout(0.05)
        tcp_mav = mavutil.mavlink.MAVLink(None, srcSystem=253, srcComponent=190)
        while proc.poll() is None:
            peer.sendto(gcs_heartbeat(peer_mav), listener.vehicle_address)
            beat = gcs_heartbeat(tcp_mav)
            try:
                tcp.sendall(beat[:5])              # one frame in two TCP segments
                time.sleep(0.01)
                tcp.sendall(beat[5:])
                tcp_sent.append(beat)
            except OSError:                        # the run ended: the autopilot closed the link
                break
            for sock, sink in ((peer, peer_got), (tcp, tcp_got)):
                try:
                    while True:
                        data = sock.recv(65536)
                        if not data:
                            break
                        sink.append(data) if sink is peer_got else sink.extend(data)
                except (socket.timeout, OSError):
                    pass
            time.sleep(0.1)
        assert proc.wait(timeout=30) == 0, open(log.name).read()
        tcp.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.stop()
        peer.close()
        log.close()
    sysid = offset + 1
    return {"dir": directory, "sysid": sysid, "gcs_frames": listener.frames(), "peer_frames": peer_got,
            "tcp_received": bytes(tcp_got), "tcp_sent": tcp_sent}


def tlog_frames(path, sysid, direction):
    own = lambda f: header(f)[1] == sysid
    return [f for _, f in read_tlog(path) if own(f) == (direction == "out")]


def test_every_gcs_packet_is_recorded_once_per_link(live_run):
    d, sysid = live_run["dir"], live_run["sysid"]
    out = tlog_frames(os.path.join(d, f"vehicle{sysid}-gcs.tlog"), sysid, "out")
    assert len(out) > 500
    assert out == live_run["gcs_frames"], "the tlog must hold exactly what the GCS received, in order"
    assert len(live_run["peer_frames"]) > 50, "the second GCS peer received nothing: the test proves little"
    assert set(live_run["peer_frames"]) <= set(out)
    assert all(a != b for a, b in zip(out, out[1:])), "a broadcast to two peers was recorded twice"
    gcs_in = tlog_frames(os.path.join(d, f"vehicle{sysid}-gcs.tlog"), sysid, "in")
    assert gcs_in and all(header(f)[1] == 254 for f in gcs_in), "the second peer's heartbeats must be recorded"


def test_tcp_link_frames_are_whole_in_both_directions(live_run):
    d, sysid = live_run["dir"], live_run["sysid"]
    path = os.path.join(d, f"vehicle{sysid}-tcp.tlog")
    recorded, sent = tlog_frames(path, sysid, "in"), live_run["tcp_sent"]
    # (the last one may have been on its way as the run ended, unread)
    assert len(recorded) >= len(sent) - 1 and recorded == sent[:len(recorded)], \
        "heartbeats sent in two TCP segments each must be recorded as whole frames"
    received = FrameSplitter().feed(live_run["tcp_received"])
    out = tlog_frames(path, sysid, "out")
    assert len(received) > 100 and out[:len(received)] == received


def mavlogdump_count(path):
    done = subprocess.run([sys.executable, MAVLOGDUMP, "--no-bad-data", "--dialect", "common", path],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if re.match(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d+: [A-Z_0-9]+ ", ln)]
    return len(lines), done.stdout


def test_tlogs_open_in_mavlogdump_and_match_the_mcap(live_run):
    d, sysid = live_run["dir"], live_run["sysid"]
    with open(os.path.join(d, "run.mcap"), "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes, "a clean stop must finalise the MCAP with an index"
    decoded = {}
    for cid, ch in summary.channels.items():
        if ch.metadata.get("content") == "decoded":
            key = (int(ch.metadata["vehicle"]), ch.metadata["link"])
            decoded[key] = decoded.get(key, 0) + summary.statistics.channel_message_counts.get(cid, 0)
    assert {link for _, link in decoded} == {"gcs", "offboard", "tcp", "plant"}
    for link in ("gcs", "offboard", "tcp", "plant"):
        path = os.path.join(d, f"vehicle{sysid}-{link}.tlog")
        count, text = mavlogdump_count(path)
        assert count == decoded[(sysid, link)] == sum(1 for _ in read_tlog(path)), \
            f"{link}: mavlogdump decoded {count}, the MCAP holds {decoded[(sysid, link)]}"
        if link == "plant":        # the co-simulation link of the vehicle's hosted plant (bridge/cosim.py)
            assert "COMMAND_INT" in text and "ODOMETRY" in text and "COMMAND_ACK" in text
    topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values() if ch.schema_id}
    assert topics[f"/vehicle{sysid}/truth/location"] == "foxglove.LocationFix"
    assert topics[f"/vehicle{sysid}/truth/pose"] == "foxglove.PoseInFrame"
    assert topics[f"/vehicle{sysid}/plant/in/COMMAND_INT"] == "mavlink.common.COMMAND_INT"
    assert topics[f"/vehicle{sysid}/plant/out/ODOMETRY"] == "mavlink.common.ODOMETRY"
    manifest = json.load(open(os.path.join(d, "run.json")))
    assert manifest["complete"] and manifest["lost_tap_datagrams"] == 0 and manifest["bad_bytes"] == 0


def test_sim_time_stamps_follow_the_plant_link(live_run):
    """A recorded grant of co-simulation steps is stamped with the simulated time its first step
    starts; a report of steps with the time they ran up to, and it holds every step's truth."""
    rec = open_recording(live_run["dir"])
    grants = list(rec.messages(link="plant", types="COMMAND_INT", start_s=8, end_s=14))
    assert len(grants) >= 3
    assert all(abs(m.sim_time_s - m.msg.x * m.msg.y * 1e-6) < 1e-6 for m in grants)
    grant_ends = [(m.msg.x + m.msg.param2) * m.msg.y * 1e-6 for m in grants]
    reports = [m for m in rec.messages(link="plant", types="ODOMETRY", start_s=10, end_s=12)
               if m.msg.get_srcSystem() == live_run["sysid"]]
    steps = sorted(m.msg.time_usec for m in reports)
    assert len(steps) >= 90 and all(b - a == 20000 for a, b in zip(steps, steps[1:]))     # 50 Hz, every step
    # Each report is stamped with the end of the grant it belongs to, at or after its own step.
    for m in reports:
        assert m.sim_time_s >= m.msg.time_usec * 1e-6 - 1e-6
        assert min(abs(m.sim_time_s - end) for end in grant_ends) < 1e-6
    truth = list(rec.truth(start_s=10, end_s=12))
    assert len(truth) == 101 and truth[-1].t_s == pytest.approx(12.0)


def headless(tmp_path, offset, record):
    truth = os.path.join(tmp_path, f"truth-{offset}.csv")
    cmd = bridge_cmd(offset, os.path.join(tmp_path, f"rec-{offset}") if record else None, seed=7, duration=30,
                     extra=("--truth-log", truth))
    if not record:
        cmd[cmd.index("--param-dir") + 1] = os.path.join(tmp_path, f"params-{offset}")
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    with open(truth) as f:
        return f.read()


def test_recording_does_not_change_the_simulation(tmp_path):
    plain = headless(str(tmp_path), OFFSET_PLAIN, record=False)
    recorded = headless(str(tmp_path), OFFSET_RECORDED, record=True)
    assert len(plain.splitlines()) > 1400
    assert plain == recorded, "the same seed gave a different trajectory with recording on"


def test_kill_9_leaves_a_recoverable_mcap_and_whole_tlogs(tmp_path):
    d = str(tmp_path / "killed")
    offset, sysid = OFFSET_KILL, OFFSET_KILL + 1
    listener = UdpListener(15000 + offset)
    proc = subprocess.Popen(bridge_cmd(offset, d, speedup=4), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        # Counted from when the simulation streams (the first datagrams may be wall-clock heartbeats).
        wait_for(lambda: len(listener.datagrams) > 50, 30, "the vehicle's first 50 datagrams")
        time.sleep(4.5)                            # a few chunks (one a second) into the run
        on_disk = len(tlog_frames(os.path.join(d, f"vehicle{sysid}-gcs.tlog"), sysid, "out"))
        killed_at = time.monotonic()
        os.killpg(proc.pid, signal.SIGKILL)        # the world, its recorder and the autopilot at once
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        time.sleep(0.2)
        listener.stop()
    received = listener.frames()
    before = lambda s: [f for t, f in listener.datagrams if t < killed_at - s]

    tlog = os.path.join(d, f"vehicle{sysid}-gcs.tlog")
    out = tlog_frames(tlog, sysid, "out")
    assert out == received[:len(out)], "the tlog must hold whole packets, the same as were sent"
    assert len(out) >= on_disk, "the kill lost tlog packets that were already on disk"
    assert len(out) >= len(before(2.0)), "packets older than 2 s at the kill are missing from the tlog"
    log = mavutil.mavlink_connection(tlog, dialect="common")
    parsed = []
    while (msg := log.recv_match()) is not None:
        parsed.append(msg.get_type())
    assert "BAD_DATA" not in parsed and len(parsed) == len(out)

    mcap = os.path.join(d, "run.mcap")
    assert not open_recording(mcap).complete, "a killed recorder cannot have written the summary"
    done = subprocess.run([sys.executable, "-m", "records", "recover", mcap], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    recovered = os.path.join(d, "run.recovered.mcap")
    with open(recovered, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 2
    rec = open_recording(recovered)
    for link in ("gcs", "offboard", "plant"):
        path = os.path.join(d, f"vehicle{sysid}-{link}.tlog")
        for direction in ("in", "out"):
            kept = [m.raw for m in rec.messages(link=link, direction=direction)]
            logged = tlog_frames(path, sysid, direction)
            assert kept == logged[:len(kept)], f"{link}/{direction}: the recovered MCAP has a gap"
    kept_gcs = [m.raw for m in rec.messages(link="gcs", direction="out")]
    # A chunk closes every CHUNK_INTERVAL_S; what is older than that plus the recorder's latency is in one.
    assert len(kept_gcs) >= len(before(CHUNK_INTERVAL_S + 2.0)) > 100, \
        "messages older than the last complete chunk are missing"
    decoded = sum(summary.statistics.channel_message_counts.get(cid, 0) for cid, ch in summary.channels.items()
                  if ch.metadata.get("content") == "decoded" and ch.metadata["link"] == "gcs")
    assert decoded == len(kept_gcs)


def test_replay_sends_the_recording_onto_udp(live_run):
    d, sysid = live_run["dir"], live_run["sysid"]
    expected = [m.raw for m in open_recording(d).messages(link="gcs", direction="out")]
    listener = UdpListener(15075)
    try:
        done = subprocess.run([sys.executable, "-m", "gcs", "replay", d, "--speed", "max", "--vehicle", str(sysid),
                               "--to", "udp:127.0.0.1:15075"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        wait_for(lambda: len(listener.datagrams) >= len(expected), 5, "all replayed datagrams")
        assert listener.frames() == expected
        listener.datagrams.clear()
        window = [m.raw for m in open_recording(d).messages(link="gcs", direction="out", start_s=5, end_s=25)]
        started = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "gcs", "replay", d, "--speed", "10", "--start", "5",
                               "--end", "25", "--to", "udp:127.0.0.1:15075"], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        wait_for(lambda: len(listener.datagrams) >= len(window), 5, "the replayed window")
        assert listener.frames() == window
        # The pacing, as the replay reports it and as the listener saw it (its thread may wake late for the
        # first datagram on a busy machine, so its span is checked loosely).
        reported = re.search(r"replay: \d+ messages, ([\d.]+) s simulated, in ([\d.]+) s wall", done.stdout)
        assert reported, done.stdout
        simulated_s, wall_s = float(reported.group(1)), float(reported.group(2))
        assert 19.0 < simulated_s <= 20.0 and 1.9 < wall_s < 2.6, reported.group(0)
        span = listener.datagrams[-1][0] - listener.datagrams[0][0]
        assert 1.5 < span < 3.0, f"20 s of simulated time at 10x arrived over {span:.2f} s"
        assert time.monotonic() - started > 1.9
    finally:
        listener.stop()
    bad = subprocess.run([sys.executable, "-m", "gcs", "replay", os.path.join(d, "nothing.tlog")], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "error:" in bad.stderr
    empty = subprocess.run([sys.executable, "-m", "gcs", "replay", d, "--link", "offboard", "--direction", "in"],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert empty.returncode == 1 and "no messages" in empty.stderr


def test_mavproxy_watches_a_replayed_mission(tmp_path):
    """MAVProxy listening on a UDP port follows a replay of the golden mission as if it were live,
    and its own tlog holds the packets replayed, byte for byte and in order, at least 97 % of them
    (the last 20 s of the mission at 5x: MAVProxy drops packets beyond some hundreds a second)."""
    from tests import golden
    port = 15079
    state = str(tmp_path / "mavproxy")
    replayed = [m.raw for m in open_recording(golden.golden_tlog()).messages(direction="out", start_s=WATCH_FROM_S)]
    proxy = subprocess.Popen([sys.executable, os.path.join(os.path.dirname(sys.executable), "mavproxy.py"),
                              "--master", f"udpin:127.0.0.1:{port}", "--non-interactive", "--nowait",
                              "--state-basedir", state], cwd=str(tmp_path), stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proxy.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        wait_for(lambda: any("Connect udpin" in ln for ln in lines), 30, "MAVProxy listening")
        time.sleep(1.0)
        done = subprocess.run([sys.executable, "-m", "gcs", "replay", golden.golden_tlog(), "--speed", "5",
                               "--start", str(WATCH_FROM_S), "--to", f"udp:127.0.0.1:{port}", "--quiet"], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        wait_for(lambda: any("waypoint 9" in ln for ln in lines), 10, "MAVProxy seeing the last waypoint")
        # MAVProxy writes its tlog from a queue: give it time to write what it has received (the
        # comparison below still fails if it lost packets).
        try:
            wait_for(lambda: len(_vehicle_frames(os.path.join(state, "mav.tlog"))) >= len(replayed), 10,
                     "MAVProxy's tlog catching up")
        except AssertionError:
            pass
    finally:
        proxy.terminate()
        try:
            proxy.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proxy.kill()
        reader.join(timeout=5)
    text = "".join(lines)
    assert "online system 1" in text and "ARMED" in text and "waypoint 8" in text, text[-2000:]
    logged = _vehicle_frames(os.path.join(state, "mav.tlog"))
    # Byte for byte and in order, nothing that was not replayed; UDP on a loaded machine may drop a few.
    rest = iter(replayed)
    assert all(any(frame == sent for sent in rest) for frame in logged), \
        "MAVProxy's tlog holds a packet the replay did not send, or out of order"
    assert len(logged) >= 0.97 * len(replayed), f"MAVProxy logged {len(logged)} of {len(replayed)} replayed packets"


def _vehicle_frames(tlog):
    """The frames from system 1 in a tlog (what MAVProxy logged of the vehicle); [] before it exists."""
    if not os.path.exists(tlog):
        return []
    return [f for _, f in read_tlog(tlog) if header(f)[1] == 1]

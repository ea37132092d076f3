"""The records library on its own: framing, decoding, the tlog format read back by pymavlink, the tap
transport into a real recorder process over UDP, the reader API, and recovery of truncated MCAP files."""
import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from records import RecordingError, open_recording, recover
from records.codec import decode_fields, json_schema, to_json
from records.foxglove import enu_pose
from records.frames import FrameSplitter
from records.mcapfile import McapRunWriter
from records.tap import KIND_TRUTH, TRUTH, TapSender
from records.tlog import TlogWriter, read_tlog
from tests.conftest import ROOT

M = mavlink


def packer(sysid=1, signed=False):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 3
    return mav


def sample_messages():
    """Message types with arrays, strings, 64-bit fields, extensions and NaN."""
    return [
        M.MAVLink_heartbeat_message(10, 12, 157, 67371008, 4, 3),
        M.MAVLink_hil_actuator_controls_message(123456789, [0.25, -0.5] + [0.0] * 14, 128, 7),
        M.MAVLink_statustext_message(6, b"Mission finished", 0, 0),
        M.MAVLink_global_position_int_message(1234, 396766000, -1049619000, 1640000, -12, 10, -20, 30, 9000),
        M.MAVLink_mission_item_int_message(1, 1, 3, 3, 16, 0, 1, 0.0, 1.0, 0.0, math.nan, 396767000, -1049619000,
                                           0.0, 0),
        M.MAVLink_attitude_quaternion_message(500, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, [1.0, 0.0, 0.0, 0.0]),
        M.MAVLink_mission_current_message(3, 10, 3, 0),
    ]


def frames_of(messages, mav=None):
    mav = mav or packer()
    return [m.pack(mav) for m in messages]


# --- framing and decoding ---------------------------------------------------------------------------
def test_frame_splitter_reassembles_any_segmentation_and_skips_damage():
    good = frames_of(sample_messages()) + frames_of(sample_messages()[:2], packer(signed=True))
    good += [M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(packer(2), force_mavlink1=True)]
    broken = bytearray(good[3])
    broken[12] ^= 0xFF                       # payload byte: the checksum no longer holds
    stream = b"\x00noise\xfd\x01" + b"".join(good[:3]) + bytes(broken) + b"".join(good[3:])
    rng = random.Random(4)
    for trial in range(20):
        splitter, out, pos = FrameSplitter(), [], 0
        while pos < len(stream):
            step = rng.randint(1, 40)
            out += splitter.feed(stream[pos:pos + step])
            pos += step
        assert out == good, f"trial {trial}: frames lost, merged or damaged frames let through"
        assert splitter.skipped_bytes >= len(b"\x00noise\xfd\x01"), "noise was not skipped"
    assert good[-1][0] == 0xFE and good[-2][2] & 0x01, "the sample must hold MAVLink 1 and signed frames"


def _same(a, b):
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def test_decoded_fields_match_pymavlink_and_json_fits_its_schema():
    parser = M.MAVLink(None)
    for frame in frames_of(sample_messages()):
        name, fields = decode_fields(frame)
        reference = parser.decode(bytearray(frame)).to_dict()
        assert name == reference.pop("mavpackettype")
        assert fields.pop("_sysid") == 1 and fields.pop("_compid") == 1 and "_seq" in fields
        fields.pop("_seq")
        assert fields.keys() == reference.keys(), name
        for key in fields:
            assert _same(fields[key], reference[key]), f"{name}.{key}: {fields[key]!r} != {reference[key]!r}"
        instance = json.loads(to_json(decode_fields(frame)[1]))
        schema = json.loads(json_schema(name))
        assert schema["title"] == f"mavlink.common.{name}"
        for key, value in instance.items():
            prop = schema["properties"][key]
            kinds = prop["type"] if isinstance(prop["type"], list) else [prop["type"]]
            assert _json_kind(value) in kinds or (_json_kind(value) == "integer" and "number" in kinds), \
                f"{name}.{key}={value!r} does not fit {prop}"
    nan_item = json.loads(to_json(decode_fields(frames_of(sample_messages())[4])[1]))
    assert nan_item["param4"] is None, "NaN must be written as null (JSON has no NaN)"


def _json_kind(value):
    return {bool: "boolean", int: "integer", float: "number", str: "string", list: "array",
            type(None): "null"}[type(value)]


# --- tlog ---------------------------------------------------------------------------------------------
def test_tlog_is_read_by_pymavlink_with_our_timestamps_and_survives_a_torn_end(tmp_path):
    path = str(tmp_path / "vehicle1-gcs.tlog")
    frames = frames_of(sample_messages() * 3)
    start_us = 1_797_000_000_000_000
    writer = TlogWriter(path)
    for i, frame in enumerate(frames):
        writer.write(start_us + i * 100_000, frame)
    writer.close()
    with open(path, "ab") as f:                   # a writer killed in the middle of a packet
        f.write((start_us + 10**7).to_bytes(8, "big") + frames[0][:7])
    assert [f for _, f in read_tlog(path)] == frames
    log = mavutil.mavlink_connection(path, dialect="common")
    got = []
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        if msg.get_type() != "BAD_DATA":
            got.append(msg)
    assert [m.get_msgbuf() for m in got] == frames
    assert [round(m._timestamp * 1e6) for m in got] == [start_us + i * 100_000 for i in range(len(frames))]


# --- tap transport into a real recorder process -------------------------------------------------------
def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def tapped_recording(tmp_path_factory):
    """A recording made by `python -m records record` from a TapSender's datagrams."""
    directory = str(tmp_path_factory.mktemp("tapped"))
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "records", "record", "--dir", directory,
                             "--listen", f"127.0.0.1:{port}", "--home", "39.6766,-104.9619,1640"], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    assert "recording" in proc.stdout.readline(), "the recorder did not start"
    sim = [0.0]
    tap = TapSender(("127.0.0.1", port), 7, lambda: sim[0])
    mav_out, mav_in = packer(7), packer(255)
    sent = {"gcs_out": [], "gcs_in": [], "tcp_in": b""}
    for step in range(300):
        sim[0] = step * 0.1
        frame = M.MAVLink_global_position_int_message(step, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav_out)
        tap("gcs", "out", frame)
        tap("gcs", "out", frame)                   # the same broadcast to a second peer
        sent["gcs_out"].append(frame)
        if step % 10 == 0:
            hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav_in)
            tap("gcs", "in", hb)
            sent["gcs_in"].append(hb)
            stream = hb + M.MAVLink_statustext_message(6, b"x" * 40, 0, 0).pack(mav_in)
            sent["tcp_in"] += stream
            tap("tcp", "in", stream[:13])          # TCP segments cut through frames
            tap("tcp", "in", stream[13:])
        tap.add(KIND_TRUTH, 7, 0, "truth", TRUTH.pack(step * 0.1, 2.0, 1.0, 0.5, 0, 0, 1, 0, 0, 0, 0.9))
    tap.close()
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 0
    return directory, sent, tap


def test_tap_records_every_packet_once_per_link(tapped_recording):
    directory, sent, tap = tapped_recording
    assert tap.dropped == 0
    manifest = json.load(open(os.path.join(directory, "run.json")))
    assert manifest["complete"] and manifest["lost_tap_datagrams"] == 0
    gcs = list(open_recording(os.path.join(directory, "vehicle7-gcs.tlog")).messages())
    assert [m.raw for m in gcs if m.direction == "out"] == sent["gcs_out"], \
        "a broadcast to two peers must be recorded once per link, in order"
    assert [m.raw for m in gcs if m.direction == "in"] == sent["gcs_in"]
    tcp = [m.raw for m in open_recording(os.path.join(directory, "vehicle7-tcp.tlog")).messages()]
    assert b"".join(tcp) == sent["tcp_in"], "frames cut across TCP segments must be reassembled whole"
    rec = open_recording(directory)
    assert rec.complete
    assert [m.raw for m in rec.messages(link="gcs", direction="out")] == sent["gcs_out"]
    truth = list(rec.truth())
    assert len(truth) == 300 and truth[10].north_m == pytest.approx(1.0) and truth[10].t_s == pytest.approx(1.0)


def test_mcap_holds_raw_decoded_and_foxglove_truth_channels(tapped_recording):
    directory = tapped_recording[0]
    with open(os.path.join(directory, "run.mcap"), "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, "a clean stop must write the index"
        topics = {ch.topic: (ch, summary.schemas.get(ch.schema_id)) for ch in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        by_topic = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
        assert by_topic["/vehicle7/gcs/out"] == by_topic["/vehicle7/gcs/out/GLOBAL_POSITION_INT"] == 300
        ch, schema = topics["/vehicle7/gcs/out/GLOBAL_POSITION_INT"]
        assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
        assert topics["/vehicle7/truth/location"][1].name == "foxglove.LocationFix"
        assert topics["/vehicle7/truth/pose"][1].name == "foxglove.PoseInFrame"
        fixes = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/vehicle7/truth/location"])]
        assert len(fixes) == 300
        north_1m, east_2m = 1.0 / 111_030, 2.0 / (111_320 * math.cos(math.radians(39.6766)))
        assert fixes[10]["latitude"] == pytest.approx(39.6766 + north_1m, abs=2e-7)
        assert fixes[10]["longitude"] == pytest.approx(-104.9619 + east_2m, abs=2e-7)
        assert fixes[10]["altitude"] == pytest.approx(1639.0, abs=0.01)       # 1 m down from home
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert int(meta["coopsitl.run"]["sim_epoch_ns"]) % 1_000_000_000 == 0


def test_reader_selects_by_vehicle_link_direction_type_and_time(tapped_recording):
    directory = tapped_recording[0]
    for rec in (open_recording(directory), open_recording(os.path.join(directory, "vehicle7-gcs.tlog"))):
        everything = list(rec.messages(link="gcs"))
        assert len(everything) == 330
        beats = list(rec.messages(vehicle=7, link="gcs", direction="in", types={"HEARTBEAT"}))
        assert len(beats) == 30 and all(m.msg.get_type() == "HEARTBEAT" for m in beats)
        window = list(rec.messages(link="gcs", types="GLOBAL_POSITION_INT", start_s=10.0, end_s=19.95))
        assert [m.msg.time_boot_ms for m in window] == list(range(100, 200))
        assert not list(rec.messages(vehicle=8))
        with pytest.raises(RecordingError):
            list(rec.messages(types={"NO_SUCH_MESSAGE"}))


def niceness_of(pid):
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[16])


def may_raise_priority_to(niceness):
    """Whether this process could set a niceness below its own (root, or RLIMIT_NICE allowing it)."""
    import resource
    return os.geteuid() == 0 or niceness >= 20 - resource.getrlimit(resource.RLIMIT_NICE)[0]


def test_the_recorder_beside_a_world_yields_the_cpu_and_takes_it_back_to_finish(tmp_path):
    """Beside a world (--fd) the recorder runs at niceness 19. Once stopped it returns to its own
    niceness (given the privilege), so that its backlog and the finalising do not starve behind busy
    processes (a planner once read a run.mcap the recorder was still writing, minutes late)."""
    own = os.getpriority(os.PRIO_PROCESS, 0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    proc = subprocess.Popen([sys.executable, "-m", "records", "record", "--dir", str(tmp_path), "--fd",
                             str(sock.fileno())], pass_fds=[sock.fileno()], cwd=ROOT)
    tap = TapSender(sock.getsockname(), 7, lambda: 0.0)
    sock.close()
    frame = frames_of([sample_messages()[0]])[0]

    def keep_sending(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end and proc.poll() is None:
            tap("gcs", "out", bytes(bytearray(frame)))
            tap.flush()
            time.sleep(0.01)
    try:
        keep_sending(1.0)
        assert niceness_of(proc.pid) == 19, "beside a world the recorder must take only the CPU left over"
        proc.send_signal(signal.SIGTERM)
        keep_sending(0.3)                   # it drains what is still arriving (up to 5 s) before it exits
        assert proc.poll() is None, "the recorder stopped while datagrams were still arriving"
        expected = own if may_raise_priority_to(own) else 19
        assert niceness_of(proc.pid) == expected, "stopping, the recorder did not take its priority back"
    finally:
        tap.close()
        assert proc.wait(timeout=20) == 0
    assert json.load(open(os.path.join(tmp_path, "run.json")))["complete"]


def test_tap_never_blocks_and_counts_drops_without_a_recorder():
    port = free_udp_port()                         # nobody listens there
    tap = TapSender(("127.0.0.1", port), 1, lambda: 0.0)
    frame = frames_of([sample_messages()[0]])[0]
    took = []
    for i in range(3000):
        started = time.perf_counter()
        tap("gcs", "out", bytes(bytearray(frame)))        # a new packet each time
        took.append(time.perf_counter() - started)
        if i % 50 == 0:
            tap.flush()
            time.sleep(0.001)                      # let the ICMP port-unreachable come back
    tap.close()
    assert tap.dropped > 0, "packets sent to a recorder that is gone must be counted as dropped"
    took.sort()
    # A blocked send would show as a long call; a busy machine may preempt a few calls for tens of ms.
    assert took[-1] < 0.5 and took[len(took) * 99 // 100] < 0.001, \
        f"tap calls: 99th percentile {took[len(took) * 99 // 100] * 1e6:.0f} us, worst {took[-1] * 1e3:.1f} ms"


# --- recovery -----------------------------------------------------------------------------------------
def write_chunked_mcap(path, count=3000):
    writer = McapRunWriter(path, {"sim_epoch_ns": 0}, chunk_bytes=16_000, chunk_interval_s=1e9)
    mav = packer()
    for i in range(count):
        frame = M.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav)
        writer.add_frames(1, "gcs", "out", i * 1_000_000, i, [frame])
    writer.close()


def test_a_chunk_never_splits_a_frame_from_its_decoded_copy(tmp_path):
    """Cut after any complete chunk, at any chunk size: the recovered file has as many decoded
    messages as raw frames (a chunk closed between the two would leave a frame without its copy)."""
    for chunk_bytes in range(900, 1300, 23):              # boundaries fall on raw and on decoded records
        path = str(tmp_path / f"c{chunk_bytes}.mcap")
        writer = McapRunWriter(path, {"sim_epoch_ns": 0}, chunk_bytes=chunk_bytes, chunk_interval_s=1e9)
        mav = packer()
        for i in range(200):
            frame = M.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(mav)
            writer.add_frames(1, "gcs", "out", i * 1_000_000, i, [frame])
        writer.close()
        with open(path, "rb") as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        data = open(path, "rb").read()
        for chunk in chunks[1:4]:
            broken = str(tmp_path / "cut.mcap")
            with open(broken, "wb") as f:
                f.write(data[:chunk.chunk_start_offset + chunk.chunk_length])
            with open(recover(broken).output, "rb") as f:
                summary = make_reader(f).get_summary()
            counts = {"raw": 0, "decoded": 0}
            for cid, channel in summary.channels.items():
                counts[channel.metadata["content"]] += summary.statistics.channel_message_counts.get(cid, 0)
            assert counts["raw"] == counts["decoded"] > 0, f"chunk_bytes {chunk_bytes}: {counts}"


def test_recovery_keeps_every_message_up_to_the_last_complete_chunk(tmp_path):
    intact = str(tmp_path / "intact.mcap")
    write_chunked_mcap(intact)
    with open(intact, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 10
    data = open(intact, "rb").read()
    cuts = [chunks[2].chunk_start_offset + chunks[2].chunk_length,        # right after a chunk
            chunks[5].chunk_start_offset + 40,                          # inside a chunk
            chunks[-1].chunk_start_offset + chunks[-1].chunk_length - 1,
            len(data) - 30]                                             # inside the summary
    for cut in cuts:
        broken = str(tmp_path / f"cut{cut}.mcap")
        with open(broken, "wb") as f:
            f.write(data[:cut])
        whole = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
        expected = 2 * (max(c.message_end_time for c in whole) // 1_000_000 + 1)   # raw + decoded
        assert not open_recording(broken).complete
        salvaged = [m.msg.time_boot_ms for m in open_recording(broken).messages()]
        assert salvaged == list(range(expected // 2)), f"cut at {cut}: the truncated file reads as a prefix"
        report = recover(broken)
        with open(report.output, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.chunk_indexes, "the recovered file must be indexed"
            assert summary.statistics.message_count == expected == report.messages, f"cut at {cut}"
        assert [m.msg.time_boot_ms for m in open_recording(report.output).messages()] == list(range(expected // 2))


def test_recover_cli(tmp_path):
    path = str(tmp_path / "run.mcap")
    write_chunked_mcap(path, 500)
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(size // 2)
    done = subprocess.run([sys.executable, "-m", "records", "recover", "--in-place", path], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "cut short" in done.stdout and os.path.exists(path + ".truncated")
    assert open_recording(path).complete
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_bytes(b"hello")
    done = subprocess.run([sys.executable, "-m", "records", "recover", str(not_mcap)], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 1 and "not an MCAP file" in done.stderr


def test_truth_pose_is_enu_for_foxglove():
    level_north = enu_pose(1.0, 2.0, -3.0, (1.0, 0.0, 0.0, 0.0))
    assert level_north["position"] == {"x": 2.0, "y": 1.0, "z": 3.0}
    o = level_north["orientation"]        # nose north = +90 deg about ENU up
    assert (o["w"], o["x"], o["y"], o["z"]) == pytest.approx((math.sqrt(0.5), 0, 0, math.sqrt(0.5)), abs=1e-6)
    half = math.radians(90) / 2           # NED yaw 90 deg: nose east = ENU identity
    o = enu_pose(0, 0, 0, (math.cos(half), 0.0, 0.0, math.sin(half)))["orientation"]
    assert (o["w"], o["x"], o["y"], o["z"]) == pytest.approx((1, 0, 0, 0), abs=1e-6)

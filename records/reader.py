"""Read a recording back: `open_recording(path)` for a run directory, a run.mcap (complete or cut
short by a crash) or a .tlog, then iterate its MAVLink messages by vehicle, link, direction, type and
simulated-time range, and (MCAP) the ground truth.

    rec = open_recording("runs/20261213-120000")
    for m in rec.messages(link="gcs", direction="out", types={"HEARTBEAT"}, start_s=10, end_s=20):
        print(m.sim_time_s, m.vehicle, m.msg.custom_mode)
"""
import json
import os
import re
from collections import Counter
from dataclasses import dataclass

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC
from pymavlink.dialects.v20 import development as mavlink   # common, and PX4's standard-mode messages

from .frames import MESSAGE_IDS, MESSAGE_NAMES, frame_length, header
from .mcapfile import RUN_METADATA
from .recorder import MANIFEST, MCAP_NAME
from .tlog import read_tlog

TLOG_NAME = re.compile(r"vehicle(\d+)-(\w+)\.tlog$")


class RecordingError(Exception):
    pass


class RecordedMessage:
    """One MAVLink frame of a recording. `msg` is pymavlink's message, decoded on first use."""
    __slots__ = ("time_us", "sim_time_s", "wall_time_s", "vehicle", "link", "direction", "raw", "_msg")
    _parser = None

    def __init__(self, time_us, sim_time_s, wall_time_s, vehicle, link, direction, raw):
        self.time_us = time_us               # the file's timestamp: epoch + simulated time [us]
        self.sim_time_s = sim_time_s
        self.wall_time_s = wall_time_s       # None where the file has none (tlog)
        self.vehicle = vehicle               # the vehicle's sysid (None: unknown, a foreign tlog)
        self.link = link
        self.direction = direction           # "out": sent by the vehicle; "in": sent to it
        self.raw = raw
        self._msg = None

    @property
    def msgid(self):
        return header(self.raw)[3]

    @property
    def type(self):
        return MESSAGE_NAMES.get(self.msgid, f"UNKNOWN_{self.msgid}")

    @property
    def msg(self):
        if self._msg is None:
            if RecordedMessage._parser is None:
                RecordedMessage._parser = mavlink.MAVLink(None)
                RecordedMessage._parser.robust_parsing = True
            self._msg = RecordedMessage._parser.decode(bytearray(self.raw))
            self._msg._timestamp = self.time_us * 1e-6
        return self._msg

    def __repr__(self):
        return (f"RecordedMessage(t={self.sim_time_s:.3f}s vehicle={self.vehicle} {self.link}/{self.direction} "
                f"{self.type})")


@dataclass
class TruthSample:
    t_s: float
    vehicle: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    qw: float
    qx: float
    qy: float
    qz: float
    yaw_deg: float
    battery_remaining: float


def _type_ids(types):
    if types is None:
        return None
    names = {types} if isinstance(types, str) else set(types)
    unknown = [t for t in names if t not in MESSAGE_IDS]
    if unknown:
        raise RecordingError(f"unknown MAVLink message type(s): {', '.join(sorted(unknown))}")
    return {MESSAGE_IDS[t] for t in names}


def _wanted(m, vehicle, link, direction, ids, start_s, end_s):
    return ((vehicle is None or m.vehicle == vehicle) and (link is None or m.link == link)
            and (direction is None or m.direction == direction) and (ids is None or m.msgid in ids)
            and (start_s is None or m.sim_time_s >= start_s) and (end_s is None or m.sim_time_s <= end_s))


class Recording:
    path = ""
    complete = True

    def messages(self, vehicle=None, link=None, direction=None, types=None, start_s=None, end_s=None):
        raise NotImplementedError

    def truth(self, vehicle=None, start_s=None, end_s=None):
        return iter(())

    def describe(self):
        counts = Counter((m.vehicle, m.link, m.direction) for m in self.messages())
        times = [m.sim_time_s for m in self.messages()]
        lines = [f"{self.path}: {'complete' if self.complete else 'TRUNCATED (python -m records recover)'}, "
                 f"{sum(counts.values())} MAVLink messages"
                 + (f", simulated {min(times):.2f} .. {max(times):.2f} s" if times else "")]
        for (vehicle, link, direction), n in sorted(counts.items(), key=lambda kv: str(kv[0])):
            lines.append(f"  vehicle {vehicle} {link}/{direction}: {n}")
        truth = sum(1 for _ in self.truth())
        if truth:
            lines.append(f"  ground truth: {truth} samples")
        return "\n".join(lines)


class TlogRecording(Recording):
    """A .tlog: the vehicle and link come from the name (vehicle<N>-<link>.tlog), the simulated-time
    epoch from run.json beside it; without them times count from the first packet."""

    def __init__(self, path):
        self.path = path
        named = TLOG_NAME.search(os.path.basename(path))
        self.vehicle, self.link = (int(named.group(1)), named.group(2)) if named else (None, None)
        self.epoch_us = None
        manifest = os.path.join(os.path.dirname(os.path.abspath(path)), MANIFEST)
        if os.path.exists(manifest):
            with open(manifest) as f:
                self.epoch_us = json.load(f).get("sim_epoch_us")

    def messages(self, vehicle=None, link=None, direction=None, types=None, start_s=None, end_s=None):
        ids = _type_ids(types)
        epoch = self.epoch_us
        try:
            for time_us, frame in read_tlog(self.path):
                if epoch is None:
                    epoch = time_us
                own = self.vehicle is not None and header(frame)[1] == self.vehicle
                m = RecordedMessage(time_us, (time_us - epoch) * 1e-6, None, self.vehicle, self.link,
                                    ("out" if own else "in") if self.vehicle is not None else None, frame)
                if _wanted(m, vehicle, link, direction, ids, start_s, end_s):
                    yield m
        except ValueError as exc:
            raise RecordingError(str(exc)) from None


class McapRecording(Recording):
    """A run.mcap. Raw-frame channels are the source of truth; decoded JSON channels are for viewers.
    A file without a summary (a killed recorder) is read up to its last complete chunk."""

    def __init__(self, path):
        self.path = path
        self.metadata = {}
        self.channels = {}             # id -> Channel
        self.complete = is_finalised(path)
        if self.complete:
            with open(path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                if summary is None:
                    self.complete = False
                else:
                    self.channels = dict(summary.channels)
                    for meta in reader.iter_metadata():
                        if meta.name == RUN_METADATA:
                            self.metadata = _parse_metadata(meta.metadata)
        if not self.complete:
            self._scan_truncated()
        self.epoch_ns = int(self.metadata.get("sim_epoch_ns", 0))

    def _scan_truncated(self):
        self._salvaged = []
        for record in _records_until_damage(self.path):
            kind = type(record).__name__
            if kind == "Channel":
                self.channels[record.id] = record
            elif kind == "Message":
                self._salvaged.append(record)
            elif kind == "Metadata" and record.name == RUN_METADATA:
                self.metadata = _parse_metadata(record.metadata)

    def _iter_raw(self, channel_ids, start_ns, end_ns):
        if self.complete:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                topics = [self.channels[i].topic for i in channel_ids]
                rows = [(m.log_time, m.publish_time, m.channel_id, m.data) for _, _, m in
                        reader.iter_messages(topics=topics, log_time_order=False)
                        if (start_ns is None or m.log_time >= start_ns) and (end_ns is None or m.log_time < end_ns)]
        else:
            rows = [(m.log_time, m.publish_time, m.channel_id, m.data) for m in self._salvaged
                    if m.channel_id in channel_ids and (start_ns is None or m.log_time >= start_ns)
                    and (end_ns is None or m.log_time < end_ns)]
        rows.sort(key=lambda r: r[0])          # stable: arrival order among equal times
        return rows

    def raw_channels(self):
        return {cid: ch for cid, ch in self.channels.items() if ch.metadata.get("content") == "raw"}

    def messages(self, vehicle=None, link=None, direction=None, types=None, start_s=None, end_s=None):
        ids = _type_ids(types)
        chosen = {cid: ch for cid, ch in self.raw_channels().items()
                  if (vehicle is None or int(ch.metadata["vehicle"]) == vehicle)
                  and (link is None or ch.metadata["link"] == link)
                  and (direction is None or ch.metadata["direction"] == direction)}
        if not chosen:
            return
        start_ns = None if start_s is None else self.epoch_ns + int(start_s * 1e9)
        end_ns = None if end_s is None else self.epoch_ns + int(end_s * 1e9) + 1
        for log_ns, wall_ns, cid, data in self._iter_raw(set(chosen), start_ns, end_ns):
            meta = chosen[cid].metadata
            for frame in split_frames(data):
                m = RecordedMessage(log_ns // 1000, (log_ns - self.epoch_ns) * 1e-9, wall_ns * 1e-9,
                                    int(meta["vehicle"]), meta["link"], meta["direction"], frame)
                if ids is None or m.msgid in ids:
                    yield m

    def truth(self, vehicle=None, start_s=None, end_s=None):
        chosen = {cid for cid, ch in self.channels.items() if ch.topic.endswith("/truth/state")
                  and (vehicle is None or int(ch.metadata["vehicle"]) == vehicle)}
        if not chosen:
            return
        start_ns = None if start_s is None else self.epoch_ns + int(start_s * 1e9)
        end_ns = None if end_s is None else self.epoch_ns + int(end_s * 1e9) + 1
        for _, _, cid, data in self._iter_raw(chosen, start_ns, end_ns):
            s = json.loads(data)
            yield TruthSample(s["t_s"], int(self.channels[cid].metadata["vehicle"]), s["north_m"], s["east_m"],
                              s["down_m"], s["vn_m_s"], s["ve_m_s"], s["vd_m_s"], s["qw"], s["qx"], s["qy"],
                              s["qz"], s["yaw_deg"], s["battery_remaining"])


def split_frames(data):
    """The whole frames a raw-channel message holds (the recorder wrote only whole frames)."""
    frames, pos = [], 0
    while pos < len(data):
        length = frame_length(data, pos)
        if length is None or pos + length > len(data):
            raise RecordingError("a raw MAVLink message ends inside a frame")
        frames.append(data[pos:pos + length])
        pos += length
    return frames


def _parse_metadata(meta):
    out = {}
    for key, value in meta.items():
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def is_finalised(path):
    """Whether an MCAP file ends with its footer magic (a clean stop), not cut short."""
    size = os.path.getsize(path)
    if size < 2 * len(MCAP0_MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(size - len(MCAP0_MAGIC))
        return f.read() == MCAP0_MAGIC


def _records_until_damage(path):
    """Every record of an MCAP file in order, stopping quietly where the file is cut or damaged.
    Records inside a chunk come only once the whole chunk has been read and its CRC checked."""
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30)
        try:
            yield from reader.records
        except Exception:      # EndOfFile, a short struct, a bad CRC or zstd frame: the readable part ends here
            return


def open_recording(path) -> Recording:
    """A run directory (its run.mcap), a .mcap or a .tlog."""
    if os.path.isdir(path):
        path = os.path.join(path, MCAP_NAME)
    if not os.path.exists(path):
        raise RecordingError(f"{path}: no such recording")
    with open(path, "rb") as f:
        magic = f.read(8)
    if path.endswith(".tlog"):
        return TlogRecording(path)
    if magic[:5] == b"\x89MCAP":
        try:
            return McapRecording(path)
        except McapError as exc:
            raise RecordingError(f"{path}: {exc}") from None
    raise RecordingError(f"{path}: neither an MCAP file nor a .tlog")

"""The run's MCAP file: chunked, zstd, written with the mcap library.

Channels (vehicle = its MAVLink sysid, direction = the vehicle's: "out" is what its autopilot sent):
  /vehicle<N>/<link>/<direction>            raw frames, message encoding "mavlink", no schema: each
                                            message holds the whole frames of one datagram or TCP read
  /vehicle<N>/<link>/<direction>/<MESSAGE>  the same frames decoded, JSON, a JSON Schema per type
  /vehicle<N>/truth/location                foxglove.LocationFix of the ground truth
  /vehicle<N>/truth/pose                    foxglove.PoseInFrame in the ENU frame at home
  /vehicle<N>/truth/state                   NED position, velocity, attitude, battery
log_time is the run's epoch (wall clock at the start) plus simulated time, publish_time the wall
clock; the epoch is in the "coopsitl.run" metadata record as sim_epoch_ns.

Crash safety: a chunk is closed when it holds CHUNK_BYTES or every CHUNK_INTERVAL_S of wall time,
and handed to the OS at once, so a SIGKILL loses at most the chunk in progress; records.recover
rewrites such a file with an index. Chunks close only between whole batches (a read's raw frames
with their decoded copies, a truth sample's three views), never inside one: a recovered file holds
a frame's decoded copy exactly when it holds the frame.
"""
import json
import time

from mcap.writer import CompressionType, Writer

from . import foxglove
from .codec import decode_fields, json_schema, to_json

CHUNK_BYTES = 512 * 1024
CHUNK_INTERVAL_S = 1.0
RAW_ENCODING = "mavlink"
RUN_METADATA = "coopsitl.run"
LIBRARY = "coopsitl records"
TRUTH_DIGITS = {"qw": 6, "qx": 6, "qy": 6, "qz": 6, "battery_remaining": 6}     # others: 4 (0.1 mm)


class McapRunWriter:
    def __init__(self, path, metadata, frame=None, chunk_bytes=CHUNK_BYTES, chunk_interval_s=CHUNK_INTERVAL_S):
        self.path = path
        self.frame = frame                  # geodesy.LocalFrame at home, for LocationFix (None: skip)
        self.file = open(path, "wb")
        # The library would close a chunk inside a batch once it grows past its chunk_size: it gets
        # one it never reaches, and _batch_done closes chunks between batches instead.
        self.writer = Writer(self.file, chunk_size=1 << 62, compression=CompressionType.ZSTD)
        self.chunk_bytes = chunk_bytes
        self.bytes_in_chunk = 0
        self.writer.start(profile="", library=LIBRARY)
        self.writer.add_metadata(RUN_METADATA, {k: v if isinstance(v, str) else json.dumps(v)
                                                for k, v in metadata.items()})
        self.file.flush()
        self.chunk_interval_s = chunk_interval_s
        self.last_chunk_wall = time.monotonic()
        self.raw_channels = {}
        self.decoded_channels = {}
        self.truth_channels = {}
        self.schemas = {}
        self.messages = 0
        self.decoded = 0

    # --- channels --------------------------------------------------------------------------------
    def _schema(self, name, encoding, data):
        sid = self.schemas.get(name)
        if sid is None:
            sid = self.schemas[name] = self.writer.register_schema(name, encoding, data)
        return sid

    def _raw_channel(self, key):
        sysid, link, direction = key
        ch = self.raw_channels[key] = self.writer.register_channel(
            f"/vehicle{sysid}/{link}/{direction}", RAW_ENCODING, 0,
            {"vehicle": str(sysid), "link": link, "direction": direction, "content": "raw"})
        return ch

    def _decoded_channel(self, key):
        sysid, link, direction, name = key
        sid = self._schema(f"mavlink.common.{name}", "jsonschema", json_schema(name))
        ch = self.decoded_channels[key] = self.writer.register_channel(
            f"/vehicle{sysid}/{link}/{direction}/{name}", "json", sid,
            {"vehicle": str(sysid), "link": link, "direction": direction, "content": "decoded", "message": name})
        return ch

    def _truth_channel(self, sysid, what, schema):
        key = (sysid, what)
        ch = self.truth_channels.get(key)
        if ch is None:
            sid = self._schema(schema[0], "jsonschema", foxglove.schema_bytes(schema))
            ch = self.truth_channels[key] = self.writer.register_channel(
                f"/vehicle{sysid}/truth/{what}", "json", sid,
                {"vehicle": str(sysid), "content": "truth"})
        return ch

    # --- messages --------------------------------------------------------------------------------
    def add_frames(self, sysid, link, direction, log_ns, wall_ns, frames):
        """Whole frames of one datagram or TCP read: one raw message holding them all (they share a
        timestamp; one per frame would cost a third more CPU), and one decoded message per frame."""
        key = (sysid, link, direction)
        add = self.writer.add_message
        raw = frames[0] if len(frames) == 1 else b"".join(frames)
        add(self.raw_channels.get(key) or self._raw_channel(key), log_ns, raw, wall_ns)
        size = len(raw)
        self.messages += len(frames)
        for frame in frames:
            decoded = decode_fields(frame)
            if decoded is None:
                continue
            name, fields = decoded
            dkey = (sysid, link, direction, name)
            text = to_json(fields)
            add(self.decoded_channels.get(dkey) or self._decoded_channel(dkey), log_ns, text, wall_ns)
            size += len(text)
            self.decoded += 1
        self._batch_done(size)

    def add_truth(self, sysid, log_ns, wall_ns, sim_s, t):
        """t: dict with records.tap.TRUTH_FIELDS. Written to 0.1 mm, 1e-6 in the quaternion: 17 digits
        of a double would triple the size and say nothing a plot could show."""
        t = {k: round(v, TRUTH_DIGITS.get(k, 4)) for k, v in t.items()}
        q = (t["qw"], t["qx"], t["qy"], t["qz"])
        state = dict(t, t_s=round(sim_s, 6), yaw_deg=round(foxglove.yaw_deg(*q), 4))
        stamp = foxglove.stamp(log_ns)
        views = [("state", foxglove.TRUTH_STATE, state),
                 ("pose", foxglove.POSE_IN_FRAME, {"timestamp": stamp, "frame_id": foxglove.ENU_FRAME,
                  "pose": foxglove.enu_pose(t["north_m"], t["east_m"], t["down_m"], q)})]
        if self.frame is not None:
            lat, lon, alt = self.frame.to_geodetic(t["north_m"], t["east_m"], t["down_m"])
            views.append(("location", foxglove.LOCATION_FIX, {
                "timestamp": stamp, "frame_id": f"vehicle{sysid}", "latitude": round(lat, 9),
                "longitude": round(lon, 9), "altitude": round(alt, 4), "position_covariance": [0.0] * 9,
                "position_covariance_type": 0}))
        size = 0
        for what, schema, record in views:
            text = to_json(record)
            self.writer.add_message(self._truth_channel(sysid, what, schema), log_ns, text, wall_ns)
            size += len(text)
        self._batch_done(size)

    def _batch_done(self, size):
        """A whole batch is in: close the chunk if it has reached chunk_bytes (uncompressed payload)."""
        self.bytes_in_chunk += size
        if self.bytes_in_chunk >= self.chunk_bytes:
            self._close_chunk()

    def tick(self):
        """Close the chunk in progress once it is CHUNK_INTERVAL_S old, and hand the file to the OS."""
        now = time.monotonic()
        if now - self.last_chunk_wall >= self.chunk_interval_s:
            self.last_chunk_wall = now
            self._close_chunk()
        self.file.flush()

    def _close_chunk(self):
        self.bytes_in_chunk = 0
        if hasattr(self.writer, "flush"):           # newer mcap: public API
            self.writer.flush()
        else:
            self.writer._Writer__finalize_chunk()
            self.file.flush()

    def close(self):
        """Finalise: the last chunk, the summary (schemas, channels, statistics, chunk index), footer."""
        self.writer.finish()
        self.file.close()

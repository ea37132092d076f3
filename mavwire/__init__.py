"""Fast MAVLink 2 framing for the plant link, built on pymavlink's generated message definitions.

The plant link carries ~4 messages per control cycle at 50-400 Hz in each direction; pymavlink's
byte-at-a-time parser and its message objects cost 15-25 us a message there, which is most of the
simulation's budget. This module frames and checks the same bytes (header, CRC-16/MCRF4XX with the
message's CRC_EXTRA, truncated MAVLink 2 payloads) with one struct call per message. It reads and
writes only the message types it is given; anything else on the link is skipped whole, and damaged
frames are counted and skipped. Frames are byte-identical to pymavlink's (tests check it).
"""
import struct

import fastcrc
from pymavlink.dialects.v20 import common as mavlink

_crc16 = fastcrc.crc16.mcrf4xx
STX_V2 = 0xFD
STX_V1 = 0xFE
HEADER = struct.Struct("<BBBBBBBHB")      # stx len incompat compat seq sysid compid msgid(lo16) msgid(hi8)
SIGNED = 0x01
_CRC = struct.Struct("<H")


class _Spec:
    """Per-message layout: the struct of its wire order, CRC_EXTRA, and two small functions made once
    from the definition (as namedtuple makes its class): wire tuple -> record, field values -> wire tuple."""

    def __init__(self, cls):
        self.cls = cls
        self.msg_id = cls.id
        self.name = cls.msgname
        self.crc_extra = bytes([cls.crc_extra])
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        # Where each declared field sits in the flat wire-order tuple.
        slots = {}
        i = 0
        for name, length in zip(cls.ordered_fieldnames, cls.array_lengths):
            slots[name] = f"list(w[{i}:{i + length}])" if length else f"w[{i}]"
            i += length or 1
        self.record = _record_class(cls, [slots[name] for name in cls.fieldnames])
        wire = [f"*v[{cls.fieldnames.index(name)}]" if length else f"v[{cls.fieldnames.index(name)}]"
                for name, length in zip(cls.ordered_fieldnames, cls.array_lengths)]
        self.to_wire = eval(f"lambda v: ({', '.join(wire)},)")      # noqa: S307 (our own field names)


def _record_class(cls, sources):
    fields = tuple(cls.fieldnames)
    namespace = {}
    body = "".join(f"    self.{name} = {source}\n" for name, source in zip(fields, sources))
    exec(f"def __init__(self, w):\n{body}", namespace)      # noqa: S102 (our own field names)

    class Record:
        __slots__ = fields + ("_source",)
        __init__ = namespace["__init__"]
        _msgname = cls.msgname
        _msgid = cls.id

        def get_srcSystem(self):
            return self._source[0]

        def get_srcComponent(self):
            return self._source[1]

        def get_type(self):
            return self._msgname

        def get_msgId(self):
            return self._msgid

        def __repr__(self):
            return f"{self._msgname}({', '.join(f'{f}={getattr(self, f)!r}' for f in fields)})"

    Record.__name__ = cls.msgname
    return Record


class Decoder:
    def __init__(self, classes):
        self.specs = {cls.id: _Spec(cls) for cls in classes}
        self.pending = b""          # the start of a frame the next read completes
        self.bad_frames = 0

    def feed(self, data):
        """Records of the known message types completed by `data`, in arrival order.

        Parsed where it lies: a read of whole frames (the lockstep case) is never copied."""
        if self.pending:
            data = self.pending + data
        view = memoryview(data)
        out = []
        pos = 0
        end = len(data)
        specs = self.specs
        while pos < end:
            start = pos if data[pos] == STX_V2 else data.find(STX_V2, pos)
            if start < 0 or end - start < 12:
                pos = end if start < 0 else start
                break
            length = data[start + 1]
            frame_len = 12 + length + (13 if data[start + 2] & SIGNED else 0)
            if end - start < frame_len:
                pos = start
                break
            spec = specs.get(data[start + 7] | (data[start + 8] << 8) | (data[start + 9] << 16))
            if spec is None:
                pos = start + 1               # not ours (or noise): resynchronise byte by byte
                continue
            crc_end = start + 10 + length
            crc = _crc16(spec.crc_extra, _crc16(view[start + 1:crc_end], 0xFFFF))
            if crc != data[crc_end] | (data[crc_end + 1] << 8) or length > spec.size:
                self.bad_frames += 1
                pos = start + 1               # resynchronise on the next start byte
                continue
            if length == spec.size:
                flat = spec.unpacker.unpack_from(data, start + 10)
            else:                             # MAVLink 2 trims trailing zeros
                flat = spec.unpacker.unpack(bytes(view[start + 10:crc_end]) + bytes(spec.size - length))
            record = spec.record(flat)
            record._source = (data[start + 5], data[start + 6])
            out.append(record)
            pos = start + frame_len
        self.pending = bytes(view[pos:]) if pos < end else b""
        return out


class Encoder:
    def __init__(self, sysid, compid, classes):
        self.sysid, self.compid = sysid, compid
        self.seq = 0
        self.specs = {cls.id: _Spec(cls) for cls in classes}

    def pack(self, cls, *values):
        """Frame one message; `values` in the message's declared field order (arrays as lists)."""
        spec = self.specs[cls.id]
        payload = spec.unpacker.pack(*spec.to_wire(values)).rstrip(b"\0") or b"\0"   # MAVLink 2 truncation
        header = HEADER.pack(STX_V2, len(payload), 0, 0, self.seq, self.sysid, self.compid,
                             cls.id & 0xFFFF, cls.id >> 16)
        self.seq = (self.seq + 1) & 0xFF
        crc = _crc16(spec.crc_extra, _crc16(payload, _crc16(header[1:], 0xFFFF)))
        return header + payload + _CRC.pack(crc)


PLANT_TO_AUTOPILOT = (mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_hil_gps_message,
                      mavlink.MAVLink_hil_state_quaternion_message, mavlink.MAVLink_battery_status_message,
                      mavlink.MAVLink_landing_target_message, mavlink.MAVLink_command_ack_message)
# COMMAND_LONG: MAV_CMD_SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (the truth's rate).
AUTOPILOT_TO_PLANT = (mavlink.MAVLink_hil_actuator_controls_message, mavlink.MAVLink_command_long_message)

"""Fast MAVLink 2 framing for the plant link, built on pymavlink's generated message definitions.

The plant link carries ~4 messages per control cycle at 50-400 Hz in each direction; pymavlink's
byte-at-a-time parser and its message objects cost 15-25 us a message there, which is most of the
simulation's budget. This module frames and checks the same bytes (header, CRC-16/MCRF4XX with the
message's CRC_EXTRA, truncated MAVLink 2 payloads) with one struct call per message. It reads and
writes only the message types it is given; anything else on the link is skipped whole, and damaged
frames are counted and skipped. Frames are byte-identical to pymavlink's (tests check it).
"""
import re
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
    from the definition (as namedtuple makes its class): wire tuple -> record, field values -> wire tuple.
    head: decode only the first `head` fields in wire order (the rest are checked, not unpacked)."""

    def __init__(self, cls, head=None):
        self.cls = cls
        self.msg_id = cls.id
        self.name = cls.msgname
        self.crc_extra = bytes([cls.crc_extra])
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        self.zeros = bytes(self.size)            # what MAVLink 2 truncation took off the end
        # Where each declared field sits in the flat wire-order tuple.
        slots = {}
        i = 0
        names = cls.ordered_fieldnames if head is None else cls.ordered_fieldnames[:head]
        for name, length in zip(names, cls.array_lengths):
            slots[name] = f"list(w[{i}:{i + length}])" if length else f"w[{i}]"
            i += length or 1
        if head is not None:                     # a struct of the head alone, read where it lies
            self.unpacker = struct.Struct("<" + "".join(_wire_formats(cls)[:head]))
        self.record = _record_class(cls, [slots[name] for name in cls.fieldnames if name in slots],
                                    [name for name in cls.fieldnames if name in slots])
        wire = [f"*v[{cls.fieldnames.index(name)}]" if length else f"v[{cls.fieldnames.index(name)}]"
                for name, length in zip(cls.ordered_fieldnames, cls.array_lengths)]
        self.to_wire = eval(f"lambda v: ({', '.join(wire)},)")      # noqa: S307 (our own field names)


def _wire_formats(cls):
    """The struct format of each field in wire order ('4f' for an array of four floats)."""
    return [count + code for count, code in re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))]


def _record_class(cls, sources, fields=None):
    fields = tuple(cls.fieldnames if fields is None else fields)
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
    def __init__(self, classes, heads=None):
        """heads: {message class: fields to decode} for messages read only in part (their leading
        fields in wire order; a record then has just those)."""
        heads = {cls.id: n for cls, n in (heads or {}).items()}
        self.specs = {cls.id: _Spec(cls, heads.get(cls.id)) for cls in classes}
        self.pending = b""          # the start of a frame the next read completes
        self.bad_frames = 0

    def feed(self, data):
        """Records of the known message types completed by `data`, in arrival order.

        Parsed where it lies: a read of whole frames (the lockstep case) is not copied into a buffer."""
        if self.pending:
            data = self.pending + data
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
            checked = data[start + 1:crc_end]          # header after STX, and the payload
            crc = _crc16(spec.crc_extra, _crc16(checked, 0xFFFF))
            if crc != data[crc_end] | (data[crc_end + 1] << 8) or length > spec.size:
                self.bad_frames += 1
                pos = start + 1               # resynchronise on the next start byte
                continue
            if length >= spec.unpacker.size:
                flat = spec.unpacker.unpack_from(data, start + 10)
            else:                             # MAVLink 2 trims trailing zeros
                flat = spec.unpacker.unpack_from(checked[9:] + spec.zeros[length:])
            record = spec.record(flat)
            record._source = (data[start + 5], data[start + 6])
            out.append(record)
            pos = start + frame_len
        self.pending = data[pos:] if pos < end else b""
        return out


class Encoder:
    def __init__(self, sysid, compid, classes):
        self.sysid, self.compid = sysid, compid       # fixed for the encoder's life
        self.seq = 0
        self.packers = {cls.id: self._make_packer(_Spec(cls)) for cls in classes}

    def pack(self, cls, *values):
        """Frame one message; `values` in the message's declared field order (arrays as lists)."""
        return self.packers[cls.id](*values)

    def packer(self, cls):
        """The framing function of one message type, for a hot path: packer(cls)(*values) is
        pack(cls, *values) without looking the type up (the sequence number is shared)."""
        return self.packers[cls.id]

    def payload_framer(self, cls):
        """frame(payload): one message of type cls from its payload, packed by the caller in the
        message's wire order (for a message whose fields are mostly constant, packed once)."""
        return self._framer(bytes([cls.crc_extra]), cls.id)

    def _framer(self, extra, msg_id):
        sysid, compid = self.sysid, self.compid
        msgid_lo, msgid_hi = msg_id & 0xFFFF, msg_id >> 16
        header_pack, crc_pack = HEADER.pack, _CRC.pack

        def frame(payload):
            payload = payload.rstrip(b"\0") or b"\0"                  # MAVLink 2 truncation
            seq = self.seq
            self.seq = (seq + 1) & 0xFF
            header = header_pack(STX_V2, len(payload), 0, 0, seq, sysid, compid, msgid_lo, msgid_hi)
            return header + payload + crc_pack(_crc16(extra, _crc16(payload, _crc16(header[1:], 0xFFFF))))
        return frame

    def _make_packer(self, spec):
        pack_payload, to_wire = spec.unpacker.pack, spec.to_wire
        frame = self._framer(spec.crc_extra, spec.msg_id)
        if spec.cls.fieldnames == spec.cls.ordered_fieldnames and not any(spec.cls.array_lengths):
            return lambda *values: frame(pack_payload(*values))
        return lambda *values: frame(pack_payload(*to_wire(values)))


PLANT_TO_AUTOPILOT = (mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_hil_gps_message,
                      mavlink.MAVLink_hil_state_quaternion_message, mavlink.MAVLink_battery_status_message,
                      mavlink.MAVLink_landing_target_message, mavlink.MAVLink_command_ack_message)
# COMMAND_LONG: MAV_CMD_SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (the truth's rate).
AUTOPILOT_TO_PLANT = (mavlink.MAVLink_hil_actuator_controls_message, mavlink.MAVLink_command_long_message)

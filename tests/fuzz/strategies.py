"""Hypothesis strategies for every message of the common dialect (built from its definitions, dialect.py)
with extreme values, for the frames they travel in (MAVLink 1 and 2, then damaged at the byte level),
and for the X-Plane datagrams the bridge decodes.
"""
import struct

import fastcrc
from hypothesis import strategies as st

from bridge.xplane import protocol as xp

from .dialect import (FLOAT_EXTREMES, GCS_HANDLED, GCS_WRITES, HANDLED_COMMANDS, INT_RANGES, MESSAGES, M,
                      crc_extra, enum_values, fields)

_crc16 = fastcrc.crc16.mcrf4xx
MAX_V2_FRAME = 280          # header 10 + payload 255 + CRC 2 + signature 13


# --- field values ---------------------------------------------------------------------------------------

def _floats(ctype):
    width = 32 if ctype == "float" else 64
    return st.one_of(st.sampled_from(FLOAT_EXTREMES), st.floats(width=width))


def _ints(ctype, enum=None):
    lo, hi = INT_RANGES[ctype]
    corners = [lo, hi, 0, 1] + ([-1] if lo < 0 else [])
    options = [st.sampled_from(corners), st.integers(lo, hi)]
    if enum:
        defined = [v for v in enum_values(enum) if lo <= v <= hi]
        beyond = [v for v in (max(defined, default=0) + 1, hi) if lo <= v <= hi]
        if defined:
            options = [st.sampled_from(defined)] * 3 + [st.sampled_from(beyond)] + options
    return st.one_of(options)


def _chars(length, names=()):
    """A char[N] field: names the vehicle knows, NUL-padded or not, non-UTF-8, empty, full length."""
    known = [n.encode()[:length] for n in names]
    return st.one_of(*([st.sampled_from(known)] if known else []),
                     st.sampled_from([b"", b"\xff\xfe\x80" * (length // 3 + 1), b"A" * length, b"\x00" * length]),
                     st.binary(max_size=length)).map(lambda b: b[:length])


def field_value(ctype, length, enum, names=()):
    base = ctype.split("[")[0]
    if base == "char":
        return _chars(max(length, 1), names) if length else st.binary(min_size=1, max_size=1)
    if base in ("float", "double"):
        one = _floats(base)
    else:
        one = _ints(base, enum)
    if not length:
        return one
    if base in ("uint8_t", "int8_t"):          # one choice for the whole array, not one per element
        signed = base == "int8_t"
        return st.binary(min_size=length, max_size=length).map(
            lambda b: [v - 256 if signed and v > 127 else v for v in b])
    return st.lists(one, min_size=length, max_size=length)


def _target_system(sysid):
    return st.one_of(st.just(sysid), st.just(sysid), st.just(sysid), st.just(0), st.integers(0, 255))


# --- messages --------------------------------------------------------------------------------------------

_cache = {}


def message(name, sysid, param_names=()):
    """A message of type `name` with every field drawn (target_system the vehicle's most of the time)."""
    key = (name, sysid, tuple(param_names))
    if key not in _cache:
        cls = MESSAGES[name]
        drawn = {}
        for field, ctype, length, enum in fields(cls):
            if field == "target_system":
                drawn[field] = _target_system(sysid)
            elif field == "target_component":
                drawn[field] = st.sampled_from([1, 1, 0, 190, 255])
            elif field == "command" and name in ("COMMAND_LONG", "COMMAND_INT"):
                drawn[field] = st.one_of(st.sampled_from(HANDLED_COMMANDS), st.sampled_from(HANDLED_COMMANDS),
                                         field_value(ctype, length, enum))
            else:
                drawn[field] = field_value(ctype, length, enum, param_names if field == "param_id" else ())
        _cache[key] = st.fixed_dictionaries(drawn).map(lambda kw, cls=cls: _built(cls, kw, sysid))
    return _cache[key]


def _built(cls, kw, sysid):
    msg = _tame(cls(**kw), sysid)
    msg.fuzz_fields = kw            # as drawn: pymavlink's constructor turns some char fields into str
    return msg


# Sent in the random stream only to another system (writes.py sends them to the vehicle, one at a time).
SOMEONE_ELSES = ("SETUP_SIGNING",) + GCS_WRITES


def _tame(msg, sysid):
    """What the random stream must not do: arm (a flying vehicle learns H_COL_HOVER by itself, which no
    ACK announces), sign the link with a key we do not hold, or write parameters and lists (the writes
    phase does, one at a time)."""
    name = msg.get_type()
    if name in ("COMMAND_LONG", "COMMAND_INT") and msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
        msg.param1 = 0.0
    if name in SOMEONE_ELSES and msg.target_system in (0, sysid):
        msg.target_system = (sysid + 1) % 256
    return msg


def param_name(msg):
    """A PARAM_* message's name as the vehicle reads it (params.py)."""
    raw = msg.param_id
    raw = raw.decode("ascii", "replace") if isinstance(raw, bytes) else raw
    return raw.split("\x00", 1)[0]


def gcs_message(sysid, param_names=()):
    """Messages for a GCS-facing port: mostly those the autopilot handles, but any of the dialect
    (the acknowledged writes addressed to another system: writes.py sends them to it one at a time)."""
    others = sorted(n for n in MESSAGES if n not in GCS_HANDLED)
    handled = st.sampled_from(GCS_HANDLED).flatmap(lambda n: message(n, sysid, param_names))
    anything = st.sampled_from(others).flatmap(lambda n: message(n, sysid))
    return st.one_of(handled, handled, handled, anything)


def messages_of(names, sysid, rest_weight=1):
    """Any of `names` (weighted 3 to `rest_weight`) or any other message of the dialect."""
    others = sorted(n for n in MESSAGES if n not in names)
    chosen = st.sampled_from(names).flatmap(lambda n: message(n, sysid))
    return st.one_of(*[chosen] * 3, *[st.sampled_from(others).flatmap(lambda n: message(n, sysid))] * rest_weight)


# --- frames --------------------------------------------------------------------------------------------

_packers = {}


def _packer(src_system, src_component):
    key = (src_system, src_component)
    if key not in _packers:
        _packers[key] = M.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    return _packers[key]


def pack(msg, src=(250, 190), mavlink1=False):
    mav = _packer(*src)
    mavlink1 = mavlink1 and msg.get_msgId() < 256
    data = msg.pack(mav, force_mavlink1=mavlink1)
    mav.seq = (mav.seq + 1) & 0xFF
    return data


def recrc(frame: bytes) -> bytes:
    """The frame with a correct checksum for its (possibly changed) header and payload."""
    if len(frame) < 8 or frame[0] not in (0xFD, 0xFE):
        return frame
    v2 = frame[0] == 0xFD
    head = 10 if v2 else 6
    end = head + frame[1]
    if len(frame) < end + 2:
        return frame
    msg_id = int.from_bytes(frame[7:10], "little") if v2 else frame[5]
    extra = crc_extra(msg_id)
    if extra is None:
        return frame
    crc = _crc16(frame[1:end] + bytes([extra]))
    return frame[:end] + struct.pack("<H", crc) + frame[end + 2:]


class DrawPick:
    """Choices by a hypothesis draw (the bounded tests): damage() and friends take either picker."""

    def __init__(self, draw):
        self.draw = draw

    def choice(self, options):
        return self.draw(st.sampled_from(options))

    def integer(self, lo, hi):
        return self.draw(st.integers(lo, hi))

    def binary(self, max_size):
        return self.draw(st.binary(max_size=max_size))


class RandomPick:
    """The same choices from a seeded random.Random (the long runs: a million frames)."""

    def __init__(self, rng):
        self.rng = rng

    def choice(self, options):
        return options[self.rng.randrange(len(options))]

    def integer(self, lo, hi):
        return self.rng.randint(lo, hi)

    def binary(self, max_size):
        return self.rng.randbytes(self.rng.randint(0, max_size))


DAMAGE = ["as is"] * 6 + ["flip", "truncate", "crc", "length", "signed", "garbage", "random"]


def damage(frame: bytes, pick) -> bytes:
    """A frame as it is, or damaged: bit flips, truncation, wrong CRC, wrong length, signed flag
    without a signature (CRC made right again), garbage around it, or random bytes instead."""
    kind = pick.choice(DAMAGE)
    data = bytearray(frame)
    if kind == "flip":
        for _ in range(pick.integer(1, 4)):
            data[pick.integer(0, len(data) - 1)] ^= 1 << pick.integer(0, 7)
    elif kind == "truncate":
        del data[pick.integer(0, len(data) - 1):]
    elif kind == "crc":
        data[-1] ^= 0xFF
    elif kind == "length":
        data[1] = pick.integer(0, 255)
        if pick.integer(0, 1):
            data = bytearray(recrc(bytes(data)))
    elif kind == "signed" and data[0] == 0xFD:
        data[2] |= 0x01
        data = bytearray(recrc(bytes(data)))
    elif kind == "garbage":
        data = bytearray(pick.binary(16)) + data + bytearray(pick.binary(16))
    elif kind == "random":
        data = bytearray(pick.choice([b"\xfd", b"\xfe", b""]) + pick.binary(MAX_V2_FRAME))
    return bytes(data)


def frames(messages_strategy, srcs=((250, 190),)):
    """Packed frames of the messages drawn, MAVLink 1 or 2, then maybe damaged."""
    @st.composite
    def one(draw):
        msg = draw(messages_strategy)
        src = draw(st.sampled_from(srcs))
        return damage(pack(msg, src, mavlink1=draw(st.integers(0, 4)) == 0), DrawPick(draw))
    return one()


# --- X-Plane -----------------------------------------------------------------------------------------------

def _f32(value):
    return struct.unpack("<f", struct.pack("<f", value))[0] if abs(value) <= 3.4e38 or value != value else value


_XP_FLOATS = st.one_of(st.sampled_from(FLOAT_EXTREMES), st.floats(width=32))


@st.composite
def rref_reply(draw, indices):
    """ "RREF," + {i32 index, f32 value} entries, up to the 183 a datagram holds, extreme values."""
    index = st.one_of(st.sampled_from(sorted(indices)), st.sampled_from([0, -1, 2**31 - 1, -2**31]),
                      st.integers(-2**31, 2**31 - 1))
    entries = draw(st.lists(st.tuples(index, _XP_FLOATS), min_size=0, max_size=xp.RREF_MAX_ENTRIES + 1))
    prologue = draw(st.sampled_from([xp.RREF_PROLOGUE_XP11, xp.RREF_PROLOGUE_XP10, b"\x00"]))
    return b"RREF" + prologue + b"".join(struct.pack("<if", i, _f32(v)) for i, v in entries)


@st.composite
def rpos_reply(draw):
    doubles = st.one_of(st.sampled_from(FLOAT_EXTREMES), st.floats(), st.floats(-90, 90))
    values = draw(st.tuples(*[doubles] * 3, *[_XP_FLOATS] * 10))
    return b"RPOS" + draw(st.sampled_from([b"4", b"\x00"])) + struct.pack("<3d10f", *values[:3],
                                                                           *map(_f32, values[3:]))


@st.composite
def data_rows(draw):
    """DATA output rows: {i32 index, 8 x f32}; -999 means 'leave alone'."""
    value = st.one_of(_XP_FLOATS, st.just(xp.DATA_LEAVE_ALONE))
    rows = draw(st.lists(st.tuples(st.integers(-2**31, 2**31 - 1), *[value] * 8), max_size=20))
    prologue = draw(st.sampled_from([xp.DATA_PROLOGUE_XP11, b"\x00"]))
    return b"DATA" + prologue + b"".join(struct.pack("<i8f", r[0], *map(_f32, r[1:])) for r in rows)


@st.composite
def becn(draw):
    head = struct.pack("<BBiiIH", *draw(st.tuples(st.integers(0, 255), st.integers(0, 255),
                                                  st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1),
                                                  st.integers(0, 2**32 - 1), st.integers(0, 65535))))
    return b"BECN\x00" + head + draw(st.binary(max_size=600))


def damage_datagram(packet: bytes, pick) -> bytes:
    """Up to four edits: a byte set, the tail cut, bytes appended."""
    data = bytearray(packet)
    for _ in range(pick.integer(0, 4)):
        action = pick.choice(["set", "cut", "grow"])
        if action == "set" and data:
            data[pick.integer(0, len(data) - 1)] = pick.integer(0, 255)
        elif action == "cut":
            del data[pick.integer(0, len(data)):]
        else:
            data += pick.binary(9)
    return bytes(data)


@st.composite
def _damaged(draw, packet):
    return damage_datagram(packet, DrawPick(draw))


def xplane_datagram(indices):
    """Datagrams an X-Plane (or anyone on its address) could send a bridge, valid or damaged."""
    packets = st.one_of(rref_reply(indices), rref_reply(indices), rref_reply(indices), rpos_reply(), data_rows(),
                        becn(), st.binary(max_size=1500))
    return packets.flatmap(lambda p: st.one_of(st.just(p), st.just(p), _damaged(p)))

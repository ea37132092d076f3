"""mavwire, the plant link's fast framing, against pymavlink: byte-identical frames, the same
values back, and damaged or foreign bytes skipped without losing the frames around them."""
import os
import random

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavwire import AUTOPILOT_TO_PLANT, PLANT_TO_AUTOPILOT, Decoder, Encoder  # noqa: E402

CLASSES = PLANT_TO_AUTOPILOT + AUTOPILOT_TO_PLANT
INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
              "uint32_t": (0, 2 ** 32 - 1), "int32_t": (-2 ** 31, 2 ** 31 - 1),
              "uint64_t": (0, 2 ** 64 - 1), "int64_t": (-2 ** 63, 2 ** 63 - 1)}


def random_values(cls, rng, zeros=False):
    """Field values in declared order; with zeros, the trailing fields are 0 (MAVLink 2 truncation)."""
    values = []
    for name in cls.fieldnames:
        i = cls.ordered_fieldnames.index(name)
        ftype, length = cls.fieldtypes[cls.fieldnames.index(name)], cls.array_lengths[i]

        def one():
            if zeros and rng.random() < 0.7:
                return 0
            if ftype in ("float", "double"):
                return float(mavlink.struct.unpack("<f", mavlink.struct.pack("<f", rng.uniform(-1e3, 1e3)))[0])
            lo, hi = INT_RANGES[ftype]
            return rng.randint(lo, hi)
        values.append([one() for _ in range(length)] if length else one())
    return values


def pymavlink_frame(cls, values, seq, sysid=7, compid=1):
    mav = mavlink.MAVLink(None, sysid, compid)
    mav.seq = seq
    return cls(*values).pack(mav)


def test_frames_are_byte_identical_to_pymavlink():
    rng = random.Random(1)
    enc = Encoder(7, 1, CLASSES)
    for cls in CLASSES:
        for trial in range(30):
            values = random_values(cls, rng, zeros=trial % 2 == 1)
            seq = enc.seq
            assert enc.pack(cls, *values) == pymavlink_frame(cls, values, seq), cls.msgname


def test_decoder_reads_pymavlink_frames_split_anywhere():
    rng = random.Random(2)
    sent, stream = [], b""
    for k in range(60):
        cls = CLASSES[k % len(CLASSES)]
        values = random_values(cls, rng, zeros=k % 3 == 0)
        sent.append((cls.msgname, values))
        stream += pymavlink_frame(cls, values, k & 0xFF)
    for chunk in (1, 7, 64, len(stream)):
        dec = Decoder(CLASSES)
        got = []
        for i in range(0, len(stream), chunk):
            got += dec.feed(stream[i:i + chunk])
        assert [(r.get_type(), [getattr(r, f) for f in type(r).__slots__ if f != "_source"]) for r in got] == sent
        assert all(r.get_srcSystem() == 7 and r.get_srcComponent() == 1 for r in got)
        assert dec.bad_frames == 0


def test_damaged_and_foreign_frames_are_skipped():
    rng = random.Random(3)
    cls = mavlink.MAVLink_hil_actuator_controls_message
    values = [random_values(cls, rng) for _ in range(3)]
    good = [pymavlink_frame(cls, v, i) for i, v in enumerate(values)]
    damaged = bytearray(good[1])
    damaged[15] ^= 0x40                                           # a payload bit: the CRC fails
    foreign = pymavlink_frame(mavlink.MAVLink_heartbeat_message, [6, 8, 0, 0, 4, 3], 9)
    dec = Decoder(AUTOPILOT_TO_PLANT)
    got = dec.feed(b"\xfd\x00garbage" + good[0] + bytes(damaged) + foreign + good[2])
    assert [r.time_usec for r in got] == [values[0][0], values[2][0]]
    assert dec.bad_frames == 1
    assert dec.feed(good[0][:5]) == [] and len(dec.feed(good[0][5:])) == 1      # a frame split in two

"""Whole MAVLink frames out of a byte stream, and the fields of a frame's header.

Taps hand over what a socket read or wrote: a UDP datagram (whole frames) or a TCP segment (any
slice of the stream). FrameSplitter keeps the tail of one segment for the next, checks each frame's
CRC-16 with its message's CRC_EXTRA (the development dialect: common and PX4's standard-mode
messages), and skips bytes that are not part of a frame.
Frames of message ids outside the dialect cannot be checked; they are passed through whole, as any
tlog writer would.
"""
import fastcrc
from pymavlink.dialects.v20 import development as mavlink   # common, and PX4's standard-mode messages

STX_V1 = 0xFE
STX_V2 = 0xFD
SIGNED_FLAG = 0x01
SIGNATURE_LEN = 13
_crc16 = fastcrc.crc16.mcrf4xx
CRC_EXTRA = {msg_id: bytes([cls.crc_extra]) for msg_id, cls in mavlink.mavlink_map.items()}
MESSAGE_NAMES = {msg_id: cls.msgname for msg_id, cls in mavlink.mavlink_map.items()}
MESSAGE_IDS = {name: msg_id for msg_id, name in MESSAGE_NAMES.items()}


def frame_length(buf, start):
    """Length of the frame starting at buf[start] (an STX byte), or None if its header is incomplete."""
    if buf[start] == STX_V2:
        if len(buf) - start < 3:
            return None
        signed = buf[start + 2] & SIGNED_FLAG
        return 12 + buf[start + 1] + (SIGNATURE_LEN if signed else 0)
    if len(buf) - start < 2:
        return None
    return 8 + buf[start + 1]


def msg_id(frame) -> int:
    if frame[0] == STX_V2:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[5]


def header(frame):
    """(seq, sysid, compid, msg_id) of a whole frame."""
    if frame[0] == STX_V2:
        return frame[4], frame[5], frame[6], frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return frame[2], frame[3], frame[4], frame[5]


def payload(frame) -> bytes:
    if frame[0] == STX_V2:
        return frame[10:10 + frame[1]]
    return frame[6:6 + frame[1]]


def crc_ok(frame) -> bool:
    """True if the frame's checksum holds (or its message id is unknown, so it cannot be checked)."""
    v2 = frame[0] == STX_V2
    length = frame[1]
    end = (10 if v2 else 6) + length
    extra = CRC_EXTRA.get(msg_id(frame))
    if extra is None:
        return True
    crc = _crc16(extra, _crc16(bytes(frame[1:end]), 0xFFFF))
    return crc == frame[end] | (frame[end + 1] << 8)


class FrameSplitter:
    """Feed it the bytes of one stream (one link, one direction) in order; it returns whole frames."""

    def __init__(self):
        self.buffer = bytearray()
        self.skipped_bytes = 0       # noise and frames with a bad checksum

    def feed(self, data) -> list:
        if not self.buffer and data[:1] in (b"\xfd", b"\xfe"):
            frames = self._fast_whole(data)
            if frames is not None:
                return frames
        buf = self.buffer
        buf += data
        frames = []
        pos = 0
        end = len(buf)
        while pos < end:
            if buf[pos] != STX_V2 and buf[pos] != STX_V1:
                nxt = _next_stx(buf, pos + 1)
                self.skipped_bytes += nxt - pos
                pos = nxt
                continue
            length = frame_length(buf, pos)
            if length is None or end - pos < length:
                break
            frame = bytes(buf[pos:pos + length])
            if crc_ok(frame):
                frames.append(frame)
                pos += length
            else:
                self.skipped_bytes += 1
                pos += 1
        del buf[:pos]
        return frames

    def _fast_whole(self, data):
        """The common case, a datagram or segment of whole good frames: no copy into the buffer."""
        frames = []
        pos, end = 0, len(data)
        while pos < end:
            if data[pos] != STX_V2 and data[pos] != STX_V1:
                return None
            length = frame_length(data, pos)
            if length is None or end - pos < length:
                return None
            frame = data[pos:pos + length] if (pos or length != end) else data
            if not crc_ok(frame):
                return None
            frames.append(bytes(frame))
            pos += length
        return frames


def _next_stx(buf, start):
    v2 = buf.find(STX_V2, start)
    v1 = buf.find(STX_V1, start)
    candidates = [i for i in (v1, v2) if i >= 0]
    return min(candidates) if candidates else len(buf)

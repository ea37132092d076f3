"""MAVLink 2 signing, checked as the MAVLink signing spec says.

SETUP_SIGNING gives the vehicle a 32-byte key (kept beside the parameters, so a restart keeps it);
from then on every packet it sends is signed and it accepts only packets signed with that key,
except unsigned HEARTBEAT and RADIO_STATUS (as the spec allows, so a GCS without the key still sees
the vehicle). An all-zero key turns signing off.

An incoming signed packet is checked here, not by pymavlink (whose parser records a packet's
timestamp before it checks the signature, so one forged packet with a future timestamp would lock
out the real GCS): signature first, then timestamp, and only then is the timestamp recorded.
Timestamps are tracked per (sysid, compid, link id) stream in one table for the whole vehicle, shared
by every link and peer, so a packet replayed from a new connection or source port is refused.
A packet is accepted when its timestamp is newer than the last one accepted on its stream; a stream
not seen before may start at most NEW_STREAM_MAX_AGE behind the vehicle's clock; and no packet may
be more than FUTURE_LIMIT ahead of it (so even a key holder cannot push a stream out of reach of the
real GCS).

The vehicle's own timestamp follows its clock: 10 us units since 2015-01-01 UTC, max(last + 1, now)
per packet. What survives a restart, in the signing file (mode 0600, replaced atomically): the key,
and for the vehicle's own timestamp and every stream a bound at least as new as anything sent or
accepted. While running, the bound is kept LEASE ahead of what was accepted and rewritten only when
passed, so a flood of signed packets costs a write every LEASE of timestamp at most, and a crash
still cannot open a window for replays; a clean stop writes the exact values.
"""
import hashlib
import hmac
import json
import os
import secrets
import time

from pymavlink.dialects.v20 import common as mavlink

UNSIGNED_ALLOWED = {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS}
SIGNED_FLAG = 0x01               # MAVLink 2 incompat_flags: a signature block follows
SIGNATURE_LEN = 13               # link id (1), timestamp (6), signature (6)
MIN_SIGNED_FRAME = 10 + 2 + SIGNATURE_LEN
TICKS_PER_S = 100_000            # signing time unit: 10 us
EPOCH_2015_S = 1420070400        # 2015-01-01 00:00 UTC, in Unix seconds
NEW_STREAM_MAX_AGE = 60 * TICKS_PER_S
FUTURE_LIMIT = 60 * TICKS_PER_S
LEASE = 2 * TICKS_PER_S


def signing_timestamp(unix_s):
    """MAVLink signing time of a Unix time."""
    return int((unix_s - EPOCH_2015_S) * TICKS_PER_S)


def frame_timestamp(frame):
    """The timestamp of a signed frame's signature block."""
    return int.from_bytes(frame[-12:-6], "little")


class Signing:
    def __init__(self, path=None, log=print, clock=time.time):
        self.path = path
        self.log = log
        self.clock = clock                # Unix seconds
        self.key = None
        self.streams = {}                 # (sysid, compid, link id) -> newest accepted timestamp
        self.stored_streams = {}          # ... -> the bound the signing file holds for it
        self.out = 0                      # the newest timestamp the vehicle sent
        self.stored_out = 0
        self.rejected = 0
        self.write_failed = False
        if path and os.path.exists(path):
            self._load()

    @property
    def enabled(self):
        return self.key is not None

    def now(self):
        return signing_timestamp(self.clock())

    # --- incoming --------------------------------------------------------------------------------
    def accept(self, msg) -> bool:
        """Whether a parsed message may be served while signing is on."""
        frame = msg.get_msgbuf()
        if msg.get_msgId() in UNSIGNED_ALLOWED:
            return True
        if self._verified(frame):
            return True
        self.rejected += 1
        return False

    def _verified(self, frame):
        if len(frame) < MIN_SIGNED_FRAME or frame[0] != mavlink.PROTOCOL_MARKER_V2 or not frame[2] & SIGNED_FLAG:
            return False
        expected = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(frame[-6:])):
            return False
        stamp = frame_timestamp(frame)
        stream = (frame[5], frame[6], frame[-13])
        now = self.now()
        if stamp > now + FUTURE_LIMIT:
            return False
        last = self.streams.get(stream)
        if last is None:
            if stamp + NEW_STREAM_MAX_AGE < max(now, self.out):
                return False
        elif stamp <= last:
            return False
        self.streams[stream] = stamp
        if stamp > self.stored_streams.get(stream, -1):
            self._store()
        return True

    # --- outgoing --------------------------------------------------------------------------------
    def configure(self, mav):
        """Set the framer's pymavlink MAVLink object to sign with the current key (or not at all)."""
        mav.signing.secret_key = self.key
        mav.signing.sign_outgoing = self.key is not None
        mav.signing.link_id = 0

    def next_timestamp(self):
        """The timestamp of the next packet the vehicle sends."""
        stamp = max(self.out + 1, self.now())
        self.out = stamp
        if stamp > self.stored_out:
            self._store()
        return stamp

    # --- SETUP_SIGNING -----------------------------------------------------------------------------
    def setup(self, secret_key, initial_timestamp):
        """A SETUP_SIGNING from a trusted link: returns a STATUSTEXT for the change."""
        key = bytes(secret_key)
        if len(key) != 32:
            return "Signing setup refused: the key must be 32 bytes"
        self.key = key if any(key) else None
        # The GCS's clock may be better than ours, but not by more than we accept from anyone.
        self.out = max(self.out, min(int(initial_timestamp), self.now() + FUTURE_LIMIT))
        self._store(exact=True)
        return "Signing enabled: unsigned packets are now refused" if self.key else "Signing disabled"

    def close(self):
        """On a clean stop: the exact high-water marks, so a restart locks out nobody."""
        if self.key is not None or self.streams:
            self._store(exact=True)

    # --- the signing file --------------------------------------------------------------------------
    def _load(self):
        try:
            with open(self.path) as f:
                stored = json.load(f)
            key = bytes.fromhex(stored["key"]) if stored.get("key") else None
            if key is not None and len(key) != 32:
                raise ValueError("the key is not 32 bytes")
            out = int(stored.get("outgoing", stored.get("timestamp", 0)))
            streams = {(int(s), int(c), int(l)): int(t) for s, c, l, t in stored.get("streams", [])}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            # Fail closed: a key nobody holds, so only HEARTBEAT and RADIO_STATUS are accepted until
            # someone with access to this computer repairs or removes the file (it is left as it is).
            self.log(f"[signing] cannot read {self.path} ({exc}): every packet but HEARTBEAT refused "
                     "until the file is repaired or removed")
            self.key, self.path = secrets.token_bytes(32), None
            return
        self.key = key
        self.out = self.stored_out = out
        self.streams = dict(streams)
        self.stored_streams = streams

    def _store(self, exact=False):
        """Write the key and the bounds: LEASE ahead of the marks unless `exact` (setup, clean stop)."""
        ahead = 0 if exact else LEASE
        self.stored_out = max(self.out + ahead, self.stored_out if not exact else 0)
        self.stored_streams = {s: t + ahead for s, t in self.streams.items()}
        if not self.path:
            return
        record = {"key": self.key.hex() if self.key else None, "outgoing": self.stored_out,
                  "streams": [[*s, t] for s, t in sorted(self.stored_streams.items())]}
        try:
            _write_private(self.path, json.dumps(record))
            self.write_failed = False
        except OSError as exc:
            if not self.write_failed:       # said once; the bounds above keep retries to one a LEASE
                self.log(f"[signing] cannot write {self.path}: {exc}; timestamps are not persisted")
            self.write_failed = True


def _write_private(path, text):
    """Replace `path` atomically with a file only its owner can read."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    if os.path.lexists(tmp):
        os.remove(tmp)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, text.encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)

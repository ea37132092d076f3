"""The MAVLink log microservice (LOG_REQUEST_LIST / LOG_ENTRY / LOG_REQUEST_DATA / LOG_DATA / LOG_ERASE /
LOG_REQUEST_END) over the flight logs of flight_log.py, as PX4 serves them (MAVSDK's log_files, QGC's
log download):

- ids are 0..n-1, oldest first, as PX4 numbers them; MAVSDK (4.x) takes an entry with id >= num_logs
  for "no logs", so 1-based ids would hide the newest log. With no log the answer is one LOG_ENTRY
  with num_logs 0: the client knows at once instead of timing out.
- the log being written (armed) is listed with its size so far, as PX4 lists it (its flushed part).
- a LOG_REQUEST_DATA replaces the transfer in progress (a client re-requests missing ranges). It
  streams LOG_DATA of 90 bytes to the client that asked, at most LOG_DATA_PER_S (wall clock) and
  BURST per wake-up of the main loop, so a long download never holds up the flight loop. An unknown
  id, or an offset at or past the end, gets a single LOG_DATA with count 0 (MAVLink's end of log).
- LOG_ERASE deletes every log but the one being written; LOG_REQUEST_END stops a transfer.
"""
import os
import time

from pymavlink.dialects.v20 import common as mavlink

C = mavlink
CHUNK = 90                  # LOG_DATA.data
LOG_DATA_PER_S = 4000.0     # 360 kB/s of wall time: a minute's flight in about a second
BURST = 200                 # the most LOG_DATA in one wake-up of the main loop


class LogService:
    def __init__(self, flight_log):
        self.flight_log = flight_log
        self.listed = None           # paths by id, as last listed (ids stay put for that client)
        self.transfer = None         # (peer, id, file, offset, bytes left)
        self.tokens = 0.0
        self.tokens_at = 0.0

    @property
    def sending(self):
        return self.transfer is not None

    def handle(self, msg, peer):
        kind = msg.get_type()
        if kind == "LOG_REQUEST_LIST":
            self._list(msg, peer)
        elif kind == "LOG_REQUEST_DATA":
            self._request_data(msg, peer)
        elif kind == "LOG_ERASE":
            self._erase()
        elif kind == "LOG_REQUEST_END":
            self._end()

    # --- listing ------------------------------------------------------------------------------------------
    def _paths(self):
        store = self.flight_log.store
        return store.paths() if store is not None else []

    def _list(self, msg, peer):
        self.listed = paths = self._paths()
        if not paths:
            peer.send(C.MAVLink_log_entry_message(0, 0, 0, 0, 0))
            return
        last = len(paths) - 1
        for log_id in range(min(msg.start, last), min(msg.end, last) + 1):
            try:
                st = os.stat(paths[log_id])
            except OSError:
                size, mtime = 0, 0            # erased meanwhile by hand: listed as empty
            else:
                size, mtime = min(st.st_size, 0xFFFFFFFF), int(st.st_mtime) & 0xFFFFFFFF
            peer.send(C.MAVLink_log_entry_message(log_id, len(paths), last, mtime, size))

    # --- data -----------------------------------------------------------------------------------------------
    def _request_data(self, msg, peer):
        self._end()
        paths = self.listed if self.listed is not None else self._paths()
        opened = None
        if msg.id < len(paths):
            try:
                opened = open(paths[msg.id], "rb")
            except OSError:
                opened = None
        if opened is None:
            peer.send(_end_of_log(msg.id, msg.ofs))
            return
        left = min(msg.count, os.fstat(opened.fileno()).st_size - msg.ofs)
        if left <= 0:
            opened.close()
            peer.send(_end_of_log(msg.id, msg.ofs))
            return
        opened.seek(msg.ofs)
        self.transfer = [peer, msg.id, opened, msg.ofs, left]
        self.tokens, self.tokens_at = float(BURST), time.monotonic()

    def tick(self, now_wall):
        """Send what the rate allows now: called on every wake-up of the main loop while sending."""
        self.tokens = min(float(BURST), self.tokens + (now_wall - self.tokens_at) * LOG_DATA_PER_S)
        self.tokens_at = now_wall
        transfer = self.transfer
        peer, log_id, f = transfer[0], transfer[1], transfer[2]
        while self.tokens >= 1.0 and self.transfer is transfer:
            self.tokens -= 1.0
            data = f.read(min(CHUNK, transfer[4]))
            count = len(data)
            peer.send(C.MAVLink_log_data_message(log_id, transfer[3], count, data.ljust(CHUNK, b"\0")))
            transfer[3] += count
            transfer[4] -= count
            if count < CHUNK or transfer[4] == 0:
                self._end()

    def close(self):
        self._end()

    def _end(self):
        if self.transfer is not None:
            self.transfer[2].close()
            self.transfer = None

    def _erase(self):
        self._end()
        self.listed = None
        store = self.flight_log.store
        if store is not None:
            store.erase(spare=self.flight_log.current_path)


def _end_of_log(log_id, ofs):
    return C.MAVLink_log_data_message(log_id, ofs & 0xFFFFFFFF, 0, bytes(CHUNK))

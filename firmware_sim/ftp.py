"""The MAVLink FTP microservice (mavlink.io/en/services/ftp.html) on one sandboxed directory per vehicle.

A request is the 251-byte FILE_TRANSFER_PROTOCOL payload: a 12-byte header (seq, session, opcode,
size, req_opcode, burst_complete, padding, offset) and up to 239 data bytes. Every request gets an
ACK or a NAK with seq + 1 (a burst read: one ACK per chunk, seq + 1, + 2, ...); bad input is NAKed,
never raised.

Paths: "/" and "" are the sandbox's root, so an absolute path names a file inside it ("/etc/passwd"
does not exist there: FileNotFound). A `..` component, a symbolic link anywhere on the path (also
one planted from outside) and a write under a read-only directory (the component metadata) are
refused with FileProtected. A name must end with a NUL inside the payload (within `size` bytes or
the byte right after them; MAVProxy does not count it, MAVSDK does).

Sessions: the client's session number is used when it is free (MAVProxy and MAVSDK pick their own;
QGC reads it from the ACK), else another free one. A session idle for SESSION_IDLE_S of wall time
is reclaimed when a new open finds none free: a vanished client cannot block the others.
The last reply to each client is kept: a repeated request (a lost ACK) gets the same reply again
rather than being done twice. Burst reads are re-read instead (reading twice changes nothing).
"""
import errno
import os
import stat
import struct
import time
import zlib

HEADER = struct.Struct("<HBBBBBxI")
PAYLOAD_LEN = 251
MAX_DATA = PAYLOAD_LEN - HEADER.size        # 239

(NONE, TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE, CREATE_FILE, WRITE_FILE,
 REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY, OPEN_FILE_WO, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32,
 BURST_READ_FILE) = range(16)
ACK, NAK = 128, 129
(FAIL, FAIL_ERRNO, INVALID_DATA_SIZE, INVALID_SESSION, NO_SESSIONS_AVAILABLE, EOF, UNKNOWN_COMMAND,
 FILE_EXISTS, FILE_PROTECTED, FILE_NOT_FOUND) = range(1, 11)

MAX_SESSIONS = 4              # open files at once (PX4 allows a few)
SESSION_IDLE_S = 3.0          # wall clock: an idle session older than this is reclaimed when one is needed
BURST_MAX_PACKETS = 64        # ACKs per BurstReadFile request (about 15 kB), the last one burst_complete


def crc32(data: bytes, crc: int = 0) -> int:
    """CRC-32 as PX4's crc32part and MAVSDK's Crc32 compute it: the reflected 0xEDB88320 polynomial
    from 0 with no final inversion (zlib's CRC-32 without its pre- and post-inversion)."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


class Refused(Exception):
    """A request answered with a NAK: the error code (and errno for FailErrno)."""

    def __init__(self, code, err=None):
        super().__init__(code)
        self.code, self.err = code, err


def _os_refusal(exc: OSError) -> Refused:
    if exc.errno == errno.ENOENT or exc.errno == errno.ENOTDIR:
        return Refused(FILE_NOT_FOUND)
    if exc.errno == errno.EEXIST:
        return Refused(FILE_EXISTS)
    if exc.errno == errno.ELOOP:           # O_NOFOLLOW met a link planted after the check
        return Refused(FILE_PROTECTED)
    return Refused(FAIL_ERRNO, (exc.errno or 0) & 0xFF)


class Session:
    def __init__(self, fd, writable, client):
        self.fd, self.writable, self.client = fd, writable, client
        self.used_wall = time.monotonic()

    def size(self):
        return os.fstat(self.fd).st_size


class FtpServer:
    def __init__(self, root, read_only=()):
        """root: the sandbox directory (created); read_only: its subdirectories clients cannot change."""
        os.makedirs(root, exist_ok=True)
        self.root = os.path.realpath(root)
        self.read_only = tuple(os.path.join(self.root, d) for d in read_only)
        self.sessions = {}             # session number -> Session
        self.last = {}                 # client -> (request bytes, replies)
        self.ops = {NONE: self._none, TERMINATE_SESSION: self._terminate, RESET_SESSIONS: self._reset,
                    LIST_DIRECTORY: self._list, OPEN_FILE_RO: self._open_ro, READ_FILE: self._read,
                    CREATE_FILE: self._create, WRITE_FILE: self._write, REMOVE_FILE: self._remove,
                    CREATE_DIRECTORY: self._mkdir, REMOVE_DIRECTORY: self._rmdir, OPEN_FILE_WO: self._open_wo,
                    TRUNCATE_FILE: self._truncate, RENAME: self._rename, CALC_FILE_CRC32: self._crc}

    # --- the request loop -----------------------------------------------------------------------
    def handle(self, payload: bytes, client) -> list:
        """The reply payloads (251 bytes each) to one request from `client` (its sysid, compid)."""
        payload = bytes(payload[:PAYLOAD_LEN]).ljust(PAYLOAD_LEN, b"\0")
        previous = self.last.get(client)
        if previous is not None and previous[0] == payload:
            return previous[1]
        seq, session, opcode, size, _, _, offset = HEADER.unpack_from(payload)
        data = payload[HEADER.size:]
        if opcode == BURST_READ_FILE:
            self.last.pop(client, None)
            return self._burst(seq, session, size, offset)
        try:
            if size > MAX_DATA:
                raise Refused(INVALID_DATA_SIZE)
            op = self.ops.get(opcode)
            if op is None:
                raise Refused(UNKNOWN_COMMAND)
            session, out_offset, reply = op(session, offset, data, size, client)
            replies = [self._reply(seq, session, ACK, opcode, reply, out_offset)]
        except Refused as refusal:
            replies = [self._nak(seq, session, opcode, refusal, offset)]
        self.last[client] = (payload, replies)
        return replies

    @staticmethod
    def _reply(seq, session, opcode, req_opcode, data=b"", offset=0, burst_complete=0):
        head = HEADER.pack((seq + 1) & 0xFFFF, session, opcode, len(data), req_opcode, burst_complete, offset)
        return (head + data).ljust(PAYLOAD_LEN, b"\0")

    def _nak(self, seq, session, req_opcode, refusal, offset=0):
        data = bytes([refusal.code]) if refusal.err is None else bytes([refusal.code, refusal.err])
        return self._reply(seq, session, NAK, req_opcode, data, offset)

    # --- paths ----------------------------------------------------------------------------------
    @staticmethod
    def _name(data, size, start=0):
        """The NUL-terminated name at data[start:]; its text and the index after its NUL."""
        end = data.find(b"\0", start, min(size + 1, MAX_DATA))
        if size == 0 or end < 0:          # no name at all (a truncated request), or no end to it
            raise Refused(INVALID_DATA_SIZE)
        try:
            return data[start:end].decode("utf-8"), end + 1
        except UnicodeDecodeError:
            raise Refused(FAIL) from None

    def _resolve(self, name):
        """The sandboxed path of a client's name: no `..`, no symbolic link on the way."""
        parts = [p for p in name.split("/") if p not in ("", ".")]
        if ".." in parts:
            raise Refused(FILE_PROTECTED)
        path = self.root
        for part in parts:
            path = os.path.join(path, part)
            try:
                if stat.S_ISLNK(os.lstat(path).st_mode):
                    raise Refused(FILE_PROTECTED)
            except FileNotFoundError:
                pass                      # the rest does not exist: the operation says so
            except OSError as exc:
                raise _os_refusal(exc) from None
        return path

    def _writable(self, name):
        path = self._resolve(name)
        if path == self.root or any(path == d or path.startswith(d + os.sep) for d in self.read_only):
            raise Refused(FILE_PROTECTED)
        return path

    def _path(self, data, size, writable=False):
        name, _ = self._name(data, size)
        return self._writable(name) if writable else self._resolve(name)

    # --- sessions -------------------------------------------------------------------------------
    def _session(self, number, writable=False):
        s = self.sessions.get(number)
        if s is None or (writable and not s.writable):
            raise Refused(INVALID_SESSION)
        s.used_wall = time.monotonic()
        return s

    def _open(self, wanted, path, flags, client):
        number = self._free_session(wanted, client)
        try:
            fd = os.open(path, flags | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), 0o644)
        except OSError as exc:
            raise _os_refusal(exc) from None
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            os.close(fd)
            raise Refused(FAIL)
        self.sessions[number] = Session(fd, bool(flags & os.O_WRONLY), client)
        return number

    def _free_session(self, wanted, client):
        held = self.sessions.get(wanted)
        if held is not None and held.client == client:       # the client reuses its number: it moved on
            self._close(wanted)
        now = time.monotonic()
        if len(self.sessions) >= MAX_SESSIONS:
            idle = [n for n, s in self.sessions.items() if now - s.used_wall > SESSION_IDLE_S]
            if not idle:
                raise Refused(NO_SESSIONS_AVAILABLE)
            self._close(min(idle, key=lambda n: self.sessions[n].used_wall))
        if wanted not in self.sessions:
            return wanted
        return next(n for n in range(256) if n not in self.sessions)

    def _close(self, number):
        s = self.sessions.pop(number, None)
        if s is not None:
            os.close(s.fd)

    def close(self):
        for number in list(self.sessions):
            self._close(number)

    # --- operations: each returns (session, offset, reply data) or raises Refused -----------------
    def _none(self, session, offset, data, size, client):
        return session, 0, b""

    def _terminate(self, session, offset, data, size, client):
        if session not in self.sessions:
            raise Refused(INVALID_SESSION)
        self._close(session)
        return session, 0, b""

    def _reset(self, session, offset, data, size, client):
        self.close()
        return session, 0, b""

    def _list(self, session, offset, data, size, client):
        path = self._path(data, size)
        try:
            names = sorted(os.listdir(path))
        except OSError as exc:
            raise _os_refusal(exc) from None
        if offset >= len(names):
            raise Refused(EOF)
        out = bytearray()
        for name in names[offset:]:
            entry = self._entry(path, name)
            if len(out) + len(entry) > MAX_DATA:
                break
            out += entry
        return session, offset, bytes(out)

    @staticmethod
    def _entry(directory, name):
        """'F<name>\\t<size>\\0', 'D<name>\\0', or 'S\\0' (links, devices, names that do not fit)."""
        try:
            st = os.lstat(os.path.join(directory, name))
        except OSError:
            return b"S\0"
        encoded = os.fsencode(name)
        if stat.S_ISREG(st.st_mode):
            entry = b"F" + encoded + b"\t" + str(st.st_size).encode() + b"\0"
        elif stat.S_ISDIR(st.st_mode):
            entry = b"D" + encoded + b"\0"
        else:
            return b"S\0"
        return entry if len(entry) <= MAX_DATA else b"S\0"

    def _open_ro(self, session, offset, data, size, client):
        number = self._open(session, self._path(data, size), os.O_RDONLY, client)
        return number, 0, struct.pack("<I", self.sessions[number].size() & 0xFFFFFFFF)

    def _open_wo(self, session, offset, data, size, client):
        number = self._open(session, self._path(data, size, writable=True), os.O_WRONLY, client)
        return number, 0, struct.pack("<I", self.sessions[number].size() & 0xFFFFFFFF)

    def _create(self, session, offset, data, size, client):
        # An existing file is truncated, as PX4 does (MAVSDK's upload over a file relies on it).
        number = self._open(session, self._path(data, size, writable=True),
                            os.O_WRONLY | os.O_CREAT | os.O_TRUNC, client)
        return number, 0, b""

    def _read(self, session, offset, data, size, client):
        s = self._session(session)
        if offset >= s.size():
            raise Refused(EOF)
        return session, offset, os.pread(s.fd, size or MAX_DATA, offset)

    def _burst(self, seq, session, size, offset):
        """Chunks from `offset` to the end of the file (or BURST_MAX_PACKETS of them)."""
        try:
            s = self._session(session)
            if offset >= s.size():
                raise Refused(EOF)
        except Refused as refusal:
            return [self._nak(seq, session, BURST_READ_FILE, refusal, offset)]
        chunk = size if 0 < size <= MAX_DATA else MAX_DATA
        total, replies = s.size(), []
        for n in range(BURST_MAX_PACKETS):
            piece = os.pread(s.fd, chunk, offset)
            last = offset + len(piece) >= total or n == BURST_MAX_PACKETS - 1 or not piece
            replies.append(self._reply(seq + n, session, ACK, BURST_READ_FILE, piece, offset, int(last)))
            offset += len(piece)
            if last:
                break
        return replies

    def _write(self, session, offset, data, size, client):
        s = self._session(session, writable=True)
        os.pwrite(s.fd, data[:size], offset)
        return session, offset, b""

    def _remove(self, session, offset, data, size, client):
        path = self._path(data, size, writable=True)
        if os.path.isdir(path):
            raise Refused(FAIL_ERRNO, errno.EISDIR)
        self._os(os.unlink, path)
        return session, 0, b""

    def _mkdir(self, session, offset, data, size, client):
        self._os(os.mkdir, self._path(data, size, writable=True))
        return session, 0, b""

    def _rmdir(self, session, offset, data, size, client):
        self._os(os.rmdir, self._path(data, size, writable=True))
        return session, 0, b""

    def _truncate(self, session, offset, data, size, client):
        path = self._path(data, size, writable=True)
        fd = self._os(os.open, path, os.O_WRONLY | os.O_NOFOLLOW)
        try:
            os.ftruncate(fd, offset)
        finally:
            os.close(fd)
        return session, 0, b""

    def _rename(self, session, offset, data, size, client):
        old, after = self._name(data, size)
        new, _ = self._name(data, size, after)
        self._os(os.rename, self._writable(old), self._writable(new))
        return session, 0, b""

    def _crc(self, session, offset, data, size, client):
        path = self._path(data, size)
        fd = self._os(os.open, path, os.O_RDONLY | os.O_NOFOLLOW)
        try:
            if stat.S_ISDIR(os.fstat(fd).st_mode):
                raise Refused(FAIL)
            crc = 0
            while True:
                block = os.read(fd, 1 << 16)
                if not block:
                    break
                crc = crc32(block, crc)
        finally:
            os.close(fd)
        return session, 0, struct.pack("<I", crc)

    @staticmethod
    def _os(call, *args):
        try:
            return call(*args)
        except OSError as exc:
            raise _os_refusal(exc) from None

"""A ULog writer: PX4's onboard log format (docs.px4.io, "ULog File Format"), so Flight Review,
PlotJuggler and pyulog read our logs as they read a PX4 vehicle's.

A file is a 16-byte header (magic, version, start timestamp), the flag bits message, the definitions
(FORMAT, INFO, PARAMETER) and then the data section (ADD_LOGGED_MSG, DATA, LOGGING, changed
PARAMETERs, SYNC). Every message is (uint16 size, uint8 type, payload), little-endian, packed.

Speed matters here: this runs inside the flight loop. Each topic packs its whole DATA message
(header, msg_id, timestamp, fields) with one precompiled struct.Struct into a buffered file.
"""
import struct

MAGIC = b"ULog\x01\x12\x35"
VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
# Flag bits: no compat or incompat flags set (no appended data), no appended offsets.
FLAG_BITS = bytes(16) + bytes(24)
# ULog log levels are ASCII digits, the syslog levels MAVLink's MAV_SEVERITY uses too (0 emergency..7 debug).
TYPE_CODES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i", "uint32_t": "I",
              "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d", "bool": "?", "char": "c"}
_HEADER = struct.Struct("<HB")
BUFFER_BYTES = 64 * 1024


def _field_code(ctype):
    """'float[4]' -> '4f'; 'uint8_t' -> 'B'."""
    if "[" in ctype:
        base, count = ctype[:-1].split("[")
        return f"{int(count)}{TYPE_CODES[base]}"
    return TYPE_CODES[ctype]


class Topic:
    """One logged topic: its FORMAT and subscription. write(timestamp_us, *fields) adds a DATA message;
    array fields are passed flat (q[4] as four values)."""

    def __init__(self, writer, name, fields, msg_id):
        self.writer = writer
        self.name = name
        self.fields = fields                 # [(ctype, name)], the uint64 timestamp first
        codes = "".join(_field_code(ctype) for ctype, _ in fields)
        payload = struct.calcsize("<H" + codes)
        self._pack = struct.Struct("<HBH" + codes).pack
        self._head = (payload, ord("D"), msg_id)
        self.msg_id = msg_id

    def format_text(self):
        return f"{self.name}:" + "".join(f"{ctype} {name};" for ctype, name in self.fields)

    def write(self, *values):
        self.writer.file.write(self._pack(*self._head, *values))


class ULogWriter:
    """Writes one .ulg file. Call info()/parameter()/topic() before start_data(), then data."""

    def __init__(self, path, start_timestamp_us):
        self.file = open(path, "wb", buffering=BUFFER_BYTES)
        self.path = path
        self.topics = []
        self.in_data = False
        self.file.write(MAGIC + bytes((VERSION,)) + struct.pack("<Q", start_timestamp_us))
        self._message("B", FLAG_BITS)

    def _message(self, kind, payload):
        self.file.write(_HEADER.pack(len(payload), ord(kind)) + payload)

    # --- definitions -----------------------------------------------------------------------------------
    def info(self, ctype, key, value):
        """INFO: 'char[N]' for a string (N filled in), 'int32_t', 'uint32_t', 'float', 'uint64_t'..."""
        if ctype == "char":
            raw = value.encode()
            key_text = f"char[{len(raw)}] {key}".encode()
        else:
            raw = struct.pack("<" + TYPE_CODES[ctype], value)
            key_text = f"{ctype} {key}".encode()
        self._message("I", bytes((len(key_text),)) + key_text + raw)

    def parameter(self, name, value, is_int):
        """A parameter's value: in the definitions its initial one, in the data section a change."""
        ctype, code = ("int32_t", "<i") if is_int else ("float", "<f")
        key = f"{ctype} {name}".encode()
        self._message("P", bytes((len(key),)) + key + struct.pack(code, value))

    def topic(self, name, fields):
        """Define a topic: fields [(ctype, name)] after the leading uint64_t timestamp."""
        assert not self.in_data, "topics are defined before the data section"
        topic = Topic(self, name, [("uint64_t", "timestamp"), *fields], len(self.topics))
        self.topics.append(topic)
        self._message("F", topic.format_text().encode())
        return topic

    def start_data(self):
        """The data section: a subscription (ADD_LOGGED_MSG, multi_id 0) per topic."""
        for topic in self.topics:
            self._message("A", struct.pack("<BH", 0, topic.msg_id) + topic.name.encode())
        self.in_data = True

    # --- data --------------------------------------------------------------------------------------------
    def logging(self, level, timestamp_us, text):
        """LOGGING: a text message (a STATUSTEXT), level 0 emergency .. 7 debug."""
        self._message("L", struct.pack("<BQ", ord("0") + max(0, min(7, level)), timestamp_us) + text.encode())

    def sync(self):
        self._message("S", SYNC_MAGIC)

    def flush(self):
        """To the operating system: a crash of this process leaves the file readable up to here."""
        self.file.flush()

    def size(self):
        return self.file.tell()

    def close(self):
        if not self.file.closed:
            self.file.close()

"""MAVLink frames to JSON for the MCAP's decoded channels, with a JSON Schema per message type so that
Foxglove can show and plot every field. The dialect is pymavlink's development one: common, and the
standard-mode messages PX4 sends (CURRENT_MODE, AVAILABLE_MODES).

One struct call per message, as in mavwire: pymavlink's own decoder builds a message object per
frame, which costs three times as much and is not needed to write JSON. char[] fields become strings,
arrays become lists, NaN and infinities become null (JSON has no NaN). Each decoded message also
carries its header as `_sysid`, `_compid`, `_seq`.
"""
import json
import math

from pymavlink.dialects.v20 import development as mavlink   # common, and PX4's standard-mode messages

from .frames import MESSAGE_IDS, STX_V2

try:
    import orjson       # 7x faster than json.dumps on float-heavy messages; NaN -> null for free
except ImportError:     # pragma: no cover - a venv installed before orjson became a dependency
    orjson = None

JSON_TYPES = {"float": "number", "double": "number", "char": "string"}
HEADER_FIELDS = ("_sysid", "_compid", "_seq")


class _Layout:
    """Where each declared field sits in the flat tuple of the wire-order struct."""

    def __init__(self, cls):
        self.name = cls.msgname
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        wire = {}
        i = 0
        for name, length in zip(cls.ordered_fieldnames, cls.array_lengths):
            is_char = types[name] == "char"
            count = 1 if (length == 0 or is_char) else length
            wire[name] = (i, count, length > 0 and not is_char, is_char)
            i += count
        self.slots = [(name, *wire[name]) for name in cls.fieldnames]


_layouts = {}


def _layout(msg_id):
    layout = _layouts.get(msg_id)
    if layout is None:
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is None:
            return None
        layout = _layouts[msg_id] = _Layout(cls)
    return layout


def _unpack(frame):
    if frame[0] == STX_V2:
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        start, seq, sysid, compid = 10, frame[4], frame[5], frame[6]
    else:
        msg_id = frame[5]
        start, seq, sysid, compid = 6, frame[2], frame[3], frame[4]
    layout = _layout(msg_id)
    if layout is None:
        return None
    length = frame[1]
    body = frame[start:start + length]
    if length < layout.size:
        body += bytes(layout.size - length)        # MAVLink 2 trims trailing zeros
    elif length > layout.size:
        body = body[:layout.size]
    return layout, (sysid, compid, seq), layout.unpacker.unpack(body)


def decode_fields(frame):
    """(message name, {field: value}) of a whole frame, or None for a message id outside the dialect."""
    unpacked = _unpack(frame)
    if unpacked is None:
        return None
    layout, (sysid, compid, seq), flat = unpacked
    return layout.name, _fields(layout, sysid, compid, seq, flat)


def _fields(layout, sysid, compid, seq, flat):
    fields = {"_sysid": sysid, "_compid": compid, "_seq": seq}
    for name, i, count, is_array, is_char in layout.slots:
        if is_array:
            fields[name] = list(flat[i:i + count])
        elif is_char:
            fields[name] = flat[i].split(b"\0", 1)[0].decode("utf-8", "replace")
        else:
            fields[name] = flat[i]
    return fields


def to_json(fields) -> bytes:
    if orjson is not None:
        return orjson.dumps(fields)
    try:
        return json.dumps(fields, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:
        return json.dumps(_finite(fields), separators=(",", ":")).encode()


def _finite(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def json_schema(msg_name) -> bytes:
    """JSON Schema of one message type: field types, units and enums from the MAVLink definition."""
    cls = mavlink.mavlink_map[MESSAGE_IDS[msg_name]]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    enums = getattr(cls, "fieldenums_by_name", {}) or {}
    props = {name: {"type": "integer", "description": "MAVLink header"} for name in HEADER_FIELDS}
    for name, ctype in zip(cls.fieldnames, cls.fieldtypes):
        scalar = {"type": JSON_TYPES.get(ctype, "integer")}
        notes = [ctype]
        if name in units:
            notes.append(f"unit {units[name]}")
        if name in enums:
            notes.append(f"enum {enums[name]}")
        if lengths.get(name) and ctype != "char":
            prop = {"type": "array", "items": scalar, "maxItems": lengths[name]}
        else:
            prop = dict(scalar)
        if scalar["type"] == "number":        # NaN and infinities are written as null
            if prop["type"] == "array":
                prop["items"] = {"type": ["number", "null"]}
            else:
                prop["type"] = ["number", "null"]
        prop["description"] = ", ".join(notes)
        props[name] = prop
    schema = {"title": f"mavlink.common.{msg_name}", "type": "object", "properties": props,
              "description": f"MAVLink message {msg_name} (id {cls.id})"}
    return json.dumps(schema).encode()

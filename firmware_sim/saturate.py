"""Fields saturated to their wire types, so nothing a peer makes the autopilot say can fail to pack.

A counter past 65535 in a uint16 field, a huge coordinate in an int32, NaN in an integer field: the
message goes out with the nearest value the type holds (counters saturate at their maximum, as
PX4's do; NaN in an integer becomes 0), instead of raising struct.error out of the stream that
built it. Messages that pack as they are never come here (links.Framer tries them first).
"""
import math

_INT_RANGES = {
    "int8_t": (-(1 << 7), (1 << 7) - 1), "uint8_t": (0, (1 << 8) - 1),
    "int16_t": (-(1 << 15), (1 << 15) - 1), "uint16_t": (0, (1 << 16) - 1),
    "int32_t": (-(1 << 31), (1 << 31) - 1), "uint32_t": (0, (1 << 32) - 1),
    "int64_t": (-(1 << 63), (1 << 63) - 1), "uint64_t": (0, (1 << 64) - 1),
    "uint8_t_mavlink_version": (0, 255),
}
FLOAT32_MAX = 3.4028234663852886e38


def _int(value, low, high):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return 0
    if math.isnan(value):
        return 0
    if value <= low:
        return low
    if value >= high:
        return high
    return int(round(value))


def _float(value, limit):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return 0.0
    if math.isfinite(value) and abs(value) > limit:
        return math.copysign(limit, value)
    return value


def _one(value, kind):
    limits = _INT_RANGES.get(kind)
    if limits is not None:
        return _int(value, *limits)
    if kind == "float":
        return _float(value, FLOAT32_MAX)
    if kind == "double":
        return _float(value, math.inf)
    return value


def saturate(msg) -> list:
    """Bring every field of a pymavlink message into its wire type's range, in place; returns the
    names of the fields it changed."""
    changed = []
    for name, kind, length in zip(msg.fieldnames, msg.fieldtypes, msg.array_lengths):
        if kind == "char":
            continue
        value = getattr(msg, name)
        if length:
            fixed = [_one(v, kind) for v in list(value)[:length]]
            fixed += [0] * (length - len(fixed))
        else:
            fixed = _one(value, kind)
        if fixed != value and not (isinstance(value, float) and math.isnan(value) and kind in ("float", "double")):
            setattr(msg, name, fixed)
            changed.append(name)
    return changed

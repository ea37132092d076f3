"""PX4 flight modes: custom_mode = (main << 16) | (sub << 24) (reference mavlink-clients.md 3.4)."""
from enum import IntEnum


class Main(IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class PosctlSub(IntEnum):
    POSCTL = 0
    ORBIT = 1


class AutoSub(IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8
    PRECLAND = 9


# Our modes by name -> (main, sub). DESIGN section 2's list.
MODES = {
    "MANUAL": (Main.MANUAL, 0),
    "POSCTL": (Main.POSCTL, 0),
    "POSCTL.ORBIT": (Main.POSCTL, PosctlSub.ORBIT),        # DO_ORBIT (PX4's Orbit mode)
    "AUTO.TAKEOFF": (Main.AUTO, AutoSub.TAKEOFF),
    "AUTO.LOITER": (Main.AUTO, AutoSub.LOITER),
    "AUTO.MISSION": (Main.AUTO, AutoSub.MISSION),
    "AUTO.RTL": (Main.AUTO, AutoSub.RTL),
    "AUTO.LAND": (Main.AUTO, AutoSub.LAND),
    "AUTO.FOLLOW_TARGET": (Main.AUTO, AutoSub.FOLLOW_TARGET),
    "AUTO.PRECLAND": (Main.AUTO, AutoSub.PRECLAND),
    "OFFBOARD": (Main.OFFBOARD, 0),
}
ROVER_MODES = ("MANUAL", "POSCTL", "AUTO.LOITER", "AUTO.MISSION", "AUTO.RTL", "AUTO.FOLLOW_TARGET", "OFFBOARD")
HELI_MODES = tuple(MODES)


def encode(name: str) -> int:
    main, sub = MODES[name]
    return (int(main) << 16) | (int(sub) << 24)


def decode(main: int, sub: int) -> str | None:
    """Mode name for a (main, sub) pair, or None if we do not know it. AUTO with sub 0 is unknown."""
    for name, (m, s) in MODES.items():
        if m == main and (s == sub or (m not in (Main.AUTO, Main.POSCTL) and sub == 0)):
            return name
    return None


def decode_custom_mode(custom_mode: int) -> str | None:
    return decode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

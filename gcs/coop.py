"""Cooperative-mission files: which vehicles take part, in which roles, the world's objects (towers,
warehouses) and the application's parameters. JSON, validated on load; a bad file raises
MissionFileError naming the field.

    {
      "name": "cell-tower maintenance",
      "application": "cell_tower" | "chemical_leak" | "moving_landing" | "deck_landing",
      "vehicles": {"ugv": {"kind": "rover", "index": 0}, "heli": {"kind": "heli", "index": 1}},
      "objects": [{"name": "tower1", "kind": "tower", "north_m": 40, "east_m": 0, "height_m": 15}],
      "ugv_plan": "ugv_samples.plan",          (chemical_leak: the UGV's sampling route, relative path)
      "parameters": {...}                      (per application, defaults below)
    }
"""
import json
import math
import os
from dataclasses import dataclass, field

APPLICATIONS = {
    "chemical_leak": {"follow_height_m": 3.0, "follow_max_distance_m": 4.0, "sample_dwell_s": 5.0,
                      "takeoff_alt_m": 3.0},
    "cell_tower": {"cruise_alt_m": 8.0, "inspect_radius_m": 6.0, "inspect_turns": 1.0,
                   "inspect_speed_m_s": 2.5, "meet_point_ned": [20.0, 0.0], "recharge_to": 0.98,
                   "land_max_error_m": 0.3, "approach_height_m": 4.0, "ugv_speed_m_s": 2.0,
                   "battery_low": 0.25},
    "moving_landing": {"ugv_speed_m_s": 1.0, "ugv_distance_m": 80.0, "approach_height_m": 4.0,
                       "land_max_error_m": 0.4, "takeoff_alt_m": 5.0},
    "deck_landing": {"takeoff_alt_m": 5.0, "offset_ned": [8.0, 6.0], "approach_height_m": 4.0,
                     "land_max_error_m": 0.3},
}
# What each parameter may be: (lowest, highest), inclusive; a pair of numbers (north, east) within
# POINT_LIMIT_M of home for the *_ned points. Outside, the mission is impossible (a UGV driving at a
# negative speed, a helicopter recharged to 150 %), and the file is refused before anything flies.
RANGES = {
    "follow_height_m": (1.0, 50.0), "follow_max_distance_m": (0.5, 100.0), "sample_dwell_s": (0.0, 600.0),
    "takeoff_alt_m": (1.0, 100.0), "cruise_alt_m": (2.0, 100.0), "inspect_radius_m": (1.0, 50.0),
    "inspect_turns": (0.1, 20.0), "inspect_speed_m_s": (0.1, 12.0), "recharge_to": (0.05, 1.0),
    "land_max_error_m": (0.05, 5.0), "approach_height_m": (1.0, 30.0), "ugv_speed_m_s": (0.1, 5.0),
    "battery_low": (0.0, 0.95), "ugv_distance_m": (1.0, 1000.0),
}
POINT_LIMIT_M = 1000.0
ROLES = {app: ("ugv", "heli") for app in APPLICATIONS}
KINDS = ("rover", "heli")


class MissionFileError(ValueError):
    pass


@dataclass
class Role:
    name: str
    kind: str
    index: int

    @property
    def sysid(self):
        return self.index + 1


@dataclass
class WorldObject:
    name: str
    kind: str
    north_m: float
    east_m: float
    height_m: float
    radius_m: float = 1.0


@dataclass
class CoopMission:
    name: str
    application: str
    roles: dict
    objects: list = field(default_factory=list)
    params: dict = field(default_factory=dict)
    ugv_plan: str | None = None
    path: str = ""

    def object(self, name):
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise MissionFileError(f"{self.path}: no object named {name!r}")

    def kinds_in_order(self):
        return [r.kind for r in sorted(self.roles.values(), key=lambda r: r.index)]


def _require(doc, key, kind, where):
    if key not in doc:
        raise MissionFileError(f"{where}: missing field '{key}'")
    value = doc[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise MissionFileError(f"{where}.{key}: expected {kind.__name__}, got {value!r}")
    return value


def _number(value, where):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MissionFileError(f"{where}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise MissionFileError(f"{where}: {value} is not a finite number")
    return float(value)


def _check_point(point, where):
    north, east = (_number(v, where) for v in point)
    if math.hypot(north, east) > POINT_LIMIT_M:
        raise MissionFileError(f"{where}: ({north}, {east}) is more than {POINT_LIMIT_M:.0f} m from home")


def _check_range(key, value, where):
    if isinstance(value, list):
        if len(value) != 2:
            raise MissionFileError(f"{where}: expected [north_m, east_m], got {value!r}")
        _check_point(value, where)
        return
    lo, hi = RANGES[key]
    if not lo <= _number(value, where) <= hi:
        raise MissionFileError(f"{where}: {value} outside {lo:g}..{hi:g}")


def load(path) -> CoopMission:
    try:
        with open(path) as f:
            doc = json.load(f)
    except OSError as exc:
        raise MissionFileError(f"{path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise MissionFileError(f"{path}: expected a JSON object")
    app = _require(doc, "application", str, path)
    if app not in APPLICATIONS:
        raise MissionFileError(f"{path}.application: {app!r} is not one of {', '.join(APPLICATIONS)}")
    roles = {}
    vehicles = _require(doc, "vehicles", dict, path)
    for role in ROLES[app]:
        spec = vehicles.get(role)
        if not isinstance(spec, dict):
            raise MissionFileError(f"{path}.vehicles: missing role '{role}'")
        kind = _require(spec, "kind", str, f"{path}.vehicles.{role}")
        if kind not in KINDS:
            raise MissionFileError(f"{path}.vehicles.{role}.kind: {kind!r} is not one of {', '.join(KINDS)}")
        index = _require(spec, "index", int, f"{path}.vehicles.{role}")
        if not 0 <= index < 16:
            raise MissionFileError(f"{path}.vehicles.{role}.index: {index} outside 0..15")
        roles[role] = Role(role, kind, index)
    if sorted(r.index for r in roles.values()) != list(range(len(roles))):
        raise MissionFileError(f"{path}.vehicles: indices must be 0..{len(roles) - 1}, each once")
    objects = []
    for i, raw in enumerate(doc.get("objects", [])):
        where = f"{path}.objects[{i}]"
        if not isinstance(raw, dict):
            raise MissionFileError(f"{where}: expected an object")
        obj = WorldObject(_require(raw, "name", str, where), _require(raw, "kind", str, where),
                          _require(raw, "north_m", float, where), _require(raw, "east_m", float, where),
                          _require(raw, "height_m", float, where), _number(raw.get("radius_m", 1.0), f"{where}.radius_m"))
        _check_point((obj.north_m, obj.east_m), f"{where}: north_m, east_m")
        if not 0.0 <= obj.height_m <= 300.0:
            raise MissionFileError(f"{where}.height_m: {obj.height_m} outside 0..300 m")
        if not 0.0 < obj.radius_m <= 100.0:
            raise MissionFileError(f"{where}.radius_m: {obj.radius_m} outside (0, 100] m")
        objects.append(obj)
    params = dict(APPLICATIONS[app])
    for key, value in (doc.get("parameters") or {}).items():
        if key not in params:
            raise MissionFileError(f"{path}.parameters.{key}: unknown parameter for {app} "
                                   f"(known: {', '.join(params)})")
        if type(value) is not type(params[key]) and not (isinstance(params[key], float) and isinstance(value, int)):
            raise MissionFileError(f"{path}.parameters.{key}: expected {type(params[key]).__name__}")
        params[key] = value
    for key, value in params.items():
        _check_range(key, value, f"{path}.parameters.{key}")
    if app == "cell_tower" and params["battery_low"] >= params["recharge_to"]:
        raise MissionFileError(f"{path}.parameters.battery_low: {params['battery_low']} must be below "
                               f"recharge_to {params['recharge_to']}")
    ugv_plan = doc.get("ugv_plan")
    if ugv_plan is not None:
        ugv_plan = os.path.join(os.path.dirname(os.path.abspath(path)), ugv_plan)
        if not os.path.exists(ugv_plan):
            raise MissionFileError(f"{path}.ugv_plan: file {ugv_plan} not found")
    elif app == "chemical_leak":
        raise MissionFileError(f"{path}: missing field 'ugv_plan' (the UGV's sampling route)")
    if app == "cell_tower":
        towers = [o for o in objects if o.kind == "tower"]
        if len(towers) < 2:
            raise MissionFileError(f"{path}.objects: cell_tower needs two objects of kind 'tower'")
    return CoopMission(doc.get("name", app), app, roles, objects, params, ugv_plan, str(path))

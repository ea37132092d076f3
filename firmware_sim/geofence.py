"""Geofence (PX4's navigator geofence): the distance limits from home (GF_MAX_HOR_DIST, GF_MAX_VER_DIST,
0 = off) and the uploaded fence (the mission store's MAV_MISSION_TYPE_FENCE list: inclusion and
exclusion polygons and circles), checked against the estimated position.

As PX4: inside the fence means inside at least one inclusion shape (when there is one) and inside
no exclusion shape. The shapes are projected into the estimator's local frame once per uploaded
fence; the containment is checked at CHECK_INTERVAL_S of simulated time, not every cycle.
"""
import math

from pymavlink.dialects.v20 import common as mavlink

C = mavlink
CHECK_INTERVAL_S = 0.2          # 5 Hz: a vehicle at 12 m/s moves 2.4 m between checks
POLYGONS = {C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
CIRCLES = {C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True, C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}


def fence_shapes(items, frame):
    """[(inclusion, kind, geometry)] of fence items in the frame's (north, east) metres: a polygon's
    vertices (its first item's param1 counts them), or a circle's (centre, radius). A polygon whose
    count does not match its items is skipped (PX4 refuses such an upload; the store is not ours)."""
    shapes, i = [], 0
    while i < len(items):
        item = items[i]
        if item.command in POLYGONS:
            count = int(item.param1) if math.isfinite(item.param1) else 0
            vertices = items[i:i + count]
            if count >= 3 and len(vertices) == count and all(v.command == item.command for v in vertices):
                points = [tuple(frame.to_ned(v.lat_deg, v.lon_deg, 0.0)[:2]) for v in vertices]
                shapes.append((POLYGONS[item.command], "polygon", points))
                i += count
                continue
        elif item.command in CIRCLES and item.param1 > 0:
            centre = tuple(frame.to_ned(item.lat_deg, item.lon_deg, 0.0)[:2])
            shapes.append((CIRCLES[item.command], "circle", (centre, item.param1)))
        i += 1
    return shapes


def _in_polygon(points, north, east):
    """Ray casting along +east."""
    inside = False
    n_prev, e_prev = points[-1]
    for n, e in points:
        if (n > north) != (n_prev > north):
            e_cross = e + (north - n) * (e_prev - e) / (n_prev - n)
            if east < e_cross:
                inside = not inside
        n_prev, e_prev = n, e
    return inside


def _contains(kind, geometry, north, east):
    if kind == "polygon":
        return _in_polygon(geometry, north, east)
    (cn, ce), radius = geometry
    return math.hypot(north - cn, east - ce) <= radius


def inside_fence(shapes, north, east):
    has_inclusion = inside_inclusion = False
    for inclusion, kind, geometry in shapes:
        hit = _contains(kind, geometry, north, east)
        if inclusion:
            has_inclusion = True
            inside_inclusion = inside_inclusion or hit
        elif hit:
            return False
    return inside_inclusion or not has_inclusion


class Geofence:
    def __init__(self, state, estimator, params, missions):
        self.state = state
        self.est = estimator
        self.p = params
        self.missions = missions
        self._items = self._frame = None
        self._shapes = []
        self._next_check_s = -math.inf
        self.breach = None             # why the vehicle is outside its fence, or None
        self.outside_uploaded = False  # outside the uploaded fence (the arming check)

    def check(self, now_s):
        """The breach (a reason) or None, recomputed at most every CHECK_INTERVAL_S."""
        if now_s >= self._next_check_s:
            self._next_check_s = now_s + CHECK_INTERVAL_S
            self.breach = self._evaluate()
        return self.breach

    def _evaluate(self):
        e = self.est
        self.outside_uploaded = False
        if e.frame is None or not e.position_ok:
            return None
        north, east, down = e.pos
        shapes = self._current_shapes()
        if shapes and not inside_fence(shapes, north, east):
            self.outside_uploaded = True
            return "outside the uploaded fence"
        home = self.state.home
        if home is None:
            return None
        hor_max, ver_max = self.p["GF_MAX_HOR_DIST"], self.p["GF_MAX_VER_DIST"]
        hor = math.hypot(north - home.ned[0], east - home.ned[1])
        if 0 < hor_max < hor:
            return f"{hor:.0f} m from home (GF_MAX_HOR_DIST {hor_max:.0f} m)"
        above = home.ned[2] - down
        if 0 < ver_max < above:
            return f"{above:.0f} m above home (GF_MAX_VER_DIST {ver_max:.0f} m)"
        return None

    def _current_shapes(self):
        items = self.missions.lists[C.MAV_MISSION_TYPE_FENCE]
        if items is not self._items or self.est.frame is not self._frame:   # a new upload (a new list)
            self._items, self._frame = items, self.est.frame
            self._shapes = fence_shapes(items, self._frame)
        return self._shapes

"""Commands only a helicopter answers: take off, land, orbit. Each returns a MAV_RESULT or
(MAV_RESULT, reason); the command service sends the ACK and the reason as STATUSTEXT."""
import math

from pymavlink.dialects.v20 import common as mavlink

C = mavlink
ACCEPTED, DENIED, TEMPORARILY_REJECTED = C.MAV_RESULT_ACCEPTED, C.MAV_RESULT_DENIED, C.MAV_RESULT_TEMPORARILY_REJECTED
MAX_TAKEOFF_ALT_M = 120.0


def takeoff_altitude_above_home(p7, home_amsl, default):
    """NAV_TAKEOFF param 7 as the clients send it (reference mavlink-clients.md 1.1): NaN -> the
    MIS_TAKEOFF_ALT parameter (MAVSDK); >= home - 1 m -> AMSL (QGC); otherwise relative (MAVProxy)."""
    if p7 is None or not math.isfinite(p7):
        return default
    if p7 >= home_amsl - 1.0:
        return p7 - home_amsl
    return p7


def heli_commands(ap, service):
    def takeoff(c):
        """Armed: take off now. Disarmed (QGroundControl's takeoff button arms only after the ACK): the
        vehicle switches to AUTO.TAKEOFF and takes off once armed, as PX4 does, if it could arm."""
        if ap.state.armed and not ap.guidance.landed:
            return DENIED, "Takeoff denied: already flying"
        if not ap.state.armed:
            reason = ap.commander.prearm_failure()
            if reason:
                return DENIED, f"Takeoff denied: {reason}"
        home = ap.state.home
        if home is None:
            return TEMPORARILY_REJECTED, "Takeoff denied: no home position yet"
        alt = takeoff_altitude_above_home(c.alt_m, home.alt_m, ap.params["MIS_TAKEOFF_ALT"])
        if not 0.5 <= alt <= MAX_TAKEOFF_ALT_M:
            return DENIED, f"Takeoff denied: altitude {alt:.1f} m above home outside 0.5..{MAX_TAKEOFF_ALT_M:.0f} m"
        reason = ap.commander.set_mode("AUTO.TAKEOFF")
        if reason:
            return DENIED, reason
        ap.navigator.takeoff_down = home.ned[2] - alt
        return ACCEPTED

    def land(c):
        if ap.guidance.landed:
            return ACCEPTED         # on the ground already: nothing to do (PX4 accepts it)
        return service.mode("AUTO.LAND")

    def orbit(c):
        """DO_ORBIT: p1 radius (m, sign = direction), p2 tangential speed, x/y centre (NaN = here), z the
        altitude (AMSL, or above home in a relative frame; NaN = here). PX4's Orbit mode flies it."""
        if ap.guidance.landed:
            return DENIED, "Orbit denied: not flying"
        radius = c.p(1, 10.0)
        if not 1.0 <= abs(radius) <= 500.0:
            return DENIED, f"Orbit denied: radius {radius:.1f} m outside 1..500 m"
        speed = c.p(2, ap.params["MPC_XY_CRUISE"])
        if abs(speed) > ap.params["MPC_XY_VEL_MAX"]:
            return DENIED, "Orbit denied: speed above MPC_XY_VEL_MAX"
        here = ap.est.geodetic()
        lat = c.lat_deg if math.isfinite(c.lat_deg) else here[0]
        lon = c.lon_deg if math.isfinite(c.lon_deg) else here[1]
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED, "Orbit denied: invalid centre"
        alt, home = here[2], ap.state.home
        if math.isfinite(c.alt_m):
            # Above home in a relative frame, unless it can only be AMSL (MAVSDK sends its absolute
            # altitude whatever the frame says: the takeoff rule, takeoff_altitude_above_home).
            relative = c.frame in (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            alt = c.alt_m + home.alt_m if relative and home and c.alt_m < home.alt_m - 1.0 else c.alt_m
        if home and not 0.5 <= alt - home.alt_m <= MAX_TAKEOFF_ALT_M:
            return DENIED, f"Orbit denied: altitude {alt - home.alt_m:.1f} m above home outside 0.5..{MAX_TAKEOFF_ALT_M:.0f} m"
        centre = ap.est.frame.to_ned(lat, lon, alt)
        reason = ap.commander.set_mode("POSCTL.ORBIT")
        if reason:
            return DENIED, reason
        ap.navigator.start_orbit((centre[0], centre[1]), abs(radius), math.copysign(abs(speed), radius), centre[2])
        return ACCEPTED

    def condition_yaw(c):
        heading = c.p(1)
        if not math.isfinite(heading):
            return DENIED, "Yaw command denied: invalid heading"
        yaw = math.radians(heading)
        if c.p(4, 0) >= 0.5:
            yaw = ap.est.euler[2] + yaw * (1 if c.p(3, 1) >= 0 else -1)
        ap.navigator.hold_yaw = yaw
        return ACCEPTED

    return {C.MAV_CMD_NAV_TAKEOFF: takeoff, C.MAV_CMD_NAV_LAND: land, C.MAV_CMD_DO_ORBIT: orbit,
            C.MAV_CMD_CONDITION_YAW: condition_yaw}

"""Offboard setpoints as PX4's MAVLink receiver reads them: SET_POSITION_TARGET_LOCAL_NED and
_GLOBAL_INT (frames, type_mask) and SET_ATTITUDE_TARGET, turned into one Offboard record in NED that
the navigator's OFFBOARD mode flies. A message it cannot fly is refused with a reason, said once per
OFFBOARD_REFUSAL_REPEAT_S so a refused 20 Hz stream does not flood the GCS.
"""
import math
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from .frames import quat_to_euler

C = mavlink
OFFBOARD_REFUSAL_REPEAT_S = 5.0   # wall clock: a refused setpoint stream says why once per this
BODY_FRAMES = (C.MAV_FRAME_BODY_NED, C.MAV_FRAME_BODY_OFFSET_NED, C.MAV_FRAME_BODY_FRD)
LOCAL_FRAMES = (C.MAV_FRAME_LOCAL_NED, C.MAV_FRAME_LOCAL_OFFSET_NED) + BODY_FRAMES
POS_IGNORE, VEL_IGNORE, YAW_IGNORE, YAW_RATE_IGNORE = 0b111, 0b111000, 1 << 10, 1 << 11
ATT_THRUST_BODY, ATT_THRUST_IGNORE, ATT_IGNORE = 1 << 5, 1 << 6, 1 << 7


class Offboard(NamedTuple):
    """The last offboard setpoint (navigator.offboard), in NED: kind "position", "velocity" or
    "attitude"; position / velocity (m, m/s), yaw (rad) and yaw_rate (rad/s) may be None; attitude
    (roll, pitch, yaw) or body_rates (p, q, r) with thrust (0..1, None: hold the altitude)."""
    kind: str
    position: tuple | None = None
    velocity: tuple | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    attitude: tuple | None = None
    body_rates: tuple | None = None
    thrust: float | None = None


class OffboardInput:
    """Reads offboard messages against the estimate `est` (position, heading, frame) and `state`'s home;
    `can_fly`: a helicopter (attitude setpoints) or a ground rover (position and velocity only)."""

    def __init__(self, est, state, clock, can_fly):
        self.est, self.state, self.clock, self.can_fly = est, state, clock, can_fly
        self._said = {}             # refusal text -> wall time it was last said

    def read(self, msg):
        """(Offboard, None) for a SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT or SET_ATTITUDE_TARGET to
        fly (it also counts as a fresh setpoint for OFFBOARD's entry and loss), else (None, the reason
        to say, or None when nothing is to be said: it is said once per OFFBOARD_REFUSAL_REPEAT_S)."""
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            target, reason = self._attitude_target(msg)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            target, reason = self._global_target(msg)
        else:
            target, reason = self._local_target(msg)
        if reason is not None:
            now = self.clock.wall()
            if now - self._said.get(reason, -math.inf) < OFFBOARD_REFUSAL_REPEAT_S:
                reason = None
            else:
                self._said[reason] = now
        return target, reason

    def _position_target(self, msg, pos):
        """The velocity, yaw and yaw rate of a SET_POSITION_TARGET_* (NED velocity), with pos."""
        mask = msg.type_mask
        vel = (msg.vx, msg.vy, msg.vz) if not mask & VEL_IGNORE else None
        if pos is None and vel is None:
            return None, f"{msg.get_type()} refused: neither position nor velocity given (type_mask {mask})"
        if not all(math.isfinite(v) for v in (pos or ()) + (vel or ())):
            return None, f"{msg.get_type()} refused: a position or velocity is not finite"
        yaw = msg.yaw if not mask & YAW_IGNORE and math.isfinite(msg.yaw) else None
        yaw_rate = msg.yaw_rate if not mask & YAW_RATE_IGNORE and math.isfinite(msg.yaw_rate) else None
        if pos is not None:
            return Offboard("position", tuple(pos), vel, yaw, yaw_rate), None
        return Offboard("velocity", None, vel, yaw, yaw_rate), None

    def _global_target(self, msg):
        if self.est.frame is None:
            return None, None                   # no position yet: nothing to say, the stream goes on
        use_pos = not msg.type_mask & POS_IGNORE
        alt = msg.alt + (self.state.home.alt_m if self.state.home and msg.coordinate_frame in
                         (C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) else 0.0)
        pos = self.est.frame.to_ned(msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt) if use_pos else None
        return self._position_target(msg, tuple(pos) if pos is not None else None)

    def _local_target(self, msg):
        """LOCAL_NED and LOCAL_OFFSET_NED as given (the offset from where the vehicle is). The body
        frames as PX4 reads them: BODY_NED (8), BODY_OFFSET_NED (9) and BODY_FRD (12) velocities are
        forward / right / down, turned to NED by the current heading (the vertical stays vertical);
        BODY_OFFSET_NED and BODY_FRD positions are such offsets from where the vehicle is, BODY_NED
        positions are local NED (MAVLink: "same as LOCAL_NED for positions"). Yaw is a heading (NED);
        yaw_rate turns it when its ignore bit is clear."""
        frame = msg.coordinate_frame
        if frame not in LOCAL_FRAMES:
            return None, f"SET_POSITION_TARGET_LOCAL_NED refused: frame {frame} unsupported " \
                         f"(LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD)"
        use_pos = not msg.type_mask & POS_IGNORE
        pos = (msg.x, msg.y, msg.z) if use_pos else None
        target, reason = self._position_target(msg, pos)
        if target is None:
            return target, reason
        here = self.est.pos
        if frame in BODY_FRAMES:
            yaw = self.est.euler[2]
            cy, sy = math.cos(yaw), math.sin(yaw)
            if target.velocity is not None:
                f, r, d = target.velocity
                target = target._replace(velocity=(cy * f - sy * r, sy * f + cy * r, d))
            if pos is not None and frame != C.MAV_FRAME_BODY_NED:
                f, r, d = pos
                pos = (here[0] + cy * f - sy * r, here[1] + sy * f + cy * r, here[2] + d)
        elif pos is not None and frame == C.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = tuple(here[i] + pos[i] for i in range(3))
        return (target._replace(position=tuple(pos)) if pos is not None else target), None

    def _attitude_target(self, msg):
        """SET_ATTITUDE_TARGET as PX4 reads it: the attitude (q) unless type_mask bit 7 ignores it, else
        the body rates if neither the roll nor the pitch rate is ignored (an ignored yaw rate is 0);
        the thrust (0..1) unless bit 6 ignores it (then the altitude loop holds the altitude)."""
        if not self.can_fly:
            return None, "SET_ATTITUDE_TARGET refused: a ground rover takes position or velocity setpoints only"
        mask = msg.type_mask
        thrust = None
        if mask & ATT_THRUST_BODY:
            body = getattr(msg, "thrust_body", None)
            if body is None or not math.isfinite(body[2]):
                return None, "SET_ATTITUDE_TARGET refused: thrust_body is not supported, send thrust"
            thrust = -body[2]
        elif not mask & ATT_THRUST_IGNORE:
            thrust = msg.thrust
        if thrust is not None and not math.isfinite(thrust):
            return None, "SET_ATTITUDE_TARGET refused: thrust is not finite"
        if not mask & ATT_IGNORE:
            q = [float(v) for v in msg.q]
            norm = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else 0.0
            if not 0.5 < norm < 1.5:
                return None, "SET_ATTITUDE_TARGET refused: q is not a unit quaternion"
            return Offboard("attitude", attitude=quat_to_euler([v / norm for v in q]), thrust=thrust), None
        if not mask & (C.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | C.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE):
            rates = (msg.body_roll_rate, msg.body_pitch_rate,
                     0.0 if mask & C.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else msg.body_yaw_rate)
            if not all(math.isfinite(v) for v in rates):
                return None, "SET_ATTITUDE_TARGET refused: a body rate is not finite"
            return Offboard("attitude", body_rates=tuple(float(v) for v in rates), thrust=thrust), None
        return None, f"SET_ATTITUDE_TARGET refused: neither attitude nor roll and pitch rates given (type_mask {mask})"

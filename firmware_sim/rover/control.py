"""Skid-steer rover control: line-of-sight (pure-pursuit) guidance on straight tracks, a speed loop
and a heading -> yaw-rate loop, and a mixer from force and moment to the four thrusters, every
50 Hz cycle (compiled: firmware_sim/c/rover_control.c; this class holds their state, gains and
setpoint and runs them one cycle at a time on the simulator link).

The loops work in forces, with the identified vehicle model (UGV_* params) as feed-forward: this
plant balances Coulomb drag at u ~ 0.42 for any speed, so a cruise-throttle feed-forward is wrong
for it (reference vehicle-dynamics.md 6.4); u_ff = F^-1(mu m g/4 + m a/4) is right.

  track     pure pursuit: heading to a lookahead point on origin -> target (PP_LOOKAHD_*), speed
            limited for a stop (v^2 = 2 a d, with a margin) or slowed ahead of a pass-through corner;
            within a metre of a stop target the heading is frozen along the track
  velocity  heading and speed of the velocity; hold: stop (a reversible vehicle turns to its yaw)
  loops     speed: slew-limited set-point (RO_ACCEL_LIM / RO_DECEL_LIM) -> PI with the ramp as
            feed-forward -> force + Coulomb drag; heading -> sqrt-limited yaw-rate set-point ->
            PI -> yaw moment + the skid's resistance; turn first (RD_TRANS_DRV_TRN), then drive
  mixer     force and moment -> left / right thrust -> u through the thrust curve with the
            back-EMF roll-off and the deadband
"""
import math

import numpy as np

from .. import kernels

_KIND = {name: kernels.layout(f"RSP_{name.upper()}") for name in ("idle", "hold", "track", "velocity", "manual")}
_SP = {name: kernels.layout(f"RSP_{name}") for name in (
    "KIND", "TARGET_VALID", "TARGET_N", "TARGET_E", "ORIGIN_VALID", "ORIGIN_N", "ORIGIN_E", "SPEED", "STOP",
    "NEXT_VALID", "NEXT_N", "NEXT_E", "YAW_VALID", "YAW", "VEL_VALID", "VEL_N", "VEL_E", "THROTTLE", "STEER")}
# The compiled loops' gains (kernels.h RG_*) from these parameters.
_GAINS = {"RO_SPEED_LIM": "RG_SPEED_LIM", "RO_ACCEL_LIM": "RG_ACCEL_LIM", "RO_DECEL_LIM": "RG_DECEL_LIM",
          "RO_YAW_RATE_LIM": "RG_YAW_RATE_LIM_DEG", "RO_YAW_ACCEL_LIM": "RG_YAW_ACCEL_LIM_DEG",
          "RO_YAW_P": "RG_YAW_P", "RO_YAW_RATE_P": "RG_YAW_RATE_P", "RO_YAW_RATE_I": "RG_YAW_RATE_I",
          "RO_SPEED_P": "RG_SPEED_P", "RO_SPEED_I": "RG_SPEED_I", "PP_LOOKAHD_GAIN": "RG_LOOKAHD_GAIN",
          "PP_LOOKAHD_MIN": "RG_LOOKAHD_MIN", "PP_LOOKAHD_MAX": "RG_LOOKAHD_MAX",
          "RD_TRANS_DRV_TRN": "RG_TRANS_DRV_TRN_DEG", "RD_WHEEL_TRACK": "RG_WHEEL_TRACK", "UGV_MASS": "RG_MASS",
          "UGV_YAW_INERTIA": "RG_YAW_INERTIA", "UGV_WHEELBASE": "RG_WHEELBASE", "UGV_DRAG_MU": "RG_DRAG_MU",
          "UGV_THR_A": "RG_THR_A", "UGV_THR_B": "RG_THR_B", "UGV_THR_C": "RG_THR_C",
          "UGV_TOP_SPEED": "RG_TOP_SPEED", "UGV_REVERSIBLE": "RG_REVERSIBLE"}
_GAIN_INDEX = {name: kernels.layout(rg) for name, rg in _GAINS.items()}
assert len(_GAINS) == kernels.RG_N
_STATE_NONE = [kernels.layout(n) for n in ("R_SPEED_PREV", "R_YAW_PREV", "R_HOLD_YAW", "R_FINAL_HEADING")]
_NONE2 = (0.0, 0.0)
assert list(_SP.values()) == list(range(kernels.RSP_N))      # set_setpoint writes them in this order


class RoverController:
    def __init__(self, params):
        self.p = params.values      # the live dict
        self.s = np.zeros(kernels.R_N)            # the loops' state (kernels.h R_*)
        self.g = np.zeros(kernels.RG_N)           # their gains (RG_*)
        self.sp = np.zeros(kernels.RSP_N)         # the setpoint they fly (RSP_*)
        self._sp_written = None                   # the Setpoint self.sp holds
        self.out = np.zeros(4)
        self.s_ptr, self.g_ptr = kernels.pointer(self.s), kernels.pointer(self.g)
        self.sp_ptr, self.out_ptr = kernels.pointer(self.sp), kernels.pointer(self.out)
        self.outputs = [0.0] * 16
        self.cycle = 0                 # control cycles run (the navigator's cadence counts them)
        self.reset()
        self.load_gains()
        listeners = getattr(params, "listeners", None)
        if listeners is not None:
            listeners.append(lambda name, value: self.load_gains() if name in _GAINS else None)

    def load_gains(self):
        p, g = self.p, self.g
        for name, index in _GAIN_INDEX.items():
            g[index] = p[name]

    def reset(self):
        self.s[:] = 0.0
        self.s[_STATE_NONE] = math.nan

    @property
    def cross_track_m(self):
        return float(self.s[kernels.R_CROSS_TRACK])

    @property
    def along_track_m(self):
        return float(self.s[kernels.R_ALONG_TRACK])

    @property
    def nav_div(self):
        return max(1, int(self.p["UGV_NAV_DIV"]))

    def wants_setpoint(self):
        """True when the next cycle is one the navigator runs in (every UGV_NAV_DIV cycles); the
        loops fly its last setpoint in the cycles between."""
        return self.cycle % self.nav_div == 0

    def cycles_done(self, n):
        """n cycles ran in the compiled loop (a hosted plant)."""
        self.cycle += n

    def set_setpoint(self, sp):
        """The setpoint as the compiled loops read it (kernels.h RSP_*, in that order). Written once per
        Setpoint: the navigator makes a new one when it changes (10 Hz), never changes one in place, and
        this runs at every outer step (50 Hz)."""
        if sp is self._sp_written:
            return
        self._sp_written = sp
        target, origin, nxt, vel, yaw, manual = (sp.target_ned, sp.origin_ned, sp.next_ned, sp.velocity_ned,
                                                 sp.yaw_rad, sp.manual)
        self.sp[:] = (
            _KIND.get(sp.kind, _KIND["idle"]),
            1.0 if target else 0.0, *(target[:2] if target else _NONE2),
            1.0 if origin else 0.0, *(origin[:2] if origin else _NONE2),
            sp.speed_m_s, 1.0 if sp.stop_at_target else 0.0,
            1.0 if nxt else 0.0, *(nxt[:2] if nxt else _NONE2),
            0.0 if yaw is None else 1.0, 0.0 if yaw is None else yaw,
            1.0 if vel else 0.0, *(vel[:2] if vel else _NONE2),
            *(manual if manual is not None else _NONE2))

    def update(self, sp, est, dt):
        """One cycle (on the simulator link): the loops on this setpoint and estimate."""
        self.set_setpoint(sp)
        kernels.rover_control(self.s_ptr, self.g_ptr, est.ptr, self.sp_ptr, dt, self.out_ptr)
        self.cycle += 1
        out = self.outputs
        out[0:4] = self.out.tolist()
        return out

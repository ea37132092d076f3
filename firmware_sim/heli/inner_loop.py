"""The helicopter's inner loops (compiled: firmware_sim/c/heli_inner.c): input shaping of the
attitude target -> quaternion attitude error -> body-rate PID with feed-forward -> cyclic and tail
rotor, plus the collective slew and its yaw feed-forward.

They run on every 400 Hz cycle. HeliController (control.py) owns the outer loops, the parameters and
the mode logic; it hands the inner loops their targets in the state array (S_ATT_*, S_COLLECTIVE_CMD,
S_ON_GROUND, S_OVERRIDE*) and reads their outputs and saturation flags back. This module builds the
state and gain arrays (kernels.h's layouts, re-exported here).
"""
import math

import numpy as np

from ..kernels import (G_ACC_P, G_ACC_R, G_ACC_Y, G_COL2YAW, G_COL_LAND_MIN, G_COL_SLEW, G_COL_ZERO,  # noqa: F401
                       G_DTERM, G_DTERM_CUTOFF_HZ, G_FF_C1_P, G_FF_C1_Q, G_FF_C1_R, G_FF_C2_P, G_FF_C2_Q,
                       G_I_FREEZE, G_I_LEAK, G_INPUT_K, G_KATT_P, G_KATT_R, G_KATT_Y, G_N, G_RATE_PID, G_REF_2ZW,
                       G_REF_W2, G_RMAX_P, G_RMAX_Q, G_RMAX_R, G_RSC_SETPOINT, G_RUNUP_TIME, G_YAW_AUTO,
                       G_YAW_TRIM, S_ATT_PITCH, S_ATT_ROLL, S_ATT_YAW, S_COLLECTIVE, S_COLLECTIVE_CMD, S_DT_LAST,
                       S_INT, S_N, S_NAN_SEEN, S_ON_GROUND, S_OUT, S_OUTER_DT, S_OVERRIDE, S_OVERRIDE_P,
                       S_PREV, S_PREV_VALID, S_RATE_D, S_RATE_SP, S_REF, S_REFD, S_RUN_TIME, S_SAT, S_SHAPED,
                       S_SHAPED_VALID, S_SPOOLED, S_SRATE, S_YAW_RATE_FF)


def new_state():
    s = np.zeros(S_N)
    s[S_DT_LAST] = math.nan
    return s


def gains_from_params(p, deg):
    """The gain array from the parameter table (the controller's parameter names); the D-term
    filter gain depends on the cycle length and is worked out by the compiled loop."""
    g = np.zeros(G_N)
    w = 2.0 * math.pi * p["H_RAT_REF_HZ"]
    w_r, w_p = 2.0 * math.pi * p["H_RLL_FB_HZ"], 2.0 * math.pi * p["H_PIT_FB_HZ"]
    for index, value in (
            (G_COL_SLEW, p["H_COL_SLEW"]), (G_INPUT_K, 1.0 / p["ATC_INPUT_TC"]),
            (G_ACC_R, p["ATC_ACCEL_R_MAX"] * deg), (G_ACC_P, p["ATC_ACCEL_P_MAX"] * deg),
            (G_ACC_Y, p["ATC_ACCEL_Y_MAX"] * deg),
            (G_RMAX_P, p["MC_ROLLRATE_MAX"] * deg), (G_RMAX_Q, p["MC_PITCHRATE_MAX"] * deg),
            (G_RMAX_R, p["MC_YAWRATE_MAX"] * deg), (G_YAW_AUTO, p["MPC_YAWRAUTO_MAX"] * deg),
            (G_KATT_R, p["MC_ROLL_P"]), (G_KATT_P, p["MC_PITCH_P"]), (G_KATT_Y, p["MC_YAW_P"]),
            (G_FF_C1_P, 2.0 * p["H_RLL_FB_ZETA"] / w_r), (G_FF_C1_Q, 2.0 * p["H_PIT_FB_ZETA"] / w_p),
            (G_FF_C1_R, p["H_YAW_TAU"]), (G_FF_C2_P, 1.0 / (w_r * w_r)), (G_FF_C2_Q, 1.0 / (w_p * w_p)),
            (G_REF_W2, w * w), (G_REF_2ZW, 2.0 * w),            # critically damped reference model
            (G_I_LEAK, p["H_RAT_I_LEAK"]), (G_I_FREEZE, p["H_RAT_I_FRZ"] * deg),
            (G_COL_ZERO, p["H_COL_ZERO_THRST"]), (G_YAW_TRIM, p["H_YAW_TRIM"]), (G_COL2YAW, p["H_COL2YAW"]),
            (G_COL_LAND_MIN, p["H_COL_LAND_MIN"]), (G_DTERM_CUTOFF_HZ, p["MC_DTERM_CUTOFF"]),
            (G_RUNUP_TIME, p["H_RUNUP_TIME"]), (G_RSC_SETPOINT, p["H_RSC_SETPOINT"])):
        g[index] = value
    for axis, prefix, limit in ((0, "MC_ROLLRATE", "MC_RR_INT_LIM"), (1, "MC_PITCHRATE", "MC_PR_INT_LIM"),
                                (2, "MC_YAWRATE", "MC_YR_INT_LIM")):
        g[G_RATE_PID + 5 * axis:G_RATE_PID + 5 * axis + 5] = [
            p[prefix + "_P"], p[prefix + "_I"], p[prefix + "_D"], p[prefix + "_FF"], p[limit]]
    return g

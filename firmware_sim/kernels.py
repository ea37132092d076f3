"""The autopilot's compiled layer (firmware_sim/c, built by `make install`): the estimator's
per-sample filters, the helicopter's inner loops, and the loop that runs them against a plant hosted
in this process for every sensor cycle between two runs of the Python outer layer.

The state layouts are kernels.h's, read from the library by name through ctypes (one definition, in
C); the functions are the extension module's own (module.c).
"""
import ctypes

import numpy as np

from . import _kernels

lib = ctypes.CDLL(_kernels.__file__)


def layout(name: str) -> int:
    """A constant of kernels.h by its name (EST_POS, S_OUT, RG_MASS, ...)."""
    return ctypes.c_int.in_dll(lib, f"coop_layout_{name}").value


_layout = layout


(EST_Q, EST_BIAS, EST_EULER, EST_OMEGA, EST_POS, EST_VEL, EST_COV, EST_ACCEL_NED, EST_KIN_ACCEL, EST_T,
 EST_INIT_SAMPLES, EST_ATTITUDE_OK, EST_ORIGIN_ALT, EST_BARO_OFFSET, EST_BARO_ALT, EST_HIST_HEAD, EST_HIST_COUNT,
 EST_N, EST_HIST_LEN, EST_HIST_ROW, EP_KP, EP_KI, EP_W_MAG, EP_N) = (_layout(n) for n in (
    "EST_Q", "EST_BIAS", "EST_EULER", "EST_OMEGA", "EST_POS", "EST_VEL", "EST_COV", "EST_ACCEL_NED",
    "EST_KIN_ACCEL", "EST_T", "EST_INIT_SAMPLES", "EST_ATTITUDE_OK", "EST_ORIGIN_ALT", "EST_BARO_OFFSET",
    "EST_BARO_ALT", "EST_HIST_HEAD", "EST_HIST_COUNT", "EST_N", "EST_HIST_LEN", "EST_HIST_ROW",
    "EP_KP", "EP_KI", "EP_W_MAG", "EP_N"))
(S_SHAPED, S_SHAPED_VALID, S_SRATE, S_REF, S_REFD, S_RATE_D, S_PREV, S_PREV_VALID, S_INT, S_SAT, S_RATE_SP,
 S_RUN_TIME, S_SPOOLED, S_OUTER_DT, S_DT_LAST, S_COLLECTIVE, S_NAN_SEEN, S_ATT_ROLL, S_ATT_PITCH, S_ATT_YAW,
 S_YAW_RATE_FF, S_COLLECTIVE_CMD, S_ON_GROUND, S_OVERRIDE, S_OVERRIDE_P, S_OVERRIDE_Q, S_OVERRIDE_R, S_OUT,
 S_N) = (_layout(n) for n in (
    "S_SHAPED", "S_SHAPED_VALID", "S_SRATE", "S_REF", "S_REFD", "S_RATE_D", "S_PREV", "S_PREV_VALID", "S_INT",
    "S_SAT", "S_RATE_SP", "S_RUN_TIME", "S_SPOOLED", "S_OUTER_DT", "S_DT_LAST", "S_COLLECTIVE", "S_NAN_SEEN",
    "S_ATT_ROLL", "S_ATT_PITCH", "S_ATT_YAW", "S_YAW_RATE_FF", "S_COLLECTIVE_CMD", "S_ON_GROUND", "S_OVERRIDE",
    "S_OVERRIDE_P", "S_OVERRIDE_Q", "S_OVERRIDE_R", "S_OUT", "S_N"))
(G_COL_SLEW, G_INPUT_K, G_ACC_R, G_ACC_P, G_ACC_Y, G_RMAX_P, G_RMAX_Q, G_RMAX_R, G_YAW_AUTO, G_KATT_R, G_KATT_P,
 G_KATT_Y, G_FF_C1_P, G_FF_C1_Q, G_FF_C1_R, G_FF_C2_P, G_FF_C2_Q, G_REF_W2, G_REF_2ZW, G_DTERM, G_I_LEAK,
 G_I_FREEZE, G_COL_ZERO, G_YAW_TRIM, G_COL2YAW, G_COL_LAND_MIN, G_RATE_PID, G_DTERM_CUTOFF_HZ, G_RUNUP_TIME,
 G_RSC_SETPOINT, G_N) = (_layout(n) for n in (
    "G_COL_SLEW", "G_INPUT_K", "G_ACC_R", "G_ACC_P", "G_ACC_Y", "G_RMAX_P", "G_RMAX_Q", "G_RMAX_R", "G_YAW_AUTO",
    "G_KATT_R", "G_KATT_P", "G_KATT_Y", "G_FF_C1_P", "G_FF_C1_Q", "G_FF_C1_R", "G_FF_C2_P", "G_FF_C2_Q",
    "G_REF_W2", "G_REF_2ZW", "G_DTERM", "G_I_LEAK", "G_I_FREEZE", "G_COL_ZERO", "G_YAW_TRIM", "G_COL2YAW",
    "G_COL_LAND_MIN", "G_RATE_PID", "G_DTERM_CUTOFF_HZ", "G_RUNUP_TIME", "G_RSC_SETPOINT", "G_N"))
SENSE_N, TRUTH_N = _layout("COOP_SENSE_N"), _layout("COOP_TRUTH_N")
R_N, RG_N, RSP_N, R_CROSS_TRACK, R_ALONG_TRACK = (_layout(n) for n in ("R_N", "RG_N", "RSP_N", "R_CROSS_TRACK",
                                                                      "R_ALONG_TRACK"))


def pointer(array: np.ndarray) -> int:
    """The address of a contiguous float64 array, what the compiled functions take for an array;
    made once and passed on every call (the array must outlive it)."""
    assert array.dtype == np.float64 and array.flags.c_contiguous
    return array.ctypes.data


# The compiled functions (kernels.h says what each does), called with pointer()s and numbers: Python
# C functions (module.c), as a ctypes call's argument conversion cost more than the work.
est_sample = _kernels.est_sample                    # (s, hist, params, sample, now_s)
est_truth = _kernels.est_truth                      # (s, truth, origin_ned)
est_correct = _kernels.est_correct                  # (s, axis, innov_pos, innov_vel, r_pos, r_vel)
est_state_at = _kernels.est_state_at                # (s, hist, t, pos_vel_out)
est_history_refresh = _kernels.est_history_refresh  # (s, hist)
est_gps = _kernels.est_gps     # (s, hist, n, e, d, vn, ve, vd, eph_m, epv_m, gate, now_s, reset, innov_out) -> fused
heli_begin_cycle = _kernels.heli_begin_cycle        # (s, g, dt) -> outer dt
heli_inner = _kernels.heli_inner                    # (s, g, est, dt)
heli_outer = _kernels.heli_outer                    # (o, s, og, est, sp, dt)
rover_control = _kernels.rover_control              # (s, g, est, sp, dt, out)
run_cycles = _kernels.run_cycles                    # (address of a Cycles, first_us, n, active, begun)


class Cycles(ctypes.Structure):
    """kernels.h's coop_cycles: what one autopilot's compiled loop works on."""
    _fields_ = [(name, ctypes.c_void_p) for name in (       # the arrays: pointer()s
        "plant", "est", "hist", "est_params", "heli_s", "heli_g", "rover_s", "rover_g", "rover_sp", "controls",
        "sample", "truth_origin")] + [("period_us", ctypes.c_int64), ("period_s", ctypes.c_double),
                                      ("first_dt", ctypes.c_double)]

    @property
    def address(self) -> int:
        """What run_cycles takes."""
        return ctypes.addressof(self)

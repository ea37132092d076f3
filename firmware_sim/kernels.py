"""The autopilot's compiled layer (firmware_sim/c, built by `make install`) through ctypes: the
estimator's per-sample filters, the helicopter's inner loops, and the loop that runs them against a
plant hosted in this process for every sensor cycle between two runs of the Python outer layer.

The state layouts are kernels.h's, read from the library by name (one definition, in C).
"""
import ctypes

import numpy as np

from . import _kernels

lib = ctypes.CDLL(_kernels.__file__)
_double_p = ctypes.POINTER(ctypes.c_double)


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


def pointer(array: np.ndarray):
    """A double* into a contiguous float64 array, made once and passed on every call (the array
    must outlive it)."""
    assert array.dtype == np.float64 and array.flags.c_contiguous
    return array.ctypes.data_as(_double_p)


def _declare(name, restype, *argtypes):
    fn = getattr(lib, name)
    fn.restype, fn.argtypes = restype, list(argtypes)
    return fn


_d, _i, _p = ctypes.c_double, ctypes.c_int, _double_p
est_sample = _declare("coop_est_sample", None, _p, _p, _p, _p, _d)
est_truth = _declare("coop_est_truth", None, _p, _p, _p)
est_correct = _declare("coop_est_correct", None, _p, _i, _d, _d, _d, _d)
est_state_at = _declare("coop_est_state_at", None, _p, _p, _d, _p)
est_history_refresh = _declare("coop_est_history_refresh", None, _p, _p)
mag_yaw = _declare("coop_mag_yaw", _i, _d, _d, _d, _d, _d, _p)
heli_begin_cycle = _declare("coop_heli_begin_cycle", _d, _p, _p, _d)
heli_inner = _declare("coop_heli_inner", None, _p, _p, _p, _d)
rover_control = _declare("coop_rover_control", None, _p, _p, _p, _p, _d, _p)
heli_outer = _declare("coop_heli_outer", None, _p, _p, _p, _p, _p, _d)


class Cycles(ctypes.Structure):
    """kernels.h's coop_cycles: what one autopilot's compiled loop works on."""
    _fields_ = [("plant", ctypes.c_void_p), ("est", _p), ("hist", _p), ("est_params", _p), ("heli_s", _p),
                ("heli_g", _p), ("rover_s", _p), ("rover_g", _p), ("rover_sp", _p), ("controls", _p), ("sample", _p),
                ("truth_origin", _p), ("period_us", ctypes.c_int64), ("period_s", _d), ("first_dt", _d)]


run_cycles = _declare("coop_run_cycles", None, ctypes.POINTER(Cycles), ctypes.c_int64, _i, _i, _i)

"""The helicopter's arrays and the compiled functions that work on them (bridge/plants/c/heli.c).

``heli.py`` owns the model's interface; the physics of a whole world step (control sanitising,
substeps, servo delay line, deck and wind look-ups, the equations of motion) is C, reached through
ctypes: at 400 Hz the interpreted equations cost ~40 us of the ~125 us a lockstep cycle may take
for 20x real time. The C code mirrors the layouts below (``_check_layout`` compares the sizes).

Arrays (indices below):
  x    the state, in STATE_NAMES order (what get_state()/set_state() exchange)
  aux  slow caches, the last step's inputs that persist, and diagnostics
  k    constants derived once from the parameter table (pack_constants)
  contacts (7, 3) contact points in body axes; anchors (14,) friction-spring stretch per point
  delay  the servo delay line, (capacity, 4) commands (lat, lon, ped, col)
  decks  (n, DECK_N) landing decks (plantlib.h's COOP_DECK_* columns)
Model, signs and integrator are described in heli.py's module docstring.
"""
import ctypes
import math

import numpy as np

from bridge.plants import clib
from bridge.plants.clib import c_double_p, c_uint64_p

STATE_NAMES = (
    "pn", "pe", "pd", "vn", "ve", "vd", "qw", "qx", "qy", "qz", "p", "q", "r",
    "a1", "b1", "rotor_speed", "gov_integral", "rotor_speed_ref", "soc", "lam_main", "lam_tail",
    "servo_lat", "servo_lon", "servo_ped", "servo_col",
    "servo_lat_rate", "servo_lon_rate", "servo_ped_rate", "servo_col_rate",
    "servo_lat_ref", "servo_lon_ref", "servo_ped_ref", "servo_col_ref",
)
(PN, PE, PD, VN, VE, VD, QW, QX, QY, QZ, WP, WQ, WR, A1, B1, ROTOR, GOV_I, ROTOR_REF, SOC,
 LAM_MAIN, LAM_TAIL) = range(21)
SERVO_POS, SERVO_RATE, SERVO_REF = 21, 25, 29
N_STATE = len(STATE_NAMES)

# aux: caches and diagnostics
(OCV_SOC, OCV_V, AIRSPEED, ON_GROUND, THROTTLE, TIME_S, DUTY, MOTOR_I, BATTERY_I, BATTERY_V, POWER,
 SHAFT_POWER, MAIN_THRUST, MAIN_TORQUE, TAIL_THRUST, TAIL_TORQUE, COLLECTIVE, TAIL_PITCH, LAT_CYCLIC,
 LON_CYCLIC, GROUND_FACTOR, FORCE_X, FORCE_Y, FORCE_Z, WIND_N, WIND_E, WIND_D,
 SPLIT_DT, SPLIT_N, SPLIT_H,            # the last step's dt and its substeps (count, length)
 DELAY_DT, DELAY_HEAD, DELAY_LEN,       # the servo delay line: its substep, next slot, length in use
 DECK_AGE,                              # time since the deck table was set (survives reset())
 ) = range(34)
N_AUX = 34

# k: constants
(K_COLLECTIVE_RANGE, K_CYCLIC_RANGE, K_TAIL_TRIM, K_TAIL_RANGE, K_MAIN_RADIUS, K_HUB_HEIGHT, K_TAIL_ARM,
 K_TAIL_HEIGHT, K_TAIL_GEAR, K_TAIL_RADIUS, K_HUB_STIFFNESS, K_RHO, K_FUS_X, K_FUS_Y, K_FUS_Z, K_FIN_ARM,
 K_FIN_HEIGHT, K_FIN_WASH, K_FIN_AREA, K_FIN_SLOPE, K_DRIVETRAIN_FRICTION, K_INV_MASS, K_GRAVITY, K_IXX,
 K_IYY, K_IZZ, K_DRIVE_INERTIA, K_CAPACITY_AH, K_MAIN_A_SIGMA, K_MAIN_CT_MAX, K_MAIN_PROFILE_CQ,
 K_MAIN_RHO_AREA, K_TAIL_A_SIGMA, K_TAIL_CT_MAX, K_TAIL_PROFILE_CQ, K_TAIL_RHO_AREA, K_GEAR_K, K_GEAR_C,
 K_GEAR_MU, K_CONTACT_REACH, K_SERVO_SLEW, K_SERVO_WN, K_SERVO_ZETA, K_MOTOR_GEAR, K_BACK_EMF,
 K_ROTOR_NOMINAL, K_SPOOL_TIME, K_GOV_KP, K_GOV_KI, K_BATTERY_R, K_MOTOR_R, K_ESC_LIMIT, K_MOTOR_FRICTION,
 K_FLAP_TAU, K_CYCLIC_FLAP_GAIN, K_BLOWBACK, K_FLAP_LIMIT, K_SERVO_DELAY, K_RATE_HZ, K_MAX_GEAR_DEPTH,
 K_OCV) = range(61)
N_CONSTANTS = K_OCV + 11              # the pack's open-circuit volts at SoC 0.0, 0.1, ..., 1.0

# If the helicopter ends up below a deck top (drifting into its side), the gear would read a huge
# penetration; beyond 0.25 m (25x the static deflection, still ~3 g per point) the push is held.
MAX_GEAR_DEPTH_M = 0.25
# The physics rate: a longer step is split into equal substeps of at most 1.5 / RATE_HZ.
RATE_HZ = 400

# plantlib.h's ground truth (COOP_T_*) and deck rows (COOP_DECK_*)
(T_PN, T_PE, T_PD, T_VN, T_VE, T_VD, T_QW, T_QX, T_QY, T_QZ, T_WP, T_WQ, T_WR, T_FX, T_FY, T_FZ,
 T_SOC, T_BATTERY_V, T_BATTERY_A, T_ON_GROUND) = range(20)
TRUTH_N = 20
DECK_N = 9


def pack_constants(p):
    """(k, contact points) for a HeliParams."""
    k = np.zeros(N_CONSTANTS)
    area = math.pi * p.main_radius_m ** 2
    sigma = p.main_blade_count * p.main_chord_m / (math.pi * p.main_radius_m)
    tail_area = math.pi * p.tail_radius_m ** 2
    tail_sigma = p.tail_blade_count * p.tail_chord_m / (math.pi * p.tail_radius_m)
    back_emf = 60.0 / (2.0 * math.pi * p.motor_kv_rpm_per_v)       # K_e = K_t
    gear_k = p.derived_gear_stiffness_n_m()
    x, y, z = p.skid_half_length_m, p.skid_half_track_m, p.skid_depth_m
    contacts = np.array([(x, y, z), (x, -y, z), (-x, y, z), (-x, -y, z),     # skids first
                         (0.0, 0.0, -p.hub_height_m - p.rotor_head_height_m),
                         (-p.tail_arm_m, 0.0, -p.tail_height_m),
                         (p.nose_length_m, 0.0, 0.0)])
    for index, value in (
            (K_COLLECTIVE_RANGE, p.collective_range_rad), (K_CYCLIC_RANGE, p.cyclic_range_rad),
            (K_TAIL_TRIM, p.tail_pitch_trim_rad), (K_TAIL_RANGE, p.tail_pitch_range_rad),
            (K_MAIN_RADIUS, p.main_radius_m), (K_HUB_HEIGHT, p.hub_height_m), (K_TAIL_ARM, p.tail_arm_m),
            (K_TAIL_HEIGHT, p.tail_height_m), (K_TAIL_GEAR, p.tail_gear_ratio), (K_TAIL_RADIUS, p.tail_radius_m),
            (K_HUB_STIFFNESS, p.hub_stiffness_nm_per_rad), (K_RHO, p.air_density_kg_m3),
            (K_FUS_X, p.fuselage_area_x_m2), (K_FUS_Y, p.fuselage_area_y_m2), (K_FUS_Z, p.fuselage_area_z_m2),
            (K_FIN_ARM, p.fin_arm_m), (K_FIN_HEIGHT, p.fin_height_m), (K_FIN_WASH, p.fin_wash_fraction),
            (K_FIN_AREA, p.fin_area_m2), (K_FIN_SLOPE, p.fin_lift_slope_per_rad),
            (K_DRIVETRAIN_FRICTION, p.drivetrain_friction_nm), (K_INV_MASS, 1.0 / p.mass_kg),
            (K_GRAVITY, p.gravity_m_s2), (K_IXX, p.inertia_xx_kg_m2), (K_IYY, p.inertia_yy_kg_m2),
            (K_IZZ, p.inertia_zz_kg_m2),
            (K_DRIVE_INERTIA, p.rotor_inertia_kg_m2 + p.motor_gear_ratio ** 2 * p.motor_inertia_kg_m2),
            (K_CAPACITY_AH, p.battery_capacity_ah),
            (K_MAIN_A_SIGMA, p.main_lift_slope_per_rad * sigma), (K_MAIN_CT_MAX, p.main_ct_max),
            (K_MAIN_PROFILE_CQ, p.main_profile_drag_coeff * sigma / 8.0), (K_MAIN_RHO_AREA, p.air_density_kg_m3 * area),
            (K_TAIL_A_SIGMA, p.tail_lift_slope_per_rad * tail_sigma), (K_TAIL_CT_MAX, p.tail_ct_max),
            (K_TAIL_PROFILE_CQ, p.tail_profile_drag_coeff * tail_sigma / 8.0),
            (K_TAIL_RHO_AREA, p.air_density_kg_m3 * tail_area),
            (K_GEAR_K, gear_k), (K_GEAR_C, 2.0 * p.gear_damping_ratio * math.sqrt(gear_k * p.mass_kg / 4.0)),
            (K_GEAR_MU, p.gear_friction_coeff),
            (K_CONTACT_REACH, max(math.sqrt(a * a + b * b + c * c) for a, b, c in contacts)),
            (K_SERVO_SLEW, (60.0 / p.servo_time_per_60deg_s) / p.servo_horn_range_deg),
            (K_SERVO_WN, p.servo_lag_natural_freq_rad_s), (K_SERVO_ZETA, p.servo_lag_damping_ratio),
            (K_MOTOR_GEAR, p.motor_gear_ratio), (K_BACK_EMF, back_emf),
            (K_ROTOR_NOMINAL, p.rotor_speed_nominal_rad_s), (K_SPOOL_TIME, p.governor_spool_time_s),
            (K_GOV_KP, p.governor_kp), (K_GOV_KI, p.governor_ki_per_s), (K_BATTERY_R, p.battery_resistance_ohm),
            (K_MOTOR_R, p.motor_resistance_ohm), (K_ESC_LIMIT, p.esc_current_limit_a),
            # no-load current as a viscous loss equal to K_t * I0 at nominal motor speed
            (K_MOTOR_FRICTION, back_emf * p.motor_no_load_current_a / (p.rotor_speed_nominal_rad_s * p.motor_gear_ratio)),
            (K_FLAP_TAU, p.flap_time_constant_nominal_s), (K_CYCLIC_FLAP_GAIN, p.cyclic_flap_gain),
            (K_BLOWBACK, p.blowback_factor), (K_FLAP_LIMIT, p.flap_limit_rad),
            (K_SERVO_DELAY, p.servo_delay_s), (K_RATE_HZ, RATE_HZ), (K_MAX_GEAR_DEPTH, MAX_GEAR_DEPTH_M)):
        k[index] = value
    k[K_OCV:K_OCV + 11] = [v * p.battery_cells for v in p.battery_ocv_per_cell_v]
    return k, contacts




class CoopHeli(ctypes.Structure):
    """plantlib.h's coop_heli: pointers into one plant's arrays (HeliPlant.c_plant())."""
    _fields_ = [("x", c_double_p), ("aux", c_double_p), ("k", c_double_p), ("contacts", c_double_p),
                ("n_contacts", ctypes.c_int), ("anchors", c_double_p),
                ("delay", c_double_p), ("delay_capacity", ctypes.c_int),
                ("wind", c_double_p), ("wind_rng", c_uint64_p),
                ("decks", c_double_p), ("n_decks", ctypes.c_int)]


_heli_p = ctypes.POINTER(CoopHeli)
_c_double = ctypes.c_double
fill_servo_delay = clib.declare("coop_heli_fill_servo_delay", None, _heli_p, c_double_p, _c_double)
deck_surface = clib.declare("coop_deck_surface", ctypes.c_int, c_double_p, ctypes.c_int, _c_double, _c_double,
                            _c_double, c_double_p, c_double_p, c_double_p)
_ocv = clib.declare("coop_heli_ocv", _c_double, c_double_p, _c_double)


def _unchecked(name, restype=None):
    """lib.<name> without argtypes, for the calls made every step: ctypes then skips its
    per-argument conversion (0.2-0.5 us an argument, more than the physics of a substep costs).
    The caller passes the ctypes objects C expects: the CoopHeli pointer, ctypes arrays, and
    doubles as c_double."""
    fn = clib.lib[name]
    fn.restype = restype
    return fn


step = _unchecked("coop_heli_step")                  # (coop_heli *, controls[5], dt)
prepare = _unchecked("coop_heli_prepare", ctypes.c_int)   # (coop_heli *, controls[5], dt, servo_cmd[4])
substep = _unchecked("coop_heli_substep")            # (coop_heli *, servo_cmd[4], down, vn, ve, vd, yaw rate, dt)
truth = _unchecked("coop_heli_truth")                # (coop_heli *, truth[TRUTH_N])


def open_circuit_voltage(k, soc):
    """Pack open-circuit voltage; an empty pack (SoC 0) delivers nothing."""
    return _ocv(clib.doubles(k), soc)


def _check_layout():
    sizes = (ctypes.c_int * 5)()
    clib.declare("coop_heli_layout", None, ctypes.POINTER(ctypes.c_int))(sizes)
    expected = (N_STATE, N_AUX, N_CONSTANTS, TRUTH_N, DECK_N)
    if tuple(sizes) != expected:
        raise ImportError(f"bridge/plants/c/heli.c's layout {tuple(sizes)} is not heli_physics' {expected}: "
                          "rebuild the plant library (make install)")


_check_layout()

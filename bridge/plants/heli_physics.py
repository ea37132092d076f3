"""The helicopter's equations of motion for one physics step, compiled by numba.

``heli.py`` owns the model's interface (controls, servo delay line, surface and wind look-ups,
truth); this module holds only the arithmetic of one step, on flat float64 arrays, so numba can
compile it: at 400 Hz the interpreted version cost ~40 us of the ~125 us a lockstep cycle may take
for 20x real time, the compiled one ~2 us. The same source runs uncompiled with NUMBA_DISABLE_JIT=1.

Arrays (indices below):
  x    the state, in STATE_NAMES order (what get_state()/set_state() exchange)
  aux  slow caches, the last step's inputs that persist, and diagnostics
  k    constants derived once from the parameter table (pack_constants)
  contacts (7, 3) contact points in body axes; anchors (14,) friction-spring stretch per point
Model, signs and integrator are described in heli.py's module docstring.
"""
import math

import numpy as np
from numba import njit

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
 LON_CYCLIC, GROUND_FACTOR, FORCE_X, FORCE_Y, FORCE_Z, WIND_N, WIND_E, WIND_D) = range(27)
N_AUX = 27

# k: constants
(K_COLLECTIVE_RANGE, K_CYCLIC_RANGE, K_TAIL_TRIM, K_TAIL_RANGE, K_MAIN_RADIUS, K_HUB_HEIGHT, K_TAIL_ARM,
 K_TAIL_HEIGHT, K_TAIL_GEAR, K_TAIL_RADIUS, K_HUB_STIFFNESS, K_RHO, K_FUS_X, K_FUS_Y, K_FUS_Z, K_FIN_ARM,
 K_FIN_HEIGHT, K_FIN_WASH, K_FIN_AREA, K_FIN_SLOPE, K_DRIVETRAIN_FRICTION, K_INV_MASS, K_GRAVITY, K_IXX,
 K_IYY, K_IZZ, K_DRIVE_INERTIA, K_CAPACITY_AH, K_MAIN_A_SIGMA, K_MAIN_CT_MAX, K_MAIN_PROFILE_CQ,
 K_MAIN_RHO_AREA, K_TAIL_A_SIGMA, K_TAIL_CT_MAX, K_TAIL_PROFILE_CQ, K_TAIL_RHO_AREA, K_GEAR_K, K_GEAR_C,
 K_GEAR_MU, K_CONTACT_REACH, K_SERVO_SLEW, K_SERVO_WN, K_SERVO_ZETA, K_MOTOR_GEAR, K_BACK_EMF,
 K_ROTOR_NOMINAL, K_SPOOL_TIME, K_GOV_KP, K_GOV_KI, K_BATTERY_R, K_MOTOR_R, K_ESC_LIMIT, K_MOTOR_FRICTION,
 K_FLAP_TAU, K_CYCLIC_FLAP_GAIN, K_BLOWBACK, K_FLAP_LIMIT, K_OCV) = range(58)
N_CONSTANTS = K_OCV + 11              # the pack's open-circuit volts at SoC 0.0, 0.1, ..., 1.0

# If the helicopter ends up below a deck top (drifting into its side), the gear would read a huge
# penetration; beyond 0.25 m (25x the static deflection, still ~3 g per point) the push is held.
MAX_GEAR_DEPTH_M = 0.25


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
            (K_BLOWBACK, p.blowback_factor), (K_FLAP_LIMIT, p.flap_limit_rad)):
        k[index] = value
    k[K_OCV:K_OCV + 11] = [v * p.battery_cells for v in p.battery_ocv_per_cell_v]
    return k, contacts


@njit(cache=True)
def open_circuit_voltage(k, soc):
    """Pack open-circuit voltage; an empty pack (SoC 0) delivers nothing."""
    x = soc * 10.0
    if x <= 0.0:
        return 0.0
    if x >= 10.0:
        return k[K_OCV + 10]
    i = int(x)
    return k[K_OCV + i] + (k[K_OCV + i + 1] - k[K_OCV + i]) * (x - i)


@njit(cache=True)
def rotor_thrust_torque(theta_rad, tip_speed_m_s, inplane_sq_m2_s2, axial_m_s, lam, ground_factor,
                        a_sigma, ct_max, profile_cq, rho_area, radius_m):
    """Blade-element thrust with momentum inflow (Gavrilets 5.2) -> (thrust_n, torque_nm, inflow_ratio).

    axial_m_s is the rotor's velocity component opposite to its thrust (w for the main rotor), so a
    positive value (descending) raises thrust.  ground_factor (<= 1) scales the induced inflow.
    lam is the previous inflow ratio (warm start of the Newton step on the momentum equation).
    """
    if tip_speed_m_s < 1.0:           # stopped rotor: no aerodynamic model, keep the old inflow
        return 0.0, 0.0, lam
    inv_tip = 1.0 / tip_speed_m_s
    mu_sq = inplane_sq_m2_s2 * inv_tip * inv_tip
    if mu_sq > 0.25:                  # model validity limit mu <= 0.5 (also bounds a slow rotor in wind)
        mu_sq = 0.25
    mu_z = axial_m_s * inv_tip
    ct0 = 0.5 * a_sigma * theta_rad * (1.0 / 3.0 + 0.5 * mu_sq)
    ct1 = 0.25 * a_sigma
    # One Newton step per physics step on  lam = k C_T(lam) / (2 sqrt(mu^2 + (lam - mu_z)^2)).
    # Warm-started from the last step it converges quadratically within a few steps (~ms), much
    # faster than real inflow builds up (~0.05 s), and has the exact momentum solution as fixed point.
    half_k = 0.5 * ground_factor
    d = lam - mu_z
    s = math.sqrt(mu_sq + d * d)
    if s < 1e-4:
        s = 1e-4
    ct = ct0 + ct1 * (mu_z - lam)
    df = 1.0 + half_k * ct1 / s + half_k * ct * d / (s * s * s)
    if df < 0.2:                      # vortex-ring-like corner: keep Newton from running away
        df = 0.2
    step = (lam - half_k * ct / s) / df
    if step > 0.02:
        step = 0.02
    elif step < -0.02:
        step = -0.02
    lam -= step
    ct = ct0 + ct1 * (mu_z - lam)
    if ct > ct_max:
        ct = ct_max
    elif ct < -ct_max:
        ct = -ct_max
    tip_sq_rho_area = rho_area * tip_speed_m_s * tip_speed_m_s
    cq = ct * (lam - mu_z) + profile_cq * (1.0 + 7.0 / 3.0 * mu_sq)
    return ct * tip_sq_rho_area, cq * tip_sq_rho_area * radius_m, lam


@njit(cache=True)
def _servo(x, k, i, command, h):
    """Slew limit -> second-order lag of servo i on its (already delayed) command; updates x's servo rows."""
    max_move = k[K_SERVO_SLEW] * h
    wn = k[K_SERVO_WN]
    wn_sq = wn * wn
    two_zeta_wn = 2.0 * k[K_SERVO_ZETA] * wn
    r = x[SERVO_REF + i]
    move = command - r
    r += max_move if move > max_move else (-max_move if move < -max_move else move)
    x[SERVO_REF + i] = r
    if wn > 0.0:
        v = x[SERVO_RATE + i] + h * (wn_sq * (r - x[SERVO_POS + i]) - two_zeta_wn * x[SERVO_RATE + i])
        x[SERVO_RATE + i] = v
        x[SERVO_POS + i] += h * v
    else:
        x[SERVO_POS + i] = r


@njit(cache=True)
def _drive(x, aux, k, omega_rotor, h):
    """ESC governor -> duty -> motor current (with battery sag) -> (shaft torque at the rotor, battery current).

    The governor is a PI on head speed with a back-EMF feed-forward and a soft-start ramp on the
    set-point; the motor is i = (d V_ocv - K_e w) / (R_m + d^2 R_int), i.e. the ESC as an ideal
    buck converter whose battery-side current d*i sags the pack through R_int.
    """
    gear = k[K_MOTOR_GEAR]
    ke = k[K_BACK_EMF]
    omega_motor = omega_rotor * gear
    soc = x[SOC]
    if abs(soc - aux[OCV_SOC]) > 1e-4 or soc <= 0.0:   # OCV moves slowly: refresh per 0.01 % of charge
        aux[OCV_SOC] = soc
        aux[OCV_V] = open_circuit_voltage(k, soc)
    ocv = aux[OCV_V]
    nominal = k[K_ROTOR_NOMINAL]
    throttle = aux[THROTTLE]
    if omega_rotor == 0.0 and throttle <= 0.0:   # parked: nothing turns, nothing flows
        x[ROTOR_REF] = 0.0
        x[GOV_I] = 0.0
        aux[DUTY] = aux[MOTOR_I] = aux[BATTERY_I] = aux[POWER] = 0.0
        aux[BATTERY_V] = ocv
        return 0.0, 0.0
    if throttle <= 0.0 or ocv < 1.0:
        # Motor off: the soft-start ramp restarts from the current head speed.
        x[ROTOR_REF] = omega_rotor
        x[GOV_I] = 0.0
        duty = 0.0
    else:
        target = throttle * nominal
        ramp = nominal / k[K_SPOOL_TIME] * h
        ref = x[ROTOR_REF]
        if ref < target:
            ref = ref + ramp if ref + ramp < target else target
        elif ref > target:
            ref = ref - ramp if ref - ramp > target else target
        x[ROTOR_REF] = ref
        error = (ref - omega_rotor) / nominal
        duty = ke * ref * gear / ocv + k[K_GOV_KP] * error + x[GOV_I]
        if duty > 1.0:
            duty = 1.0
        elif duty < 0.0:
            duty = 0.0
        else:                                     # anti-windup: integrate only when unsaturated
            x[GOV_I] += k[K_GOV_KI] * error * h
    r_int = k[K_BATTERY_R]
    motor_current = (duty * ocv - ke * omega_motor) / (k[K_MOTOR_R] + duty * duty * r_int)
    if motor_current < 0.0:                       # ESC freewheels, no regenerative braking
        motor_current = 0.0
    elif motor_current > k[K_ESC_LIMIT]:
        motor_current = k[K_ESC_LIMIT]
    battery_current = duty * motor_current
    shaft_torque = gear * (ke * motor_current - k[K_MOTOR_FRICTION] * omega_motor)
    aux[DUTY] = duty
    aux[MOTOR_I] = motor_current
    aux[BATTERY_I] = battery_current
    aux[BATTERY_V] = ocv - battery_current * r_int
    aux[POWER] = aux[BATTERY_V] * battery_current
    return shaft_torque, battery_current


@njit(cache=True)
def _gear_contact(aux, k, contacts, anchors, surface_down, surface_vn, surface_ve, surface_vd,
                  surface_yaw_rate, r11, r12, r13, r21, r22, r23, r31, r32, r33, pd,
                  vn, ve, vd, omega_n, omega_e, omega_d, h):
    """Ground contact: spring-damper normal force and elasto-plastic Coulomb friction per contact
    point (four skid points, plus rotor head, tail and nose for a helicopter on its side or back),
    with velocities relative to the (possibly moving, yawing) surface.

    Returns (touching, force_n, force_e, force_d, moment_n, moment_e, moment_d) in NED about the CG.
    Friction is a tangential spring anchored to the surface at touchdown and capped at mu N: it holds
    a resting helicopter without creep on an accelerating deck, and slides (re-anchoring) once mu N
    is exceeded.
    """
    if pd + k[K_CONTACT_REACH] <= surface_down:   # no point can reach the surface
        if aux[ON_GROUND] != 0.0:                 # just lifted off: release the friction springs
            anchors[:] = 0.0
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    # Velocities relative to the surface: the CG's, and the body rate minus the surface's yaw rate,
    # so a contact point moves relative to the surface at rel_cg + rel_omega x offset.
    rel_cg_n = vn - surface_vn
    rel_cg_e = ve - surface_ve
    rel_cg_d = vd - surface_vd
    on_n, on_e = omega_n, omega_e
    on_d = omega_d - surface_yaw_rate
    gk, gc = k[K_GEAR_K], k[K_GEAR_C]
    mu = k[K_GEAR_MU]
    fn = fe = fd = mn = me = md = 0.0
    touching = False
    for point in range(contacts.shape[0]):
        j = 2 * point
        bx, by, bz = contacts[point, 0], contacts[point, 1], contacts[point, 2]
        o_d = r31 * bx + r32 * by + r33 * bz
        depth = pd + o_d - surface_down
        if depth <= 0.0:
            anchors[j] = anchors[j + 1] = 0.0
            continue
        touching = True
        if depth > MAX_GEAR_DEPTH_M:              # surface met from the side, not from above:
            depth = MAX_GEAR_DEPTH_M              # bound the push instead of launching the body
        o_n = r11 * bx + r12 * by + r13 * bz
        o_e = r21 * bx + r22 * by + r23 * bz
        rel_n = rel_cg_n + on_e * o_d - on_d * o_e
        rel_e = rel_cg_e + on_d * o_n - on_n * o_d
        rel_d = rel_cg_d + on_n * o_e - on_e * o_n
        normal = gk * depth + gc * rel_d
        if normal < 0.0:
            normal = 0.0
        limit = mu * normal
        limit_sq = limit * limit
        sn = anchors[j] + rel_n * h
        se = anchors[j + 1] + rel_e * h
        spring_sq = gk * gk * (sn * sn + se * se)
        if spring_sq > limit_sq:                  # slipping: drag the anchor along
            scale = limit / math.sqrt(spring_sq)
            sn *= scale
            se *= scale
        anchors[j] = sn
        anchors[j + 1] = se
        tn = -gk * sn - gc * rel_n
        te = -gk * se - gc * rel_e
        t_sq = tn * tn + te * te
        if t_sq > limit_sq:
            scale = limit / math.sqrt(t_sq)
            tn *= scale
            te *= scale
        fn += tn
        fe += te
        fd -= normal
        mn -= o_e * normal + o_d * te
        me += o_d * tn + o_n * normal
        md += o_n * te - o_e * tn
    return touching, fn, fe, fd, mn, me, md


@njit(cache=True)
def _rotate_quaternion(x, h):
    """q (x) exp(omega h / 2) for a constant body rate, renormalised (norm drift ~1e-16 per step)."""
    qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
    wp, wq, wr = x[WP], x[WQ], x[WR]
    rate = math.sqrt(wp * wp + wq * wq + wr * wr)
    half_angle = 0.5 * rate * h
    if half_angle > 1e-9:
        s = math.sin(half_angle) / rate
        c = math.cos(half_angle)
    else:
        s = 0.5 * h
        c = 1.0
    dx, dy, dz = wp * s, wq * s, wr * s
    nw = qw * c - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * c + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * c + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * c
    inv_norm = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    x[QW], x[QX], x[QY], x[QZ] = nw * inv_norm, nx * inv_norm, ny * inv_norm, nz * inv_norm


@njit(cache=True)
def _advance_flapping(x, k, ua, va, wa, tip, theta0, lam, delta_lat, delta_lon, h):
    """First-order TPP flapping (5.3), exact exponential over the step with the new body rates.

    Sign resolution: with a1 positive aft (X = -T a1), blow-back tilts the disc *away* from the
    relative wind, so a1 grows with u (+ term) and b1 falls with v (- term).  The reference's a1
    equation carries a minus on its speed term, which contradicts its own b1 equation.
    Below half head speed the time constant stops growing and the gyroscopic -p, -q and the speed
    terms fade out, so a stopping rotor's blades come to rest on the shaft instead of staying fixed
    in space or being blown about at a huge advance ratio.  The flap angles stop at the hub's limit.
    """
    if tip <= 1.0 and x[A1] == 0.0 and x[B1] == 0.0:
        return                                    # parked rotor at rest on the shaft
    speed_ratio = x[ROTOR] / k[K_ROTOR_NOMINAL]
    if speed_ratio < 0.5:
        spin = 2.0 * speed_ratio
        tau = 2.0 * k[K_FLAP_TAU]
    else:
        spin = 1.0
        tau = k[K_FLAP_TAU] / speed_ratio
    cyclic_gain = k[K_CYCLIC_FLAP_GAIN] * speed_ratio * speed_ratio
    blowback = k[K_BLOWBACK]
    if tip > 1.0:
        mu_x = ua / tip
        mu_y = va / tip
        mu_z = wa / tip
        mu_sq = mu_x * mu_x + mu_y * mu_y
        if mu_sq > 0.25:                          # same validity limit mu <= 0.5 as the thrust
            shrink = 0.5 / math.sqrt(mu_sq)
            mu_x *= shrink
            mu_y *= shrink
            mu_sq = 0.25
        if mu_z > 0.5:
            mu_z = 0.5
        elif mu_z < -0.5:
            mu_z = -0.5
        mu = math.sqrt(mu_sq)
        d_flap_d_mu = 2.0 * blowback * (4.0 * theta0 / 3.0 - lam)
        d_a1_d_muz = (blowback * 16.0 * mu_sq * (1.0 if mu_x >= 0.0 else -1.0)
                      / ((1.0 - 0.5 * mu_sq) * (8.0 * mu + k[K_MAIN_A_SIGMA])))
        a1_speed = spin * (d_flap_d_mu * mu_x + d_a1_d_muz * mu_z)
        b1_speed = -spin * d_flap_d_mu * mu_y
    else:
        a1_speed = b1_speed = 0.0
    decay = math.exp(-h / tau)
    a1_ss = -spin * tau * x[WQ] + a1_speed + cyclic_gain * delta_lon
    b1_ss = -spin * tau * x[WP] + b1_speed + cyclic_gain * delta_lat
    a1 = a1_ss + (x[A1] - a1_ss) * decay
    b1 = b1_ss + (x[B1] - b1_ss) * decay
    if tip <= 1.0 and abs(a1) < 1e-9 and abs(b1) < 1e-9:
        a1 = b1 = 0.0                             # settled on the shaft: lets the parked fast path start
    limit = k[K_FLAP_LIMIT]                       # flapping stop of the hub
    x[A1] = limit if a1 > limit else (-limit if a1 < -limit else a1)
    x[B1] = limit if b1 > limit else (-limit if b1 < -limit else b1)


@njit(cache=True)
def step_once(x, aux, k, contacts, anchors, lat, lon, ped, col, surface_down, surface_vn, surface_ve,
              surface_vd, surface_yaw_rate, wind_n, wind_e, wind_d, h):
    """Advance the state x by h seconds: (lat, lon, ped, col) are the delayed servo commands; the
    surface below (its height, velocity and yaw rate) and the wind come from the caller."""
    _servo(x, k, 0, lat, h)
    _servo(x, k, 1, lon, h)
    _servo(x, k, 2, ped, h)
    _servo(x, k, 3, col, h)
    theta0 = x[SERVO_POS + 3] * k[K_COLLECTIVE_RANGE]
    delta_lat = x[SERVO_POS] * k[K_CYCLIC_RANGE]
    delta_lon = x[SERVO_POS + 1] * k[K_CYCLIC_RANGE]
    theta_tail = k[K_TAIL_TRIM] + x[SERVO_POS + 2] * k[K_TAIL_RANGE]

    pn, pe, pd = x[PN], x[PE], x[PD]
    vn, ve, vd = x[VN], x[VE], x[VD]
    qw, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
    wp, wq, wr = x[WP], x[WQ], x[WR]
    omega_rotor = x[ROTOR]

    # Rotation body -> NED.
    r11 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r12 = 2.0 * (qx * qy - qw * qz)
    r13 = 2.0 * (qx * qz + qw * qy)
    r21 = 2.0 * (qx * qy + qw * qz)
    r22 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r23 = 2.0 * (qy * qz - qw * qx)
    r31 = 2.0 * (qx * qz - qw * qy)
    r32 = 2.0 * (qy * qz + qw * qx)
    r33 = 1.0 - 2.0 * (qx * qx + qy * qy)

    an, ae, ad = vn - wind_n, ve - wind_e, vd - wind_d
    aux[AIRSPEED] = math.sqrt(an * an + ae * ae + ad * ad)
    ua = r11 * an + r21 * ae + r31 * ad          # air-relative velocity in body axes
    va = r12 * an + r22 * ae + r32 * ad
    wa = r13 * an + r23 * ae + r33 * ad

    # Ground effect (Cheeseman-Bennett) as an induced-inflow factor, rotor height clamped >= R/2.
    radius = k[K_MAIN_RADIUS]
    hub_height = surface_down - (pd - k[K_HUB_HEIGHT] * r33)
    if hub_height < 0.5 * radius:
        hub_height = 0.5 * radius
    ratio = radius / (4.0 * hub_height)
    ground_factor = 1.0 - ratio * ratio

    # Main rotor.
    tip = omega_rotor * radius
    thrust, torque_main, lam = rotor_thrust_torque(
        theta0, tip, ua * ua + va * va, wa, x[LAM_MAIN], ground_factor,
        k[K_MAIN_A_SIGMA], k[K_MAIN_CT_MAX], k[K_MAIN_PROFILE_CQ], k[K_MAIN_RHO_AREA], radius)
    x[LAM_MAIN] = lam
    induced_m_s = lam * tip

    # Tail rotor: in-plane flow (u, w) and axial flow along +y at the tail, (0, 0, -h) x omega terms.
    l_tr, h_tr = k[K_TAIL_ARM], k[K_TAIL_HEIGHT]
    v_tail = va - l_tr * wr + h_tr * wp
    u_tail = ua - h_tr * wq
    w_tail = wa + l_tr * wq
    tail_gear = k[K_TAIL_GEAR]
    tail_tip = omega_rotor * tail_gear * k[K_TAIL_RADIUS]
    tail_thrust, torque_tail, lam_t = rotor_thrust_torque(
        theta_tail, tail_tip, u_tail * u_tail + w_tail * w_tail, v_tail, x[LAM_TAIL], 1.0,
        k[K_TAIL_A_SIGMA], k[K_TAIL_CT_MAX], k[K_TAIL_PROFILE_CQ], k[K_TAIL_RHO_AREA], k[K_TAIL_RADIUS])
    x[LAM_TAIL] = lam_t

    # Body forces and moments about the CG from the rotors (small TPP angles, 5.2) ...
    a1 = x[A1]
    b1 = x[B1]
    hub_moment = k[K_HUB_STIFFNESS] + thrust * k[K_HUB_HEIGHT]
    fx = -thrust * a1
    fy = thrust * b1 - tail_thrust
    fz = -thrust
    ml = hub_moment * b1 - h_tr * tail_thrust
    mm = hub_moment * a1
    mn = l_tr * tail_thrust
    # ... the fuselage in the main-rotor downwash ...
    rho_half = 0.5 * k[K_RHO]
    w_wash = wa - induced_m_s
    v_inf = math.sqrt(ua * ua + va * va + w_wash * w_wash)
    fx -= rho_half * k[K_FUS_X] * ua * v_inf
    fy -= rho_half * k[K_FUS_Y] * va * v_inf
    fz -= rho_half * k[K_FUS_Z] * w_wash * v_inf
    # ... and the fin, part of it in the tail-rotor wash that blows toward +y (fin blockage).
    fin_arm, fin_height = k[K_FIN_ARM], k[K_FIN_HEIGHT]
    v_fin = va - fin_arm * wr + fin_height * wp - k[K_FIN_WASH] * lam_t * tail_tip
    fin_y = -rho_half * k[K_FIN_AREA] * (k[K_FIN_SLOPE] * abs(ua) * v_fin + abs(v_fin) * v_fin)
    fy += fin_y
    ml += fin_height * fin_y
    mn -= fin_arm * fin_y

    # Drive.  Its yaw reaction on the fuselage is the net torque that reaches the main rotor
    # (clockwise rotor -> nose-left reaction); it equals -Q_mr in steady state and also
    # yaws the fuselage during spool-up.
    shaft_torque, battery_current = _drive(x, aux, k, omega_rotor, h)
    friction = k[K_DRIVETRAIN_FRICTION] if omega_rotor > 0.0 else 0.0   # bearings, gear mesh
    mn -= shaft_torque - friction - tail_gear * torque_tail

    # Gear contact, forces in NED; omega in NED for the contact-point velocities.
    omega_n = r11 * wp + r12 * wq + r13 * wr
    omega_e = r21 * wp + r22 * wq + r23 * wr
    omega_d = r31 * wp + r32 * wq + r33 * wr
    touching, cfn, cfe, cfd, cmn, cme, cmd = _gear_contact(
        aux, k, contacts, anchors, surface_down, surface_vn, surface_ve, surface_vd, surface_yaw_rate, r11, r12, r13, r21, r22, r23, r31, r32, r33, pd,
        vn, ve, vd, omega_n, omega_e, omega_d, h)
    inv_m = k[K_INV_MASS]
    aux[ON_GROUND] = 1.0 if touching else 0.0
    if touching:
        ml += r11 * cmn + r21 * cme + r31 * cmd
        mm += r12 * cmn + r22 * cme + r32 * cmd
        mn += r13 * cmn + r23 * cme + r33 * cmd
        fx += r11 * cfn + r21 * cfe + r31 * cfd       # fold into body force: one rotation below
        fy += r12 * cfn + r22 * cfe + r32 * cfd
        fz += r13 * cfn + r23 * cfe + r33 * cfd
    # Specific force (what an accelerometer at the CG reads) in body axes.
    aux[FORCE_X], aux[FORCE_Y], aux[FORCE_Z] = fx * inv_m, fy * inv_m, fz * inv_m

    # --- integrate: velocities first (semi-implicit Euler) ---
    vn += h * (r11 * fx + r12 * fy + r13 * fz) * inv_m
    ve += h * (r21 * fx + r22 * fy + r23 * fz) * inv_m
    vd += h * ((r31 * fx + r32 * fy + r33 * fz) * inv_m + k[K_GRAVITY])
    ixx, iyy, izz = k[K_IXX], k[K_IYY], k[K_IZZ]
    wp += h * (ml + (iyy - izz) * wq * wr) / ixx
    wq += h * (mm + (izz - ixx) * wr * wp) / iyy
    wr += h * (mn + (ixx - iyy) * wp * wq) / izz
    x[PN], x[PE], x[PD] = pn + h * vn, pe + h * ve, pd + h * vd
    x[VN], x[VE], x[VD] = vn, ve, vd
    x[WP], x[WQ], x[WR] = wp, wq, wr
    _rotate_quaternion(x, h)
    _advance_flapping(x, k, ua, va, wa, tip, theta0, lam, delta_lat, delta_lon, h)

    # Rotor speed and battery.
    omega_rotor += h * (shaft_torque - friction - torque_main - tail_gear * torque_tail) / k[K_DRIVE_INERTIA]
    if omega_rotor < 0.5 and shaft_torque <= 0.0:
        omega_rotor = 0.0                         # stiction: friction holds the last slow turns
    x[ROTOR] = omega_rotor
    soc = x[SOC] - battery_current * h / (3600.0 * k[K_CAPACITY_AH])
    x[SOC] = soc if soc > 0.0 else 0.0

    # Diagnostics.
    aux[TIME_S] += h
    aux[SHAFT_POWER] = shaft_torque * omega_rotor
    aux[MAIN_THRUST] = thrust
    aux[MAIN_TORQUE] = torque_main
    aux[TAIL_THRUST] = tail_thrust
    aux[TAIL_TORQUE] = torque_tail
    aux[COLLECTIVE] = theta0
    aux[TAIL_PITCH] = theta_tail
    aux[LAT_CYCLIC] = delta_lat
    aux[LON_CYCLIC] = delta_lon
    aux[GROUND_FACTOR] = ground_factor
    aux[WIND_N], aux[WIND_E], aux[WIND_D] = wind_n, wind_e, wind_d


def warm_up():
    """Compile (or load from numba's cache) now, not inside the first lockstep cycle."""
    from bridge.plants.heli_params import HELI_PARAMS
    k, contacts = pack_constants(HELI_PARAMS)
    x = np.zeros(N_STATE)
    x[QW] = x[SOC] = 1.0                # level, parked, full
    step_once(x, np.zeros(N_AUX), k, contacts, np.zeros(2 * len(contacts)), *[0.0] * 12, 0.0025)


def main(argv=None):
    import argparse
    import time
    argparse.ArgumentParser(prog="python -m bridge.plants.heli_physics",
                            description="Compile the helicopter's physics step into numba's on-disk cache "
                                        "(make install does), so the first world started loads it at once.").parse_args(argv)
    started = time.perf_counter()
    warm_up()
    print(f"helicopter physics compiled or loaded from the cache in {time.perf_counter() - started:.1f} s")


if __name__ == "__main__":
    main()

"""Small electric single-rotor helicopter (X-Cell 60 class) as a physical plant, 400 Hz, pure Python.

Model (reference vehicle-dynamics.md section 5; parameters in ``heli_params.py``):
  * 6-DOF rigid body, diagonal inertia, NED position/velocity, body rates, quaternion.
  * Main and tail rotor: blade-element thrust with uniform momentum inflow (Gavrilets, 5.2), the
    inflow solved by a Newton step warm-started from the previous step; rotor torque from induced +
    profile power; Cheeseman-Bennett ground effect on the main rotor's inflow (5.4).  The tail
    rotor's own torque (about the body y axis) and the horizontal fin are neglected, as in 5.2-5.4.
  * First-order tip-path-plane flapping with hub stiffness K_beta and thrust offset (5.3).
  * Fuselage drag in the rotor downwash, vertical fin with tail-rotor blockage (5.4).
  * Rotor speed: rotor + motor inertia driven by a brushless motor through a gear; ESC governor
    (PI on head speed with soft start); LiPo battery with OCV(SoC) and internal resistance (5.7).
  * Servos: transport delay -> slew-rate limit -> second-order lag, per channel (5.5).  No CCPM
    mixing: the X-Cell 60 uses mechanical mixing with one servo per axis.
  * Landing gear: four skid contact points with spring-damper normal force and elasto-plastic
    (stick-slip) Coulomb friction measured relative to the surface, so a deck's velocity and yaw
    rate carry the helicopter (5.6 option B, SIM_Ship-style relative contact velocity).
  No artificial stability or damping anywhere: every force comes from a physical term.

Control channels (DESIGN 3), after clamping to range (NaN -> 0):
  0 lateral cyclic  [-1, 1]  + = roll right : b1 (TPP tilt right) grows, ``cyclic_range_rad`` per unit.
  1 longitudinal    [-1, 1]  + = nose UP (stick pulled back): a1 (TPP tilt aft) grows.
  2 tail rotor      [-1, 1]  + = yaw right (clockwise from above): more tail pitch -> more thrust to
                              the left on the tail (the main rotor turns clockwise, its torque yaws
                              the nose left).
  3 collective      [-1, 1]  linear over +-collective_range_rad (-1 = -12 deg, +1 = +12 deg).
  4 throttle        [0, 1]   governor head-speed set-point as a fraction of nominal; 0 = motor off.

Integrator, and why: one force evaluation per step.  The reference suggests RK4, but four force
evaluations would cost ~4x the ~50 us budget of pure-Python stepping at 400 Hz, so:
  * Translation and rotation: semi-implicit (symplectic) Euler -- velocities first, then positions
    and the quaternion with the *new* rates.  This keeps the lightly damped flap-body and gear modes
    (omega h <= 0.2 at 400 Hz) stable with negligible numerical damping, and has bounded energy error.
  * Quaternion: exact exponential for constant body rate over the step, renormalised every step.
  * Flapping: the TPP equations are linear first-order in a1, b1; they are advanced with the exact
    exponential of their own time constant using the new body rates, which is unconditionally
    stable and couples to the body in the symplectic order (body sees b1(t), b1 sees p(t+h)).
  * Inflow: quasi-steady momentum balance, one Newton step per physics step from the last solution.
  * Rotor speed, governor, servos, battery: explicit Euler; their time constants are >= 10 h.
  Steps longer than 1.5 / rate_hz are split into equal sub-steps.

Frames: NED world, body x forward, y right, z down; ``quat_wxyz`` rotates body vectors into NED.
"""
from __future__ import annotations

import math

from bridge.plants.heli_params import HELI_PARAMS, HeliParams, make_params  # noqa: F401 (re-export)
from bridge.plants.state import TruthState

_sqrt = math.sqrt
_exp = math.exp
_sin = math.sin
_cos = math.cos

# State-vector layout of get_state()/set_state() (diagnostics and linearisation).
STATE_NAMES = (
    "pn", "pe", "pd", "vn", "ve", "vd", "qw", "qx", "qy", "qz", "p", "q", "r",
    "a1", "b1", "rotor_speed", "gov_integral", "rotor_speed_ref", "soc", "lam_main", "lam_tail",
    "servo_lat", "servo_lon", "servo_ped", "servo_col",
    "servo_lat_rate", "servo_lon_rate", "servo_ped_rate", "servo_col_rate",
    "servo_lat_ref", "servo_lon_ref", "servo_ped_ref", "servo_col_ref",
)


_ZERO3 = (0.0, 0.0, 0.0)
# The surface callable gives only a height: if the helicopter ends up below a deck top (drifting into
# its side), the gear would read a huge penetration; beyond 0.25 m (25x the static deflection, still
# ~3 g per point) the push is held constant instead of launching the body.
_MAX_GEAR_DEPTH_M = 0.25


def _sanitised_controls(controls):
    """(lat, lon, ped, col, throttle) clamped to range; NaN, missing or unparsable entries -> 0."""
    try:
        values = [float(controls[0]), float(controls[1]), float(controls[2]), float(controls[3]),
                  float(controls[4])]
    except (TypeError, ValueError, IndexError, KeyError):
        values = []
        for i in range(5):
            try:
                values.append(float(controls[i]))
            except (TypeError, ValueError, IndexError, KeyError):
                values.append(0.0)
    for i in range(5):
        x = values[i]
        low = -1.0 if i < 4 else 0.0
        if x != x:                    # NaN
            values[i] = 0.0
        elif x < low:
            values[i] = low
        elif x > 1.0:
            values[i] = 1.0
    return values


def _rotate_quaternion(qw, qx, qy, qz, wp, wq, wr, h):
    """q (x) exp(omega h / 2) for a constant body rate, renormalised (norm drift ~1e-16 per step)."""
    rate = _sqrt(wp * wp + wq * wq + wr * wr)
    half_angle = 0.5 * rate * h
    if half_angle > 1e-9:
        s = _sin(half_angle) / rate
        c = _cos(half_angle)
    else:
        s = 0.5 * h
        c = 1.0
    dx, dy, dz = wp * s, wq * s, wr * s
    nw = qw * c - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * c + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * c + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * c
    inv_norm = 1.0 / _sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return [nw * inv_norm, nx * inv_norm, ny * inv_norm, nz * inv_norm]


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
    s = _sqrt(mu_sq + d * d)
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


class HeliPlant:
    """Physical helicopter plant; see the module docstring for model, signs and integrator."""

    rate_hz = 400
    substeps = True   # step(dt) splits a longer dt into equal steps of at most 1.5 / rate_hz
    surface = None   # optional callable (north, east) -> (surface_down, (vn, ve, vd), yaw_rate) or None

    def __init__(self, params=None, seed: int = 0, wind=None):
        self.params: HeliParams = make_params(params)
        # The physics is deterministic; the seed is kept for interface symmetry with the other plants.
        self.seed = seed
        self.wind = wind
        self._derive_constants()
        self._truth = TruthState()
        self.reset()

    # ------------------------------------------------------------------------------------------
    # set-up
    def _derive_constants(self) -> None:
        p = self.params
        rho = p.air_density_kg_m3
        self._inv_mass = 1.0 / p.mass_kg
        self._gravity = p.gravity_m_s2
        # main rotor
        area = math.pi * p.main_radius_m ** 2
        sigma = p.main_blade_count * p.main_chord_m / (math.pi * p.main_radius_m)
        self.main_solidity = sigma
        self._main = (p.main_lift_slope_per_rad * sigma, p.main_ct_max,
                      p.main_profile_drag_coeff * sigma / 8.0, rho * area, p.main_radius_m)
        # tail rotor
        tail_area = math.pi * p.tail_radius_m ** 2
        tail_sigma = p.tail_blade_count * p.tail_chord_m / (math.pi * p.tail_radius_m)
        self._tail = (p.tail_lift_slope_per_rad * tail_sigma, p.tail_ct_max,
                      p.tail_profile_drag_coeff * tail_sigma / 8.0, rho * tail_area, p.tail_radius_m)
        # drive
        self._back_emf_v_s = 60.0 / (2.0 * math.pi * p.motor_kv_rpm_per_v)   # K_e = K_t
        self._drive_inertia = p.rotor_inertia_kg_m2 + p.motor_gear_ratio ** 2 * p.motor_inertia_kg_m2
        omega_motor_nom = p.rotor_speed_nominal_rad_s * p.motor_gear_ratio
        # no-load current as a viscous loss equal to K_t * I0 at nominal motor speed
        self._motor_friction_nm_s = self._back_emf_v_s * p.motor_no_load_current_a / omega_motor_nom
        self._ocv_table = tuple(v * p.battery_cells for v in p.battery_ocv_per_cell_v)
        # servos: normalised units (+-1 = full horn travel)
        self._servo_slew_per_s = (60.0 / p.servo_time_per_60deg_s) / p.servo_horn_range_deg
        # gear
        k = p.derived_gear_stiffness_n_m()
        self._gear_k = k
        self._gear_c = 2.0 * p.gear_damping_ratio * _sqrt(k * p.mass_kg / 4.0)
        x, y, z = p.skid_half_length_m, p.skid_half_track_m, p.skid_depth_m
        self._contact_points = ((x, y, z), (x, -y, z), (-x, y, z), (-x, -y, z),     # skids first
                                (0.0, 0.0, -p.hub_height_m - p.rotor_head_height_m),
                                (-p.tail_arm_m, 0.0, -p.tail_height_m),
                                (p.nose_length_m, 0.0, 0.0))
        self._contact_reach_m = max(math.sqrt(a * a + b * b + c * c) for a, b, c in self._contact_points)
        self._delay_dt = None

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        """At rest on the surface below pos_ned_m (north, east used), rotor stopped, battery full."""
        p = self.params
        north, east = float(pos_ned_m[0]), float(pos_ned_m[1])
        surface_down, (svn, sve, svd), surface_yaw_rate = self._surface_at(north, east)
        settle = p.gear_static_deflection_m             # static skid compression: no drop, no bounce
        self.pos = [north, east, surface_down - p.skid_depth_m + settle]
        self.vel = [svn, sve, svd]                      # moving with the deck it stands on
        half = 0.5 * float(yaw_rad)
        self.quat = [math.cos(half), 0.0, 0.0, math.sin(half)]
        self.omega = [0.0, 0.0, float(surface_yaw_rate)]
        self.flap_a1_rad = 0.0
        self.flap_b1_rad = 0.0
        self.rotor_speed_rad_s = 0.0
        self._rotor_speed_ref = 0.0
        self._gov_integral = 0.0
        self.soc = 1.0
        self._ocv_soc = -1.0                         # forces an OCV evaluation on the first step
        self._ocv_v = self._ocv(1.0)
        self._lam_main = 0.0
        self._lam_tail = 0.0
        self._servo_pos = [0.0, 0.0, 0.0, 0.0]       # lat, lon, ped, col (normalised, after lag)
        self._servo_rate = [0.0, 0.0, 0.0, 0.0]
        self._servo_ref = [0.0, 0.0, 0.0, 0.0]       # slew-limited command, input of the lag
        self._delay_dt = None
        self._anchors = [0.0] * 14                   # friction spring stretch (n, e) per contact point
        self.wind_ned_m_s = (0.0, 0.0, 0.0)
        self._airspeed = 0.0
        self.time_s = 0.0
        self.on_ground = True
        self.throttle = 0.0
        self.duty = 0.0
        self.motor_current_a = 0.0
        self.battery_current_a = 0.0
        self.battery_voltage_v = self._ocv(1.0)
        self.power_w = 0.0
        self.shaft_power_w = 0.0
        self.main_thrust_n = 0.0
        self.main_torque_nm = 0.0
        self.tail_thrust_n = 0.0
        self.tail_torque_nm = 0.0
        self.collective_rad = 0.0
        self.tail_pitch_rad = p.tail_pitch_trim_rad
        self.lateral_cyclic_rad = 0.0
        self.longitudinal_cyclic_rad = 0.0
        self.ground_effect_factor = 1.0
        self._specific_force = (0.0, 0.0, -p.gravity_m_s2)
        self._truth_dirty = True

    # ------------------------------------------------------------------------------------------
    # helpers
    def _surface_at(self, north, east):
        surface = self.surface
        result = surface(north, east) if surface is not None else None
        if result is None:
            return 0.0, (0.0, 0.0, 0.0), 0.0
        return result

    def _ocv(self, soc):
        """Pack open-circuit voltage; an empty pack (SoC 0) delivers nothing."""
        table = self._ocv_table
        x = soc * 10.0
        if x <= 0.0:
            return 0.0
        if x >= 10.0:
            return table[10]
        i = int(x)
        return table[i] + (table[i + 1] - table[i]) * (x - i)

    def open_circuit_voltage_v(self) -> float:
        return self._ocv(self.soc)

    @property
    def main_inflow_ratio(self) -> float:
        """Main-rotor inflow ratio lambda_0 (induced velocity / tip speed)."""
        return self._lam_main

    @property
    def rotor_rpm(self) -> float:
        return self.rotor_speed_rad_s * 60.0 / (2.0 * math.pi)

    @property
    def collective_deg(self) -> float:
        return math.degrees(self.collective_rad)

    @property
    def servo_positions(self) -> tuple:
        """Servo outputs (lat, lon, ped, col), normalised like the controls."""
        return tuple(self._servo_pos)

    # ------------------------------------------------------------------------------------------
    # public stepping
    def step(self, controls, dt: float) -> None:
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            return
        if not 0.0 < dt < 1e3:                    # also rejects NaN and inf
            return
        lat, lon, ped, col, throttle = _sanitised_controls(controls)
        self.throttle = throttle
        substeps = int(math.ceil(dt * self.rate_hz / 1.5 - 1e-9)) if dt * self.rate_hz > 1.5 else 1
        h = dt / substeps
        servo_cmd = (lat, lon, ped, col)
        for _ in range(substeps):
            self._step_once(servo_cmd, h)
        self._truth_dirty = True

    def battery_recharge(self, power_w: float, dt: float) -> None:
        """Charge the pack with power_w (W) for dt (s); the charge current is power / open-circuit volts."""
        if not (power_w > 0.0 and dt > 0.0):
            return
        current = power_w / max(self._ocv(self.soc), self._ocv_table[0])   # empty pack charges at the knee
        self.soc = min(1.0, self.soc + current * dt / (3600.0 * self.params.battery_capacity_ah))
        self.battery_voltage_v = self._ocv(self.soc)
        self._truth_dirty = True

    @property
    def truth(self) -> TruthState:
        if self._truth_dirty:
            t = self._truth
            t.pos_ned_m = list(self.pos)
            t.vel_ned_m_s = list(self.vel)
            t.quat_wxyz = list(self.quat)
            t.omega_body_rad_s = list(self.omega)
            t.specific_force_body_m_s2 = list(self._specific_force)
            t.battery_voltage_v = self.battery_voltage_v
            t.battery_current_a = self.battery_current_a
            t.battery_remaining = self.soc
            t.on_ground = self.on_ground
            self._truth_dirty = False
        return self._truth

    # ------------------------------------------------------------------------------------------
    # one physics step
    def _servos(self, servo_cmd, h):
        """Delay -> slew limit -> second-order lag; returns the four servo outputs (normalised)."""
        p = self.params
        if self._delay_dt != h:
            self.fill_servo_delay(servo_cmd, h)
        buf = self._delay_buf
        if buf:
            i = self._delay_idx
            delayed = buf[i]
            buf[i] = servo_cmd
            i += 1
            self._delay_idx = 0 if i == len(buf) else i
        else:
            delayed = servo_cmd
        max_move = self._servo_slew_per_s * h
        wn = p.servo_lag_natural_freq_rad_s
        wn_sq = wn * wn
        two_zeta_wn = 2.0 * p.servo_lag_damping_ratio * wn
        pos, rate, ref = self._servo_pos, self._servo_rate, self._servo_ref
        lag = wn > 0.0
        for i in (0, 1, 2, 3):
            r = ref[i]
            move = delayed[i] - r
            r += max_move if move > max_move else (-max_move if move < -max_move else move)
            ref[i] = r
            if lag:
                v = rate[i] + h * (wn_sq * (r - pos[i]) - two_zeta_wn * rate[i])
                rate[i] = v
                pos[i] += h * v
            else:
                pos[i] = r
        return pos

    def _drive(self, omega_rotor, h):
        """ESC governor -> duty -> motor current (with battery sag) -> (shaft torque at the rotor, battery current).

        The governor is a PI on head speed with a back-EMF feed-forward and a soft-start ramp on the
        set-point; the motor is i = (d V_ocv - K_e w) / (R_m + d^2 R_int), i.e. the ESC as an ideal
        buck converter whose battery-side current d*i sags the pack through R_int.
        """
        p = self.params
        gear = p.motor_gear_ratio
        ke = self._back_emf_v_s
        omega_motor = omega_rotor * gear
        soc = self.soc
        if abs(soc - self._ocv_soc) > 1e-4 or soc <= 0.0:   # OCV moves slowly: refresh per 0.01 % of charge
            self._ocv_soc = soc
            self._ocv_v = self._ocv(soc)
        ocv = self._ocv_v
        nominal = p.rotor_speed_nominal_rad_s
        throttle = self.throttle
        if omega_rotor == 0.0 and throttle <= 0.0:   # parked: nothing turns, nothing flows
            self._rotor_speed_ref = 0.0
            self._gov_integral = 0.0
            self.duty = self.motor_current_a = self.battery_current_a = self.power_w = 0.0
            self.battery_voltage_v = ocv
            return 0.0, 0.0
        if throttle <= 0.0 or ocv < 1.0:
            # Motor off: the soft-start ramp restarts from the current head speed.
            self._rotor_speed_ref = omega_rotor
            self._gov_integral = 0.0
            duty = 0.0
        else:
            target = throttle * nominal
            ramp = nominal / p.governor_spool_time_s * h
            ref = self._rotor_speed_ref
            if ref < target:
                ref = ref + ramp if ref + ramp < target else target
            elif ref > target:
                ref = ref - ramp if ref - ramp > target else target
            self._rotor_speed_ref = ref
            error = (ref - omega_rotor) / nominal
            duty = ke * ref * gear / ocv + p.governor_kp * error + self._gov_integral
            if duty > 1.0:
                duty = 1.0
            elif duty < 0.0:
                duty = 0.0
            else:                                     # anti-windup: integrate only when unsaturated
                self._gov_integral += p.governor_ki_per_s * error * h
        r_int = p.battery_resistance_ohm
        motor_current = (duty * ocv - ke * omega_motor) / (p.motor_resistance_ohm + duty * duty * r_int)
        if motor_current < 0.0:                       # ESC freewheels, no regenerative braking
            motor_current = 0.0
        elif motor_current > p.esc_current_limit_a:
            motor_current = p.esc_current_limit_a
        battery_current = duty * motor_current
        shaft_torque = gear * (ke * motor_current - self._motor_friction_nm_s * omega_motor)
        self.duty = duty
        self.motor_current_a = motor_current
        self.battery_current_a = battery_current
        self.battery_voltage_v = ocv - battery_current * r_int
        self.power_w = self.battery_voltage_v * battery_current
        return shaft_torque, battery_current

    def _gear_contact(self, r, pd, vel, omega_ned, h, surface_down, surface_vel, surface_yaw_rate):
        """Ground contact: spring-damper normal force and elasto-plastic Coulomb friction per contact
        point (four skid points, plus rotor head, tail and nose for a helicopter on its side or back),
        with velocities relative to the (possibly moving, yawing) surface.

        Returns (force_n, force_e, force_d, moment_n, moment_e, moment_d) in NED about the CG, or
        None when no point touches.  Friction is a tangential spring anchored to the surface at
        touchdown and capped at mu N: it holds a resting helicopter without creep on an
        accelerating deck, and slides (re-anchoring) once mu N is exceeded.
        """
        anchors = self._anchors
        if pd + self._contact_reach_m <= surface_down:   # no point can reach the surface
            if self.on_ground:                        # just lifted off: release the friction springs
                for j in range(len(anchors)):
                    anchors[j] = 0.0
            return None
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = r
        # Velocities relative to the surface: the CG's, and the body rate minus the surface's yaw rate,
        # so a contact point moves relative to the surface at rel_cg + rel_omega x offset.
        rel_cg_n = vel[0] - surface_vel[0]
        rel_cg_e = vel[1] - surface_vel[1]
        rel_cg_d = vel[2] - surface_vel[2]
        on_n, on_e, on_d = omega_ned
        on_d -= surface_yaw_rate
        k, c = self._gear_k, self._gear_c
        mu = self.params.gear_friction_coeff
        fn = fe = fd = mn = me = md = 0.0
        touching = False
        j = -2
        for bx, by, bz in self._contact_points:
            j += 2
            o_d = r31 * bx + r32 * by + r33 * bz
            depth = pd + o_d - surface_down
            if depth <= 0.0:
                if anchors[j] or anchors[j + 1]:
                    anchors[j] = anchors[j + 1] = 0.0
                continue
            touching = True
            if depth > _MAX_GEAR_DEPTH_M:             # surface met from the side, not from above:
                depth = _MAX_GEAR_DEPTH_M             # bound the push instead of launching the body
            o_n = r11 * bx + r12 * by + r13 * bz
            o_e = r21 * bx + r22 * by + r23 * bz
            rel_n = rel_cg_n + on_e * o_d - on_d * o_e
            rel_e = rel_cg_e + on_d * o_n - on_n * o_d
            rel_d = rel_cg_d + on_n * o_e - on_e * o_n
            normal = k * depth + c * rel_d
            if normal < 0.0:
                normal = 0.0
            limit = mu * normal
            limit_sq = limit * limit
            sn = anchors[j] + rel_n * h
            se = anchors[j + 1] + rel_e * h
            spring_sq = k * k * (sn * sn + se * se)
            if spring_sq > limit_sq:                  # slipping: drag the anchor along
                scale = limit / _sqrt(spring_sq)
                sn *= scale
                se *= scale
            anchors[j] = sn
            anchors[j + 1] = se
            tn = -k * sn - c * rel_n
            te = -k * se - c * rel_e
            t_sq = tn * tn + te * te
            if t_sq > limit_sq:
                scale = limit / _sqrt(t_sq)
                tn *= scale
                te *= scale
            fn += tn
            fe += te
            fd -= normal
            mn -= o_e * normal + o_d * te
            me += o_d * tn + o_n * normal
            md += o_n * te - o_e * tn
        if not touching:
            return None
        return fn, fe, fd, mn, me, md

    def _step_once(self, servo_cmd, h):
        p = self.params
        lat_s, lon_s, ped_s, col_s = self._servos(servo_cmd, h)
        theta0 = col_s * p.collective_range_rad
        delta_lat = lat_s * p.cyclic_range_rad
        delta_lon = lon_s * p.cyclic_range_rad
        theta_tail = p.tail_pitch_trim_rad + ped_s * p.tail_pitch_range_rad

        pn, pe, pd = self.pos
        vn, ve, vd = self.vel
        qw, qx, qy, qz = self.quat
        wp, wq, wr = self.omega
        omega_rotor = self.rotor_speed_rad_s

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

        # Surface below and wind.
        surface = self.surface
        result = surface(pn, pe) if surface is not None else None
        if result is None:
            surface_down, surface_vel, surface_yaw_rate = 0.0, _ZERO3, 0.0
        else:
            surface_down, surface_vel, surface_yaw_rate = result
        if self.wind is not None:
            alt_agl = surface_down - pd
            wind_n, wind_e, wind_d = self.wind.step(h, alt_agl if alt_agl > 0.0 else 0.0, self._airspeed)
        else:
            wind_n = wind_e = wind_d = 0.0
        an, ae, ad = vn - wind_n, ve - wind_e, vd - wind_d
        self._airspeed = _sqrt(an * an + ae * ae + ad * ad)
        ua = r11 * an + r21 * ae + r31 * ad          # air-relative velocity in body axes
        va = r12 * an + r22 * ae + r32 * ad
        wa = r13 * an + r23 * ae + r33 * ad

        # Ground effect (Cheeseman-Bennett) as an induced-inflow factor, rotor height clamped >= R/2.
        radius = p.main_radius_m
        hub_height = surface_down - (pd - p.hub_height_m * r33)
        if hub_height < 0.5 * radius:
            hub_height = 0.5 * radius
        ratio = radius / (4.0 * hub_height)
        ground_factor = 1.0 - ratio * ratio

        # Main rotor.
        tip = omega_rotor * radius
        thrust, torque_main, lam = rotor_thrust_torque(
            theta0, tip, ua * ua + va * va, wa, self._lam_main, ground_factor, *self._main)
        self._lam_main = lam
        induced_m_s = lam * tip

        # Tail rotor: in-plane flow (u, w) and axial flow along +y at the tail, (0, 0, -h) x omega terms.
        l_tr, h_tr = p.tail_arm_m, p.tail_height_m
        v_tail = va - l_tr * wr + h_tr * wp
        u_tail = ua - h_tr * wq
        w_tail = wa + l_tr * wq
        tail_tip = omega_rotor * p.tail_gear_ratio * p.tail_radius_m
        tail_thrust, torque_tail, lam_t = rotor_thrust_torque(
            theta_tail, tail_tip, u_tail * u_tail + w_tail * w_tail, v_tail, self._lam_tail, 1.0, *self._tail)
        self._lam_tail = lam_t

        # Body forces and moments about the CG from the rotors (small TPP angles, 5.2) ...
        a1 = self.flap_a1_rad
        b1 = self.flap_b1_rad
        hub_moment = p.hub_stiffness_nm_per_rad + thrust * p.hub_height_m
        fx = -thrust * a1
        fy = thrust * b1 - tail_thrust
        fz = -thrust
        ml = hub_moment * b1 - h_tr * tail_thrust
        mm = hub_moment * a1
        mn = l_tr * tail_thrust
        # ... the fuselage in the main-rotor downwash ...
        rho_half = 0.5 * p.air_density_kg_m3
        w_wash = wa - induced_m_s
        v_inf = _sqrt(ua * ua + va * va + w_wash * w_wash)
        fx -= rho_half * p.fuselage_area_x_m2 * ua * v_inf
        fy -= rho_half * p.fuselage_area_y_m2 * va * v_inf
        fz -= rho_half * p.fuselage_area_z_m2 * w_wash * v_inf
        # ... and the fin, part of it in the tail-rotor wash that blows toward +y (fin blockage).
        v_fin = va - p.fin_arm_m * wr + p.fin_height_m * wp - p.fin_wash_fraction * lam_t * tail_tip
        fin_y = -rho_half * p.fin_area_m2 * (p.fin_lift_slope_per_rad * abs(ua) * v_fin + abs(v_fin) * v_fin)
        fy += fin_y
        ml += p.fin_height_m * fin_y
        mn -= p.fin_arm_m * fin_y

        # Drive.  Its yaw reaction on the fuselage is the net torque that reaches the main rotor
        # (clockwise rotor -> nose-left reaction); it equals -Q_mr in steady state and also
        # yaws the fuselage during spool-up.
        shaft_torque, battery_current = self._drive(omega_rotor, h)
        friction = p.drivetrain_friction_nm if omega_rotor > 0.0 else 0.0   # bearings, gear mesh
        mn -= shaft_torque - friction - p.tail_gear_ratio * torque_tail

        # Gear contact, forces in NED; omega in NED for the contact-point velocities.
        omega_n = r11 * wp + r12 * wq + r13 * wr
        omega_e = r21 * wp + r22 * wq + r23 * wr
        omega_d = r31 * wp + r32 * wq + r33 * wr
        contact = self._gear_contact((r11, r12, r13, r21, r22, r23, r31, r32, r33), pd,
                                     (vn, ve, vd), (omega_n, omega_e, omega_d), h,
                                     surface_down, surface_vel, surface_yaw_rate)
        inv_m = self._inv_mass
        if contact is None:
            self.on_ground = False
            cfn = cfe = cfd = 0.0
        else:
            self.on_ground = True
            cfn, cfe, cfd, cmn, cme, cmd = contact
            ml += r11 * cmn + r21 * cme + r31 * cmd
            mm += r12 * cmn + r22 * cme + r32 * cmd
            mn += r13 * cmn + r23 * cme + r33 * cmd
            fx += r11 * cfn + r21 * cfe + r31 * cfd       # fold into body force: one rotation below
            fy += r12 * cfn + r22 * cfe + r32 * cfd
            fz += r13 * cfn + r23 * cfe + r33 * cfd
        # Specific force (what an accelerometer at the CG reads) in body axes.
        self._specific_force = (fx * inv_m, fy * inv_m, fz * inv_m)

        # --- integrate: velocities first (semi-implicit Euler) ---
        vn += h * (r11 * fx + r12 * fy + r13 * fz) * inv_m
        ve += h * (r21 * fx + r22 * fy + r23 * fz) * inv_m
        vd += h * ((r31 * fx + r32 * fy + r33 * fz) * inv_m + self._gravity)
        ixx, iyy, izz = p.inertia_xx_kg_m2, p.inertia_yy_kg_m2, p.inertia_zz_kg_m2
        wp += h * (ml + (iyy - izz) * wq * wr) / ixx
        wq += h * (mm + (izz - ixx) * wr * wp) / iyy
        wr += h * (mn + (ixx - iyy) * wp * wq) / izz
        self.pos = [pn + h * vn, pe + h * ve, pd + h * vd]
        self.vel = [vn, ve, vd]
        self.omega = [wp, wq, wr]
        self.quat = _rotate_quaternion(qw, qx, qy, qz, wp, wq, wr, h)
        self._advance_flapping(wp, wq, ua, va, wa, tip, theta0, lam, delta_lat, delta_lon, h)

        # Rotor speed and battery.
        omega_rotor += (h * (shaft_torque - friction - torque_main - p.tail_gear_ratio * torque_tail)
                        / self._drive_inertia)
        if omega_rotor < 0.5 and shaft_torque <= 0.0:
            omega_rotor = 0.0                         # stiction: friction holds the last slow turns
        self.rotor_speed_rad_s = omega_rotor
        soc = self.soc - battery_current * h / (3600.0 * p.battery_capacity_ah)
        self.soc = soc if soc > 0.0 else 0.0

        # Diagnostics.
        self.time_s += h
        self.shaft_power_w = shaft_torque * omega_rotor
        self.main_thrust_n = thrust
        self.main_torque_nm = torque_main
        self.tail_thrust_n = tail_thrust
        self.tail_torque_nm = torque_tail
        self.collective_rad = theta0
        self.tail_pitch_rad = theta_tail
        self.lateral_cyclic_rad = delta_lat
        self.longitudinal_cyclic_rad = delta_lon
        self.ground_effect_factor = ground_factor
        self.wind_ned_m_s = (wind_n, wind_e, wind_d)

    def _advance_flapping(self, wp, wq, ua, va, wa, tip, theta0, lam, delta_lat, delta_lon, h):
        """First-order TPP flapping (5.3), exact exponential over the step with the new body rates.

        Sign resolution: with a1 positive aft (X = -T a1), blow-back tilts the disc *away* from the
        relative wind, so a1 grows with u (+ term) and b1 falls with v (- term).  The reference's a1
        equation carries a minus on its speed term, which contradicts its own b1 equation.
        Below half head speed the time constant stops growing and the gyroscopic -p, -q and the speed
        terms fade out, so a stopping rotor's blades come to rest on the shaft instead of staying fixed
        in space or being blown about at a huge advance ratio.  The flap angles stop at the hub's limit.
        """
        if tip <= 1.0 and self.flap_a1_rad == 0.0 and self.flap_b1_rad == 0.0:
            return                                    # parked rotor at rest on the shaft
        p = self.params
        speed_ratio = self.rotor_speed_rad_s / p.rotor_speed_nominal_rad_s
        if speed_ratio < 0.5:
            spin = 2.0 * speed_ratio
            tau = 2.0 * p.flap_time_constant_nominal_s
        else:
            spin = 1.0
            tau = p.flap_time_constant_nominal_s / speed_ratio
        cyclic_gain = p.cyclic_flap_gain * speed_ratio * speed_ratio
        if tip > 1.0:
            mu_x = ua / tip
            mu_y = va / tip
            mu_z = wa / tip
            mu_sq = mu_x * mu_x + mu_y * mu_y
            if mu_sq > 0.25:                          # same validity limit mu <= 0.5 as the thrust
                shrink = 0.5 / _sqrt(mu_sq)
                mu_x *= shrink
                mu_y *= shrink
                mu_sq = 0.25
            if mu_z > 0.5:
                mu_z = 0.5
            elif mu_z < -0.5:
                mu_z = -0.5
            mu = _sqrt(mu_sq)
            d_flap_d_mu = 2.0 * p.blowback_factor * (4.0 * theta0 / 3.0 - lam)
            d_a1_d_muz = (p.blowback_factor * 16.0 * mu_sq * (1.0 if mu_x >= 0.0 else -1.0)
                          / ((1.0 - 0.5 * mu_sq) * (8.0 * mu + self._main[0])))
            a1_speed = spin * (d_flap_d_mu * mu_x + d_a1_d_muz * mu_z)
            b1_speed = -spin * d_flap_d_mu * mu_y
        else:
            a1_speed = b1_speed = 0.0
        decay = _exp(-h / tau)
        a1_ss = -spin * tau * wq + a1_speed + cyclic_gain * delta_lon
        b1_ss = -spin * tau * wp + b1_speed + cyclic_gain * delta_lat
        a1 = a1_ss + (self.flap_a1_rad - a1_ss) * decay
        b1 = b1_ss + (self.flap_b1_rad - b1_ss) * decay
        if tip <= 1.0 and abs(a1) < 1e-9 and abs(b1) < 1e-9:
            a1 = b1 = 0.0                             # settled on the shaft: lets the parked fast path start
        limit = p.flap_limit_rad                      # flapping stop of the hub
        self.flap_a1_rad = limit if a1 > limit else (-limit if a1 < -limit else a1)
        self.flap_b1_rad = limit if b1 > limit else (-limit if b1 < -limit else b1)

    # ------------------------------------------------------------------------------------------
    # state access for diagnostics, trimming and linearisation (not used by the world)
    def get_state(self) -> list:
        return [*self.pos, *self.vel, *self.quat, *self.omega, self.flap_a1_rad, self.flap_b1_rad,
                self.rotor_speed_rad_s, self._gov_integral, self._rotor_speed_ref, self.soc,
                self._lam_main, self._lam_tail, *self._servo_pos, *self._servo_rate, *self._servo_ref]

    def set_state(self, x) -> None:
        x = [float(v) for v in x]
        self.pos, self.vel, self.quat, self.omega = x[0:3], x[3:6], x[6:10], x[10:13]
        (self.flap_a1_rad, self.flap_b1_rad, self.rotor_speed_rad_s, self._gov_integral,
         self._rotor_speed_ref, self.soc, self._lam_main, self._lam_tail) = x[13:21]
        self._servo_pos, self._servo_rate, self._servo_ref = x[21:25], x[25:29], x[29:33]
        self._truth_dirty = True

    def fill_servo_delay(self, servo_cmd, dt: float) -> None:
        """Fill the servo delay line with one command (servo_cmd = lat, lon, ped, col), e.g. when
        starting a test or a scenario in trimmed flight."""
        n = int(round(self.params.servo_delay_s / dt))
        self._delay_buf = [tuple(float(v) for v in servo_cmd)] * n
        self._delay_idx = 0
        self._delay_dt = dt

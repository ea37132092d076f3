/* The helicopter plant: equations of motion, servos, drive, gear contact, and the step around them
 * (control sanitising, substeps, servo delay line, deck and wind look-ups). Model, signs and
 * integrator: bridge/plants/heli.py's module docstring. Array layouts: bridge/plants/heli_physics.py,
 * whose constants the enums below mirror (coop_heli_layout lets it check the sizes).
 *
 * The arithmetic keeps the operation order of the Python source it was ported from, so a run is
 * bit-for-bit what that source computed.
 */
#include <math.h>

#include "plantlib.h"

enum {
    PN, PE, PD, VN, VE, VD, QW, QX, QY, QZ, WP, WQ, WR, A1, B1, ROTOR, GOV_I, ROTOR_REF, SOC,
    LAM_MAIN, LAM_TAIL, SERVO_POS, SERVO_RATE = SERVO_POS + 4, SERVO_REF = SERVO_RATE + 4,
    N_STATE = SERVO_REF + 4
};

enum {
    OCV_SOC, OCV_V, AIRSPEED, ON_GROUND, THROTTLE, TIME_S, DUTY, MOTOR_I, BATTERY_I, BATTERY_V, POWER,
    SHAFT_POWER, MAIN_THRUST, MAIN_TORQUE, TAIL_THRUST, TAIL_TORQUE, COLLECTIVE, TAIL_PITCH, LAT_CYCLIC,
    LON_CYCLIC, GROUND_FACTOR, FORCE_X, FORCE_Y, FORCE_Z, WIND_N, WIND_E, WIND_D,
    SPLIT_DT, SPLIT_N, SPLIT_H,              /* the last dt and its substeps (count, length) */
    DELAY_DT, DELAY_HEAD, DELAY_LEN,         /* the servo delay line: its substep, next slot, length */
    DECK_AGE,                                /* time since the deck table was set */
    N_AUX
};

enum {
    K_COLLECTIVE_RANGE, K_CYCLIC_RANGE, K_TAIL_TRIM, K_TAIL_RANGE, K_MAIN_RADIUS, K_HUB_HEIGHT, K_TAIL_ARM,
    K_TAIL_HEIGHT, K_TAIL_GEAR, K_TAIL_RADIUS, K_HUB_STIFFNESS, K_RHO, K_FUS_X, K_FUS_Y, K_FUS_Z, K_FIN_ARM,
    K_FIN_HEIGHT, K_FIN_WASH, K_FIN_AREA, K_FIN_SLOPE, K_DRIVETRAIN_FRICTION, K_INV_MASS, K_GRAVITY, K_IXX,
    K_IYY, K_IZZ, K_DRIVE_INERTIA, K_CAPACITY_AH, K_MAIN_A_SIGMA, K_MAIN_CT_MAX, K_MAIN_PROFILE_CQ,
    K_MAIN_RHO_AREA, K_TAIL_A_SIGMA, K_TAIL_CT_MAX, K_TAIL_PROFILE_CQ, K_TAIL_RHO_AREA, K_GEAR_K, K_GEAR_C,
    K_GEAR_MU, K_CONTACT_REACH, K_SERVO_SLEW, K_SERVO_WN, K_SERVO_ZETA, K_MOTOR_GEAR, K_BACK_EMF,
    K_ROTOR_NOMINAL, K_SPOOL_TIME, K_GOV_KP, K_GOV_KI, K_BATTERY_R, K_MOTOR_R, K_ESC_LIMIT, K_MOTOR_FRICTION,
    K_FLAP_TAU, K_CYCLIC_FLAP_GAIN, K_BLOWBACK, K_FLAP_LIMIT, K_SERVO_DELAY, K_RATE_HZ, K_MAX_GEAR_DEPTH,
    K_OCV, N_CONSTANTS = K_OCV + 11          /* the pack's open-circuit volts at SoC 0.0, 0.1, ..., 1.0 */
};

void coop_heli_layout(int *sizes)
{
    sizes[0] = N_STATE;
    sizes[1] = N_AUX;
    sizes[2] = N_CONSTANTS;
    sizes[3] = COOP_TRUTH_N;
    sizes[4] = COOP_DECK_N;
}

double coop_heli_ocv(const double *k, double soc)
{
    double x = soc * 10.0;
    if (x <= 0.0)                            /* an empty pack delivers nothing */
        return 0.0;
    if (x >= 10.0)
        return k[K_OCV + 10];
    int i = (int)x;
    return k[K_OCV + i] + (k[K_OCV + i + 1] - k[K_OCV + i]) * (x - i);
}

/* Blade-element thrust with momentum inflow (Gavrilets 5.2): thrust, torque, and the new inflow
 * ratio in *lam (its previous value warm-starts one Newton step on the momentum equation).
 * axial_m_s is the velocity opposite to the thrust (descending raises thrust); ground_factor (<= 1)
 * scales the induced inflow. */
static void rotor_thrust_torque(double theta_rad, double tip_speed_m_s, double inplane_sq_m2_s2,
                                double axial_m_s, double *lam_io, double ground_factor, double a_sigma,
                                double ct_max, double profile_cq, double rho_area, double radius_m,
                                double *thrust_n, double *torque_nm)
{
    if (tip_speed_m_s < 1.0) {               /* stopped rotor: no aerodynamic model, keep the old inflow */
        *thrust_n = *torque_nm = 0.0;
        return;
    }
    double lam = *lam_io;
    double inv_tip = 1.0 / tip_speed_m_s;
    double mu_sq = inplane_sq_m2_s2 * inv_tip * inv_tip;
    if (mu_sq > 0.25)                        /* validity limit mu <= 0.5 (also bounds a slow rotor in wind) */
        mu_sq = 0.25;
    double mu_z = axial_m_s * inv_tip;
    double ct0 = 0.5 * a_sigma * theta_rad * (1.0 / 3.0 + 0.5 * mu_sq);
    double ct1 = 0.25 * a_sigma;
    /* One Newton step per physics step on lam = k C_T(lam) / (2 sqrt(mu^2 + (lam - mu_z)^2)):
     * warm-started it converges within a few steps (~ms), much faster than real inflow builds up
     * (~0.05 s), and has the exact momentum solution as its fixed point. */
    double half_k = 0.5 * ground_factor;
    double d = lam - mu_z;
    double s = sqrt(mu_sq + d * d);
    if (s < 1e-4)
        s = 1e-4;
    double ct = ct0 + ct1 * (mu_z - lam);
    double df = 1.0 + half_k * ct1 / s + half_k * ct * d / (s * s * s);
    if (df < 0.2)                            /* vortex-ring-like corner: keep Newton from running away */
        df = 0.2;
    double step = (lam - half_k * ct / s) / df;
    if (step > 0.02)
        step = 0.02;
    else if (step < -0.02)
        step = -0.02;
    lam -= step;
    ct = ct0 + ct1 * (mu_z - lam);
    if (ct > ct_max)
        ct = ct_max;
    else if (ct < -ct_max)
        ct = -ct_max;
    double tip_sq_rho_area = rho_area * tip_speed_m_s * tip_speed_m_s;
    double cq = ct * (lam - mu_z) + profile_cq * (1.0 + 7.0 / 3.0 * mu_sq);
    *thrust_n = ct * tip_sq_rho_area;
    *torque_nm = cq * tip_sq_rho_area * radius_m;
    *lam_io = lam;
}

/* Slew limit -> second-order lag of servo i on its (already delayed) command. */
static void servo(double *x, const double *k, int i, double command, double h)
{
    double max_move = k[K_SERVO_SLEW] * h;
    double wn = k[K_SERVO_WN];
    double wn_sq = wn * wn;
    double two_zeta_wn = 2.0 * k[K_SERVO_ZETA] * wn;
    double r = x[SERVO_REF + i];
    double move = command - r;
    r += move > max_move ? max_move : (move < -max_move ? -max_move : move);
    x[SERVO_REF + i] = r;
    if (wn > 0.0) {
        double v = x[SERVO_RATE + i] + h * (wn_sq * (r - x[SERVO_POS + i]) - two_zeta_wn * x[SERVO_RATE + i]);
        x[SERVO_RATE + i] = v;
        x[SERVO_POS + i] += h * v;
    } else {
        x[SERVO_POS + i] = r;
    }
}

/* ESC governor -> duty -> motor current (with battery sag): the shaft torque at the rotor, and the
 * battery current in *battery_current.
 * The governor is a PI on head speed with a back-EMF feed-forward and a soft-start ramp on the
 * set-point; the motor is i = (d V_ocv - K_e w) / (R_m + d^2 R_int), i.e. the ESC as an ideal buck
 * converter whose battery-side current d*i sags the pack through R_int. */
static double drive(double *x, double *aux, const double *k, double omega_rotor, double h,
                    double *battery_current)
{
    double gear = k[K_MOTOR_GEAR];
    double ke = k[K_BACK_EMF];
    double omega_motor = omega_rotor * gear;
    double soc = x[SOC];
    if (fabs(soc - aux[OCV_SOC]) > 1e-4 || soc <= 0.0) {   /* OCV moves slowly: refresh per 0.01 % of charge */
        aux[OCV_SOC] = soc;
        aux[OCV_V] = coop_heli_ocv(k, soc);
    }
    double ocv = aux[OCV_V];
    double nominal = k[K_ROTOR_NOMINAL];
    double throttle = aux[THROTTLE];
    if (omega_rotor == 0.0 && throttle <= 0.0) {           /* parked: nothing turns, nothing flows */
        x[ROTOR_REF] = 0.0;
        x[GOV_I] = 0.0;
        aux[DUTY] = aux[MOTOR_I] = aux[BATTERY_I] = aux[POWER] = 0.0;
        aux[BATTERY_V] = ocv;
        *battery_current = 0.0;
        return 0.0;
    }
    double duty;
    if (throttle <= 0.0 || ocv < 1.0) {
        /* Motor off: the soft-start ramp restarts from the current head speed. */
        x[ROTOR_REF] = omega_rotor;
        x[GOV_I] = 0.0;
        duty = 0.0;
    } else {
        double target = throttle * nominal;
        double ramp = nominal / k[K_SPOOL_TIME] * h;
        double ref = x[ROTOR_REF];
        if (ref < target)
            ref = ref + ramp < target ? ref + ramp : target;
        else if (ref > target)
            ref = ref - ramp > target ? ref - ramp : target;
        x[ROTOR_REF] = ref;
        double error = (ref - omega_rotor) / nominal;
        duty = ke * ref * gear / ocv + k[K_GOV_KP] * error + x[GOV_I];
        if (duty > 1.0)
            duty = 1.0;
        else if (duty < 0.0)
            duty = 0.0;
        else                                                /* anti-windup: integrate only when unsaturated */
            x[GOV_I] += k[K_GOV_KI] * error * h;
    }
    double r_int = k[K_BATTERY_R];
    double motor_current = (duty * ocv - ke * omega_motor) / (k[K_MOTOR_R] + duty * duty * r_int);
    if (motor_current < 0.0)                                /* ESC freewheels, no regenerative braking */
        motor_current = 0.0;
    else if (motor_current > k[K_ESC_LIMIT])
        motor_current = k[K_ESC_LIMIT];
    double current = duty * motor_current;
    double shaft_torque = gear * (ke * motor_current - k[K_MOTOR_FRICTION] * omega_motor);
    aux[DUTY] = duty;
    aux[MOTOR_I] = motor_current;
    aux[BATTERY_I] = current;
    aux[BATTERY_V] = ocv - current * r_int;
    aux[POWER] = aux[BATTERY_V] * current;
    *battery_current = current;
    return shaft_torque;
}

/* The surface under the helicopter: its height (down) and its motion. */
typedef struct {
    double down, vn, ve, vd, yaw_rate;
} surface;

/* Ground contact: spring-damper normal force and elasto-plastic Coulomb friction per contact point
 * (four skid points, plus rotor head, tail and nose for a helicopter on its side or back), with
 * velocities relative to the (possibly moving, yawing) surface. Returns whether any point touches;
 * force and moment (NED, about the CG) are added to f and m.
 * Friction is a tangential spring anchored to the surface at touchdown and capped at mu N: it holds
 * a resting helicopter without creep on an accelerating deck, and slides (re-anchoring) once mu N
 * is exceeded. */
static int gear_contact(const coop_heli *h, const surface *s, const double r[3][3], double pd,
                        double vn, double ve, double vd, double omega_n, double omega_e, double omega_d,
                        double dt, double *f, double *m)
{
    const double *k = h->k;
    double *anchors = h->anchors;
    if (pd + k[K_CONTACT_REACH] <= s->down) {   /* no point can reach the surface */
        if (h->aux[ON_GROUND] != 0.0)           /* just lifted off: release the friction springs */
            for (int j = 0; j < 2 * h->n_contacts; j++)
                anchors[j] = 0.0;
        return 0;
    }
    /* Velocities relative to the surface: the CG's, and the body rate minus the surface's yaw
     * rate, so a contact point moves relative to the surface at rel_cg + rel_omega x offset. */
    double rel_cg_n = vn - s->vn, rel_cg_e = ve - s->ve, rel_cg_d = vd - s->vd;
    double on_n = omega_n, on_e = omega_e, on_d = omega_d - s->yaw_rate;
    double gk = k[K_GEAR_K], gc = k[K_GEAR_C], mu = k[K_GEAR_MU];
    double max_depth = k[K_MAX_GEAR_DEPTH];
    double fn = 0.0, fe = 0.0, fd = 0.0, mn = 0.0, me = 0.0, md = 0.0;
    int touching = 0;
    for (int point = 0; point < h->n_contacts; point++) {
        int j = 2 * point;
        const double *b = h->contacts + 3 * point;
        double bx = b[0], by = b[1], bz = b[2];
        double o_d = r[2][0] * bx + r[2][1] * by + r[2][2] * bz;
        double depth = pd + o_d - s->down;
        if (depth <= 0.0) {
            anchors[j] = anchors[j + 1] = 0.0;
            continue;
        }
        touching = 1;
        if (depth > max_depth)               /* surface met from the side, not from above: */
            depth = max_depth;               /* bound the push instead of launching the body */
        double o_n = r[0][0] * bx + r[0][1] * by + r[0][2] * bz;
        double o_e = r[1][0] * bx + r[1][1] * by + r[1][2] * bz;
        double rel_n = rel_cg_n + on_e * o_d - on_d * o_e;
        double rel_e = rel_cg_e + on_d * o_n - on_n * o_d;
        double rel_d = rel_cg_d + on_n * o_e - on_e * o_n;
        double normal = gk * depth + gc * rel_d;
        if (normal < 0.0)
            normal = 0.0;
        double limit = mu * normal;
        double limit_sq = limit * limit;
        double sn = anchors[j] + rel_n * dt;
        double se = anchors[j + 1] + rel_e * dt;
        double spring_sq = gk * gk * (sn * sn + se * se);
        if (spring_sq > limit_sq) {          /* slipping: drag the anchor along */
            double scale = limit / sqrt(spring_sq);
            sn *= scale;
            se *= scale;
        }
        anchors[j] = sn;
        anchors[j + 1] = se;
        double tn = -gk * sn - gc * rel_n;
        double te = -gk * se - gc * rel_e;
        double t_sq = tn * tn + te * te;
        if (t_sq > limit_sq) {
            double scale = limit / sqrt(t_sq);
            tn *= scale;
            te *= scale;
        }
        fn += tn;
        fe += te;
        fd -= normal;
        mn -= o_e * normal + o_d * te;
        me += o_d * tn + o_n * normal;
        md += o_n * te - o_e * tn;
    }
    f[0] = fn, f[1] = fe, f[2] = fd;
    m[0] = mn, m[1] = me, m[2] = md;
    return touching;
}

/* q (x) exp(omega h / 2) for a constant body rate, renormalised (norm drift ~1e-16 per step). */
static void rotate_quaternion(double *x, double h)
{
    double qw = x[QW], qx = x[QX], qy = x[QY], qz = x[QZ];
    double wp = x[WP], wq = x[WQ], wr = x[WR];
    double rate = sqrt(wp * wp + wq * wq + wr * wr);
    double half_angle = 0.5 * rate * h;
    double s, c;
    if (half_angle > 1e-9) {
        s = sin(half_angle) / rate;
        c = cos(half_angle);
    } else {
        s = 0.5 * h;
        c = 1.0;
    }
    double dx = wp * s, dy = wq * s, dz = wr * s;
    double nw = qw * c - qx * dx - qy * dy - qz * dz;
    double nx = qw * dx + qx * c + qy * dz - qz * dy;
    double ny = qw * dy - qx * dz + qy * c + qz * dx;
    double nz = qw * dz + qx * dy - qy * dx + qz * c;
    double inv_norm = 1.0 / sqrt(nw * nw + nx * nx + ny * ny + nz * nz);
    x[QW] = nw * inv_norm;
    x[QX] = nx * inv_norm;
    x[QY] = ny * inv_norm;
    x[QZ] = nz * inv_norm;
}

/* First-order TPP flapping (5.3), exact exponential over the step with the new body rates.
 * Sign resolution: with a1 positive aft (X = -T a1), blow-back tilts the disc *away* from the
 * relative wind, so a1 grows with u (+ term) and b1 falls with v (- term); the reference's a1
 * equation carries a minus on its speed term, which contradicts its own b1 equation.
 * Below half head speed the time constant stops growing and the gyroscopic -p, -q and the speed
 * terms fade out, so a stopping rotor's blades come to rest on the shaft instead of staying fixed
 * in space or being blown about at a huge advance ratio. The flap angles stop at the hub's limit. */
static void advance_flapping(double *x, const double *k, double ua, double va, double wa, double tip,
                             double theta0, double lam, double delta_lat, double delta_lon, double h)
{
    if (tip <= 1.0 && x[A1] == 0.0 && x[B1] == 0.0)
        return;                              /* parked rotor at rest on the shaft */
    double speed_ratio = x[ROTOR] / k[K_ROTOR_NOMINAL];
    double spin, tau;
    if (speed_ratio < 0.5) {
        spin = 2.0 * speed_ratio;
        tau = 2.0 * k[K_FLAP_TAU];
    } else {
        spin = 1.0;
        tau = k[K_FLAP_TAU] / speed_ratio;
    }
    double cyclic_gain = k[K_CYCLIC_FLAP_GAIN] * speed_ratio * speed_ratio;
    double blowback = k[K_BLOWBACK];
    double a1_speed, b1_speed;
    if (tip > 1.0) {
        double mu_x = ua / tip, mu_y = va / tip, mu_z = wa / tip;
        double mu_sq = mu_x * mu_x + mu_y * mu_y;
        if (mu_sq > 0.25) {                  /* same validity limit mu <= 0.5 as the thrust */
            double shrink = 0.5 / sqrt(mu_sq);
            mu_x *= shrink;
            mu_y *= shrink;
            mu_sq = 0.25;
        }
        if (mu_z > 0.5)
            mu_z = 0.5;
        else if (mu_z < -0.5)
            mu_z = -0.5;
        double mu = sqrt(mu_sq);
        double d_flap_d_mu = 2.0 * blowback * (4.0 * theta0 / 3.0 - lam);
        double d_a1_d_muz = (blowback * 16.0 * mu_sq * (mu_x >= 0.0 ? 1.0 : -1.0)
                             / ((1.0 - 0.5 * mu_sq) * (8.0 * mu + k[K_MAIN_A_SIGMA])));
        a1_speed = spin * (d_flap_d_mu * mu_x + d_a1_d_muz * mu_z);
        b1_speed = -spin * d_flap_d_mu * mu_y;
    } else {
        a1_speed = b1_speed = 0.0;
    }
    double decay = exp(-h / tau);
    double a1_ss = -spin * tau * x[WQ] + a1_speed + cyclic_gain * delta_lon;
    double b1_ss = -spin * tau * x[WP] + b1_speed + cyclic_gain * delta_lat;
    double a1 = a1_ss + (x[A1] - a1_ss) * decay;
    double b1 = b1_ss + (x[B1] - b1_ss) * decay;
    if (tip <= 1.0 && fabs(a1) < 1e-9 && fabs(b1) < 1e-9)
        a1 = b1 = 0.0;                       /* settled on the shaft: lets the parked fast path start */
    double limit = k[K_FLAP_LIMIT];          /* flapping stop of the hub */
    x[A1] = a1 > limit ? limit : (a1 < -limit ? -limit : a1);
    x[B1] = b1 > limit ? limit : (b1 < -limit ? -limit : b1);
}

/* Advance the state by h seconds: cmd = the delayed servo commands (lat, lon, ped, col). */
static void physics_step(coop_heli *hp, const double *cmd, const surface *sf, const double *wind, double h)
{
    double *x = hp->x, *aux = hp->aux;
    const double *k = hp->k;
    servo(x, k, 0, cmd[0], h);
    servo(x, k, 1, cmd[1], h);
    servo(x, k, 2, cmd[2], h);
    servo(x, k, 3, cmd[3], h);
    double theta0 = x[SERVO_POS + 3] * k[K_COLLECTIVE_RANGE];
    double delta_lat = x[SERVO_POS] * k[K_CYCLIC_RANGE];
    double delta_lon = x[SERVO_POS + 1] * k[K_CYCLIC_RANGE];
    double theta_tail = k[K_TAIL_TRIM] + x[SERVO_POS + 2] * k[K_TAIL_RANGE];

    double pn = x[PN], pe = x[PE], pd = x[PD];
    double vn = x[VN], ve = x[VE], vd = x[VD];
    double qw = x[QW], qx = x[QX], qy = x[QY], qz = x[QZ];
    double wp = x[WP], wq = x[WQ], wr = x[WR];
    double omega_rotor = x[ROTOR];

    /* Rotation body -> NED. */
    const double r[3][3] = {
        {1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy)},
        {2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx)},
        {2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)},
    };

    double an = vn - wind[0], ae = ve - wind[1], ad = vd - wind[2];
    aux[AIRSPEED] = sqrt(an * an + ae * ae + ad * ad);
    double ua = r[0][0] * an + r[1][0] * ae + r[2][0] * ad;    /* air-relative velocity in body axes */
    double va = r[0][1] * an + r[1][1] * ae + r[2][1] * ad;
    double wa = r[0][2] * an + r[1][2] * ae + r[2][2] * ad;

    /* Ground effect (Cheeseman-Bennett) as an induced-inflow factor, rotor height clamped >= R/2. */
    double radius = k[K_MAIN_RADIUS];
    double hub_height = sf->down - (pd - k[K_HUB_HEIGHT] * r[2][2]);
    if (hub_height < 0.5 * radius)
        hub_height = 0.5 * radius;
    double ratio = radius / (4.0 * hub_height);
    double ground_factor = 1.0 - ratio * ratio;

    /* Main rotor. */
    double tip = omega_rotor * radius;
    double thrust, torque_main;
    rotor_thrust_torque(theta0, tip, ua * ua + va * va, wa, &x[LAM_MAIN], ground_factor,
                        k[K_MAIN_A_SIGMA], k[K_MAIN_CT_MAX], k[K_MAIN_PROFILE_CQ], k[K_MAIN_RHO_AREA],
                        radius, &thrust, &torque_main);
    double lam = x[LAM_MAIN];
    double induced_m_s = lam * tip;

    /* Tail rotor: in-plane flow (u, w) and axial flow along +y at the tail, (0, 0, -h) x omega terms. */
    double l_tr = k[K_TAIL_ARM], h_tr = k[K_TAIL_HEIGHT];
    double v_tail = va - l_tr * wr + h_tr * wp;
    double u_tail = ua - h_tr * wq;
    double w_tail = wa + l_tr * wq;
    double tail_gear = k[K_TAIL_GEAR];
    double tail_tip = omega_rotor * tail_gear * k[K_TAIL_RADIUS];
    double tail_thrust, torque_tail;
    rotor_thrust_torque(theta_tail, tail_tip, u_tail * u_tail + w_tail * w_tail, v_tail, &x[LAM_TAIL], 1.0,
                        k[K_TAIL_A_SIGMA], k[K_TAIL_CT_MAX], k[K_TAIL_PROFILE_CQ], k[K_TAIL_RHO_AREA],
                        k[K_TAIL_RADIUS], &tail_thrust, &torque_tail);
    double lam_t = x[LAM_TAIL];

    /* Body forces and moments about the CG from the rotors (small TPP angles, 5.2) ... */
    double a1 = x[A1], b1 = x[B1];
    double hub_moment = k[K_HUB_STIFFNESS] + thrust * k[K_HUB_HEIGHT];
    double fx = -thrust * a1;
    double fy = thrust * b1 - tail_thrust;
    double fz = -thrust;
    double ml = hub_moment * b1 - h_tr * tail_thrust;
    double mm = hub_moment * a1;
    double mn = l_tr * tail_thrust;
    /* ... the fuselage in the main-rotor downwash ... */
    double rho_half = 0.5 * k[K_RHO];
    double w_wash = wa - induced_m_s;
    double v_inf = sqrt(ua * ua + va * va + w_wash * w_wash);
    fx -= rho_half * k[K_FUS_X] * ua * v_inf;
    fy -= rho_half * k[K_FUS_Y] * va * v_inf;
    fz -= rho_half * k[K_FUS_Z] * w_wash * v_inf;
    /* ... and the fin, part of it in the tail-rotor wash that blows toward +y (fin blockage). */
    double fin_arm = k[K_FIN_ARM], fin_height = k[K_FIN_HEIGHT];
    double v_fin = va - fin_arm * wr + fin_height * wp - k[K_FIN_WASH] * lam_t * tail_tip;
    double fin_y = -rho_half * k[K_FIN_AREA] * (k[K_FIN_SLOPE] * fabs(ua) * v_fin + fabs(v_fin) * v_fin);
    fy += fin_y;
    ml += fin_height * fin_y;
    mn -= fin_arm * fin_y;

    /* Drive. Its yaw reaction on the fuselage is the net torque that reaches the main rotor
     * (clockwise rotor -> nose-left reaction); it equals -Q_mr in steady state and also yaws the
     * fuselage during spool-up. */
    double battery_current;
    double shaft_torque = drive(x, aux, k, omega_rotor, h, &battery_current);
    double friction = omega_rotor > 0.0 ? k[K_DRIVETRAIN_FRICTION] : 0.0;   /* bearings, gear mesh */
    mn -= shaft_torque - friction - tail_gear * torque_tail;

    /* Gear contact, forces in NED; omega in NED for the contact-point velocities. */
    double omega_n = r[0][0] * wp + r[0][1] * wq + r[0][2] * wr;
    double omega_e = r[1][0] * wp + r[1][1] * wq + r[1][2] * wr;
    double omega_d = r[2][0] * wp + r[2][1] * wq + r[2][2] * wr;
    double cf[3] = {0.0, 0.0, 0.0}, cm[3] = {0.0, 0.0, 0.0};
    int touching = gear_contact(hp, sf, r, pd, vn, ve, vd, omega_n, omega_e, omega_d, h, cf, cm);
    double inv_m = k[K_INV_MASS];
    aux[ON_GROUND] = touching ? 1.0 : 0.0;
    if (touching) {
        ml += r[0][0] * cm[0] + r[1][0] * cm[1] + r[2][0] * cm[2];
        mm += r[0][1] * cm[0] + r[1][1] * cm[1] + r[2][1] * cm[2];
        mn += r[0][2] * cm[0] + r[1][2] * cm[1] + r[2][2] * cm[2];
        fx += r[0][0] * cf[0] + r[1][0] * cf[1] + r[2][0] * cf[2];   /* fold into body force: one rotation below */
        fy += r[0][1] * cf[0] + r[1][1] * cf[1] + r[2][1] * cf[2];
        fz += r[0][2] * cf[0] + r[1][2] * cf[1] + r[2][2] * cf[2];
    }
    /* Specific force (what an accelerometer at the CG reads) in body axes. */
    aux[FORCE_X] = fx * inv_m;
    aux[FORCE_Y] = fy * inv_m;
    aux[FORCE_Z] = fz * inv_m;

    /* Integrate: velocities first (semi-implicit Euler). */
    vn += h * (r[0][0] * fx + r[0][1] * fy + r[0][2] * fz) * inv_m;
    ve += h * (r[1][0] * fx + r[1][1] * fy + r[1][2] * fz) * inv_m;
    vd += h * ((r[2][0] * fx + r[2][1] * fy + r[2][2] * fz) * inv_m + k[K_GRAVITY]);
    double ixx = k[K_IXX], iyy = k[K_IYY], izz = k[K_IZZ];
    wp += h * (ml + (iyy - izz) * wq * wr) / ixx;
    wq += h * (mm + (izz - ixx) * wr * wp) / iyy;
    wr += h * (mn + (ixx - iyy) * wp * wq) / izz;
    x[PN] = pn + h * vn;
    x[PE] = pe + h * ve;
    x[PD] = pd + h * vd;
    x[VN] = vn, x[VE] = ve, x[VD] = vd;
    x[WP] = wp, x[WQ] = wq, x[WR] = wr;
    rotate_quaternion(x, h);
    advance_flapping(x, k, ua, va, wa, tip, theta0, lam, delta_lat, delta_lon, h);

    /* Rotor speed and battery. */
    omega_rotor += h * (shaft_torque - friction - torque_main - tail_gear * torque_tail) / k[K_DRIVE_INERTIA];
    if (omega_rotor < 0.5 && shaft_torque <= 0.0)
        omega_rotor = 0.0;                   /* stiction: friction holds the last slow turns */
    x[ROTOR] = omega_rotor;
    double soc = x[SOC] - battery_current * h / (3600.0 * k[K_CAPACITY_AH]);
    x[SOC] = soc > 0.0 ? soc : 0.0;

    /* Diagnostics. */
    aux[TIME_S] += h;
    aux[SHAFT_POWER] = shaft_torque * omega_rotor;
    aux[MAIN_THRUST] = thrust;
    aux[MAIN_TORQUE] = torque_main;
    aux[TAIL_THRUST] = tail_thrust;
    aux[TAIL_TORQUE] = torque_tail;
    aux[COLLECTIVE] = theta0;
    aux[TAIL_PITCH] = theta_tail;
    aux[LAT_CYCLIC] = delta_lat;
    aux[LON_CYCLIC] = delta_lon;
    aux[GROUND_FACTOR] = ground_factor;
    aux[WIND_N] = wind[0];
    aux[WIND_E] = wind[1];
    aux[WIND_D] = wind[2];
}

void coop_heli_fill_servo_delay(coop_heli *h, const double *servo_cmd, double dt)
{
    /* round half to even, as Python's round(); a line longer than the buffer (substeps shorter
     * than heli.py's SHORTEST_DELAYED_SUBSTEP_S) is cut to the buffer: a shorter delay */
    double rows = rint(h->k[K_SERVO_DELAY] / dt);
    int n = rows > 0.0 ? (rows < h->delay_capacity ? (int)rows : h->delay_capacity) : 0;
    for (int i = 0; i < n; i++)
        for (int c = 0; c < 4; c++)
            h->delay[4 * i + c] = servo_cmd[c];
    h->aux[DELAY_LEN] = n;
    h->aux[DELAY_HEAD] = 0.0;
    h->aux[DELAY_DT] = dt;
}

/* The servo commands of one delay-line length ago; servo_cmd takes their place. */
static void delay_servo_commands(coop_heli *h, const double *servo_cmd, double dt, double *delayed)
{
    double *aux = h->aux;
    if (aux[DELAY_DT] != dt)
        coop_heli_fill_servo_delay(h, servo_cmd, dt);
    int n = (int)aux[DELAY_LEN];
    if (n == 0) {
        for (int c = 0; c < 4; c++)
            delayed[c] = servo_cmd[c];
        return;
    }
    int i = (int)aux[DELAY_HEAD];
    double *slot = h->delay + 4 * i;
    for (int c = 0; c < 4; c++) {
        delayed[c] = slot[c];
        slot[c] = servo_cmd[c];
    }
    i++;
    aux[DELAY_HEAD] = i == n ? 0 : i;
}

static void substep(coop_heli *h, const double *servo_cmd, const surface *sf, double dt)
{
    double delayed[4];
    delay_servo_commands(h, servo_cmd, dt, delayed);
    double wind[3] = {0.0, 0.0, 0.0};
    if (h->wind) {
        double alt_agl = sf->down - h->x[PD];
        coop_wind_step(h->wind, h->wind_rng, dt, alt_agl > 0.0 ? alt_agl : 0.0, h->aux[AIRSPEED], wind);
    }
    physics_step(h, delayed, sf, wind, dt);
    h->aux[DECK_AGE] += dt;
}

int coop_heli_prepare(coop_heli *h, const double *controls, double dt, double *servo_cmd)
{
    if (!(dt > 0.0 && dt < 1e3))             /* also rejects NaN and inf */
        return 0;
    double *aux = h->aux;
    for (int i = 0; i < 5; i++) {            /* clamped to range, NaN -> 0 */
        double v = controls[i], low = i < 4 ? -1.0 : 0.0;
        if (v != v)
            v = 0.0;
        else if (v < low)
            v = low;
        else if (v > 1.0)
            v = 1.0;
        if (i < 4)
            servo_cmd[i] = v;
        else
            aux[THROTTLE] = v;
    }
    if (dt != aux[SPLIT_DT]) {               /* the world's step rarely changes: split it once */
        double rate = h->k[K_RATE_HZ];
        int n = dt * rate > 1.5 ? (int)ceil(dt * rate / 1.5 - 1e-9) : 1;
        aux[SPLIT_DT] = dt;
        aux[SPLIT_N] = n;
        aux[SPLIT_H] = dt / n;
    }
    return (int)aux[SPLIT_N];
}

void coop_heli_step(coop_heli *h, const double *controls, double dt)
{
    double servo_cmd[4];
    int n = coop_heli_prepare(h, controls, dt, servo_cmd);
    double sub_dt = h->aux[SPLIT_H];
    for (int i = 0; i < n; i++) {
        surface sf = {0.0, 0.0, 0.0, 0.0, 0.0};     /* no deck here: flat ground, still */
        double vel[3];
        if (coop_deck_surface(h->decks, h->n_decks, h->aux[DECK_AGE], h->x[PN], h->x[PE],
                              &sf.down, vel, &sf.yaw_rate)) {
            sf.vn = vel[0], sf.ve = vel[1], sf.vd = vel[2];
        }
        substep(h, servo_cmd, &sf, sub_dt);
    }
}

void coop_heli_substep(coop_heli *h, const double *servo_cmd, double surface_down, double surface_vn,
                       double surface_ve, double surface_vd, double surface_yaw_rate, double dt_s)
{
    surface sf = {surface_down, surface_vn, surface_ve, surface_vd, surface_yaw_rate};
    substep(h, servo_cmd, &sf, dt_s);
}

void coop_heli_truth(const coop_heli *h, double *truth)
{
    const double *x = h->x, *aux = h->aux;
    for (int i = 0; i < 3; i++) {
        truth[COOP_T_PN + i] = x[PN + i];
        truth[COOP_T_VN + i] = x[VN + i];
        truth[COOP_T_WP + i] = x[WP + i];
        truth[COOP_T_FX + i] = aux[FORCE_X + i];
    }
    for (int i = 0; i < 4; i++)
        truth[COOP_T_QW + i] = x[QW + i];
    truth[COOP_T_SOC] = x[SOC];
    truth[COOP_T_BATTERY_V] = aux[BATTERY_V];
    truth[COOP_T_BATTERY_A] = aux[BATTERY_I];
    truth[COOP_T_ON_GROUND] = aux[ON_GROUND] != 0.0 ? 1.0 : 0.0;
}

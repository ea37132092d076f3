/* The skid-steer UGV: the model and its resolutions are in bridge/plants/ugv.py's docstring, the
 * layouts of s and k in ugv.py. The arithmetic is written in the same order as the Python it replaced, with
 * Python's min/max/% semantics, so a run is bit-for-bit what that Python computed. */
#include <math.h>

#include "plantlib.h"

/* ugv.py's S_* and K_* order (coop_ugv_layout lets it check the sizes). */
enum {
    S_NORTH, S_EAST, S_YAW, S_SPEED, S_YAW_RATE, S_ACCEL,
    S_THRUST,                                   /* 4 motor-lagged commands: left 0, 1; right 2, 3 */
    S_SOC = S_THRUST + 4, S_CURRENT,
    S_STEPS,                                    /* coop_ugv_step calls that stepped */
    S_N
};
enum {
    K_MASS, K_HALF_TRACK, K_INERTIA, K_THRUST_A, K_THRUST_B, K_THRUST_C, K_DEADBAND, K_REVERSIBLE,
    K_MOTOR_LAG, K_V_NOLOAD, K_RESIST_NM, K_YAW_RESIST_RATE, K_SIDE_FRICTION,
    K_IDLE_POWER, K_DRIVE_EFFICIENCY, K_CELLS, K_CAPACITY_C,
    K_DECK_HEIGHT, K_DECK_HALF_LENGTH, K_DECK_HALF_WIDTH, K_DECK_OFFSET_X, K_GRAVITY, K_RATE_HZ,
    K_N
};

void coop_ugv_layout(int *sizes)
{
    sizes[0] = S_N;
    sizes[1] = K_N;
    sizes[2] = COOP_TRUTH_N;
    sizes[3] = COOP_DECK_N;
}

static const double PI = 3.141592653589793;      /* math.pi */

/* Python's min(a, b) and max(a, b): the first argument unless the second compares smaller (larger). */
static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double py_max(double a, double b) { return b > a ? b : a; }

/* Python's float a % b: the result takes the sign of b. */
static double py_mod(double a, double b)
{
    double m = fmod(a, b);
    if (m != 0.0) {
        if ((b < 0.0) != (m < 0.0))
            m += b;
    } else {
        m = copysign(0.0, b);
    }
    return m;
}

/* Static thrust of one thruster for a normalised command u (the paper's curve). */
static double thrust_n(const double *k, double u)
{
    double mag = fabs(u);
    if (mag <= k[K_DEADBAND])
        return 0.0;
    mag = py_min(mag, 1.0);
    double force = k[K_THRUST_A] * mag * mag + k[K_THRUST_B] * mag + k[K_THRUST_C];
    return copysign(force, u);
}

/* Open-circuit LiPo voltage, 3.5 V/cell empty to 4.2 V/cell full. */
static double battery_voltage(const double *k, double soc)
{
    return k[K_CELLS] * (3.5 + 0.7 * py_min(py_max(soc, 0.0), 1.0));
}

/* Coulomb friction per side with stiction. Side velocities couple through mass and yaw inertia:
 * dv_L = (A f_L + B f_R) dt + ..., with A = 1/m + c^2/I and B = 1/m - c^2/I. Each side's friction is
 * the force that would stop it this step, clamped to the Coulomb limit mu m g / 2 (two wheels):
 * solved exactly when both sides stick, else by projected Gauss-Seidel (contraction |B/A| = 0.39,
 * so 8 sweeps suffice). */
static void side_friction(const double *k, double v_left, double v_right, double drive_left,
                          double drive_right, double resist, double dt, double *fric_left,
                          double *fric_right)
{
    double m = k[K_MASS], inertia = k[K_INERTIA], c = k[K_HALF_TRACK];
    double diag = 1.0 / m + c * c / inertia;
    double cross = 1.0 / m - c * c / inertia;
    double yaw_term = c * resist / inertia;
    double limit = k[K_SIDE_FRICTION];
    double free_left = v_left + dt * (diag * drive_left + cross * drive_right - yaw_term);
    double free_right = v_right + dt * (cross * drive_left + diag * drive_right + yaw_term);
    double det = (diag * diag - cross * cross) * dt;
    double f_left = -(diag * free_left - cross * free_right) / det;
    double f_right = -(diag * free_right - cross * free_left) / det;
    if (!(fabs(f_left) <= limit && fabs(f_right) <= limit)) {
        for (int sweep = 0; sweep < 8; sweep++) {
            double before_left = f_left, before_right = f_right;
            f_left = py_min(py_max(-(free_left + dt * cross * f_right) / (diag * dt), -limit), limit);
            f_right = py_min(py_max(-(free_right + dt * cross * f_left) / (diag * dt), -limit), limit);
            if (f_left == before_left && f_right == before_right)    /* a fixed point */
                break;
        }
    }
    *fric_left = f_left;
    *fric_right = f_right;
}

static void drain_battery(double *s, const double *k, const double *forces, double v_left,
                          double v_right, double dt)
{
    double mech_w = (fabs(forces[0] + forces[1]) * fabs(v_left) + fabs(forces[2] + forces[3]) * fabs(v_right));
    /* Static thrust costs power too (stalled motors): ~ 4 W per newton, a DC-motor rule of thumb. */
    double stall_w = 4.0 * (fabs(forces[0]) + fabs(forces[1]) + fabs(forces[2]) + fabs(forces[3]));
    double power_w = k[K_IDLE_POWER] + (mech_w + stall_w) / k[K_DRIVE_EFFICIENCY];
    double volts = battery_voltage(k, s[S_SOC]);
    s[S_CURRENT] = power_w / volts;
    s[S_SOC] = py_max(0.0, s[S_SOC] - s[S_CURRENT] * dt / k[K_CAPACITY_C]);
}

/* One semi-implicit Euler step of length dt. */
static void step_once(double *s, const double *k, const double *commands, double dt)
{
    double alpha = k[K_MOTOR_LAG] > 0 ? dt / (k[K_MOTOR_LAG] + dt) : 1.0;
    double half = k[K_HALF_TRACK];
    double v_left = s[S_SPEED] + half * s[S_YAW_RATE];
    double v_right = s[S_SPEED] - half * s[S_YAW_RATE];
    double v_noload = k[K_V_NOLOAD];
    double *state = s + S_THRUST;
    double rolloff_left = py_max(0.0, 1.0 - fabs(v_left) / v_noload);
    double rolloff_right = py_max(0.0, 1.0 - fabs(v_right) / v_noload);
    double forces[4];
    for (int i = 0; i < 4; i++) {
        state[i] += alpha * (commands[i] - state[i]);
        forces[i] = thrust_n(k, state[i]) * (i < 2 ? rolloff_left : rolloff_right);
    }
    double drive_left = forces[0] + forces[1];
    double drive_right = forces[2] + forces[3];
    double resist = k[K_RESIST_NM] * tanh(s[S_YAW_RATE] / k[K_YAW_RESIST_RATE]);
    double fric_left, fric_right;
    side_friction(k, v_left, v_right, drive_left, drive_right, resist, dt, &fric_left, &fric_right);
    double force_total = drive_left + drive_right + fric_left + fric_right;
    double moment = half * ((drive_left + fric_left) - (drive_right + fric_right)) - resist;
    s[S_ACCEL] = force_total / k[K_MASS];
    s[S_SPEED] += s[S_ACCEL] * dt;
    s[S_YAW_RATE] += moment / k[K_INERTIA] * dt;
    if (fabs(s[S_SPEED]) < 1e-9)
        s[S_SPEED] = 0.0;
    /* Semi-implicit Euler: pose from the updated velocities. */
    s[S_YAW] = py_mod(s[S_YAW] + s[S_YAW_RATE] * dt + PI, 2 * PI) - PI;
    s[S_NORTH] += s[S_SPEED] * cos(s[S_YAW]) * dt;
    s[S_EAST] += s[S_SPEED] * sin(s[S_YAW]) * dt;
    drain_battery(s, k, forces, v_left, v_right, dt);
}

void coop_ugv_step(coop_ugv *u, const double *controls, double dt)
{
    /* Not a step: dt zero, negative or NaN (the stiction solve would divide by zero), or 1000 s and
     * more (as coop_heli_prepare; the substep count would overflow). */
    if (!(dt > 0.0 && dt < 1000.0))
        return;
    double lo = u->k[K_REVERSIBLE] != 0.0 ? -1.0 : 0.0;
    double commands[4];
    for (int i = 0; i < 4; i++) {
        double c = controls[i];
        commands[i] = c != c ? 0.0 : py_min(py_max(c, lo), 1.0);          /* NaN -> off */
    }
    long substeps = (long)py_max(1.0, ceil(dt * u->k[K_RATE_HZ] - 1e-9));     /* 1 / rate_hz at most */
    double h = dt / (double)substeps;
    for (long i = 0; i < substeps; i++)
        step_once(u->s, u->k, commands, h);
    u->s[S_STEPS] += 1.0;
}

void coop_ugv_truth(const coop_ugv *u, double *truth)
{
    const double *s = u->s, *k = u->k;
    double cy = cos(s[S_YAW]), sy = sin(s[S_YAW]);
    double half = 0.5 * s[S_YAW];
    truth[COOP_T_PN] = s[S_NORTH];
    truth[COOP_T_PE] = s[S_EAST];
    truth[COOP_T_PD] = 0.0;
    truth[COOP_T_VN] = s[S_SPEED] * cy;
    truth[COOP_T_VE] = s[S_SPEED] * sy;
    truth[COOP_T_VD] = 0.0;
    truth[COOP_T_QW] = cos(half);
    truth[COOP_T_QX] = 0.0;
    truth[COOP_T_QY] = 0.0;
    truth[COOP_T_QZ] = sin(half);
    truth[COOP_T_WP] = 0.0;
    truth[COOP_T_WQ] = 0.0;
    truth[COOP_T_WR] = s[S_YAW_RATE];
    truth[COOP_T_FX] = s[S_ACCEL];
    truth[COOP_T_FY] = s[S_SPEED] * s[S_YAW_RATE];
    truth[COOP_T_FZ] = -k[K_GRAVITY];
    truth[COOP_T_SOC] = s[S_SOC];
    truth[COOP_T_BATTERY_V] = battery_voltage(k, s[S_SOC]);
    truth[COOP_T_BATTERY_A] = s[S_CURRENT];
    truth[COOP_T_ON_GROUND] = 1.0;
}

void coop_ugv_deck(const coop_ugv *u, double *deck_row)
{
    const double *s = u->s, *k = u->k;
    deck_row[COOP_DECK_NORTH] = s[S_NORTH];
    deck_row[COOP_DECK_EAST] = s[S_EAST];
    deck_row[COOP_DECK_YAW] = s[S_YAW];
    deck_row[COOP_DECK_SPEED] = s[S_SPEED];
    deck_row[COOP_DECK_YAW_RATE] = s[S_YAW_RATE];
    deck_row[COOP_DECK_HEIGHT] = k[K_DECK_HEIGHT];
    deck_row[COOP_DECK_HALF_LENGTH] = k[K_DECK_HALF_LENGTH];
    deck_row[COOP_DECK_HALF_WIDTH] = k[K_DECK_HALF_WIDTH];
    deck_row[COOP_DECK_OFFSET_X] = k[K_DECK_OFFSET_X];
}

int coop_ugv_deck_surface(const coop_ugv *u, double north, double east, double *surface)
{
    double row[COOP_DECK_N];
    coop_ugv_deck(u, row);
    return coop_deck_surface(row, 1, 0.0, north, east, &surface[0], &surface[1], &surface[4]);
}

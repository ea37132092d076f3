"""Skid-steer UGV plant: the paper's theoretical model with the resolutions of
reference/vehicle-dynamics.md sections 3 and 6.4.

Resolutions of the paper's ambiguities (also in README "Vehicles"):
- c = 0.44 m is the HALF-track (lateral lever arm): the kinematics psi_dot = r(wL - wR)/(2c) and the
  torque c(F_L - F_R) are then consistent. I_z = m(a^2 + (2c)^2)/12 = 1.04 kg m^2.
- Thrusters 1, 2 are the left side and 3, 4 the right side (DESIGN section 3, actuator channels 0..3).
  The paper's torque sign is written for the opposite numbering; we keep its physics, not its labels:
  yaw is positive (NED, turning right) when the left side pushes harder.
- No reverse thrust by default (u in [0, 1], as in the paper); `reversible=True` allows u in [-1, 1].
- The 5 m/s top speed comes from a back-EMF roll-off, F_avail = F (1 - |v_side|/v_0). The reference's
  v_0 = 5 m/s would, with 60 N of Coulomb drag, stop the vehicle at 2.97 m/s; so v_0 is derived instead
  from the top speed: full thrust minus roll-off equals the drag at 5 m/s, v_0 = 5 / (1 - D/(4 F(1)))
  = 8.42 m/s. The consequence: "u = 0.418 holds speed" is exact only at low speed.
- Coulomb drag mu m g / 4 per wheel is applied with stiction (a side at rest stays at rest while its drive
  force is below the friction limit), solved as a small complementarity problem each step so it never
  chatters; a lateral-skid yaw resistance M_r = mu m g a / 2 opposes turning.
"""
import math
from dataclasses import dataclass

from .state import GRAVITY_M_S2, TruthState


@dataclass
class UgvParams:
    mass_kg: float = 12.247            # paper Table I
    half_track_m: float = 0.44         # paper's c, read as half-track (ref. 3.1)
    wheelbase_m: float = 0.49          # paper's a
    wheel_radius_m: float = 0.073152   # paper's r
    drag_coeff: float = 0.5            # paper's mu (tyre drag coefficient)
    thrust_a: float = 5.5              # F = a u^2 + b u + c  [N], paper
    thrust_b: float = 30.0
    thrust_c: float = 1.52
    deadband_u: float = 0.02           # below this a thruster is off (ref. 6.4)
    reversible: bool = False           # paper: no reverse (ref. 3.2)
    top_speed_m_s: float = 5.0         # paper's observed maximum (ref. 3.3)
    motor_lag_s: float = 0.05          # first-order motor lag [tune to hardware] (ref. 6.4)
    yaw_resist_rate_rad_s: float = 0.05  # smoothing rate of the skid-resistance moment (tanh)
    # Landing deck (the helicopter's pad) rigidly mounted on the body.
    deck_height_m: float = 0.45        # pad surface above ground
    deck_length_m: float = 1.0         # along body x
    deck_width_m: float = 1.0          # along body y
    deck_offset_x_m: float = 0.0       # pad centre ahead of the CG
    # Battery: 6S LiPo, 10 Ah (not in the paper; realistic for a 12 kg UGV).
    battery_capacity_ah: float = 10.0
    battery_cells: int = 6
    idle_power_w: float = 15.0
    drive_efficiency: float = 0.6

    @property
    def yaw_inertia_kg_m2(self):
        return self.mass_kg * (self.wheelbase_m ** 2 + (2 * self.half_track_m) ** 2) / 12.0

    @property
    def no_load_speed_m_s(self):
        """Side speed at which thrust vanishes, chosen so full thrust balances drag at top speed."""
        full = 4 * (self.thrust_a + self.thrust_b + self.thrust_c)
        return self.top_speed_m_s / (1.0 - 4 * self.wheel_friction_n / full)

    @property
    def wheel_friction_n(self):
        return self.drag_coeff * self.mass_kg * GRAVITY_M_S2 / 4.0

    @property
    def yaw_resist_moment_nm(self):
        return self.drag_coeff * self.mass_kg * GRAVITY_M_S2 * self.wheelbase_m / 2.0


def thrust_n(params: UgvParams, u: float) -> float:
    """Static thrust of one thruster for a normalised command u (paper's curve)."""
    mag = abs(u)
    if mag <= params.deadband_u:
        return 0.0
    mag = min(mag, 1.0)
    force = params.thrust_a * mag * mag + params.thrust_b * mag + params.thrust_c
    return math.copysign(force, u)


def throttle_for_thrust(params: UgvParams, force_n: float) -> float:
    """Inverse of thrust_n on [0, 1] (what a controller uses as feed-forward)."""
    if force_n <= 0.0:
        return 0.0
    a, b, c = params.thrust_a, params.thrust_b, params.thrust_c
    u = (-b + math.sqrt(b * b + 4 * a * max(force_n - c, 0.0))) / (2 * a)
    return min(max(u, params.deadband_u + 1e-6), 1.0)


def battery_voltage(cells: int, soc: float) -> float:
    """Open-circuit LiPo voltage: 3.5 V/cell empty to 4.2 V/cell full, roughly linear in between."""
    return cells * (3.5 + 0.7 * min(max(soc, 0.0), 1.0))


class UgvPlant:
    rate_hz = 200     # semi-implicit Euler; the fastest dynamics (50 ms motor lag) are 10 steps long
    substeps = True   # step(dt) splits a longer dt into 1 / rate_hz steps (the world may step slower)
    name = "rover"

    def __init__(self, params: UgvParams | None = None):
        self.p = params or UgvParams()
        # Derived constants, worked out once (they are properties of the parameter table).
        self.v_noload_m_s = self.p.no_load_speed_m_s
        self.resist_nm = self.p.yaw_resist_moment_nm
        self.inertia_kg_m2 = self.p.yaw_inertia_kg_m2
        self.side_friction_n = 2.0 * self.p.wheel_friction_n
        self.reset()

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad=0.0):
        self.north_m, self.east_m = float(pos_ned_m[0]), float(pos_ned_m[1])
        self.yaw_rad = yaw_rad
        self.speed_m_s = 0.0           # forward speed of the CG
        self.yaw_rate_rad_s = 0.0
        self.accel_m_s2 = 0.0
        self.thrust_state = [0.0, 0.0, 0.0, 0.0]   # motor-lagged commands
        self.soc = 1.0
        self.current_a = 0.0
        self._truth = TruthState()
        self._update_truth()

    # --- dynamics -------------------------------------------------------------------------
    def step(self, controls, dt: float) -> None:
        """Hold the controls for dt, in steps of at most 1 / rate_hz."""
        lo = -1.0 if self.p.reversible else 0.0
        commands = []
        for i in range(4):
            u = controls[i] if i < len(controls) else 0.0
            commands.append(0.0 if u != u else min(max(u, lo), 1.0))      # NaN -> off
        substeps = max(1, math.ceil(dt * self.rate_hz - 1e-9))
        h = dt / substeps
        for _ in range(substeps):
            self._step_once(commands, h)
        self._update_truth()

    def _step_once(self, commands, dt):
        p = self.p
        alpha = dt / (p.motor_lag_s + dt) if p.motor_lag_s > 0 else 1.0
        half = p.half_track_m
        v_left = self.speed_m_s + half * self.yaw_rate_rad_s
        v_right = self.speed_m_s - half * self.yaw_rate_rad_s
        v_noload = self.v_noload_m_s
        state = self.thrust_state
        rolloff_left = max(0.0, 1.0 - abs(v_left) / v_noload)
        rolloff_right = max(0.0, 1.0 - abs(v_right) / v_noload)
        forces = [0.0, 0.0, 0.0, 0.0]
        for i in range(4):
            state[i] += alpha * (commands[i] - state[i])
            forces[i] = thrust_n(p, state[i]) * (rolloff_left if i < 2 else rolloff_right)
        drive_left = forces[0] + forces[1]
        drive_right = forces[2] + forces[3]
        resist = self.resist_nm * math.tanh(self.yaw_rate_rad_s / p.yaw_resist_rate_rad_s)
        fric_left, fric_right = self._side_friction(v_left, v_right, drive_left, drive_right, resist, dt)
        force_total = drive_left + drive_right + fric_left + fric_right
        moment = half * ((drive_left + fric_left) - (drive_right + fric_right)) - resist
        self.accel_m_s2 = force_total / p.mass_kg
        self.speed_m_s += self.accel_m_s2 * dt
        self.yaw_rate_rad_s += moment / self.inertia_kg_m2 * dt
        if abs(self.speed_m_s) < 1e-9:
            self.speed_m_s = 0.0
        # Semi-implicit Euler: pose from the updated velocities.
        self.yaw_rad = (self.yaw_rad + self.yaw_rate_rad_s * dt + math.pi) % (2 * math.pi) - math.pi
        self.north_m += self.speed_m_s * math.cos(self.yaw_rad) * dt
        self.east_m += self.speed_m_s * math.sin(self.yaw_rad) * dt
        self._drain_battery(forces, v_left, v_right, dt)

    def _side_friction(self, v_left, v_right, drive_left, drive_right, resist, dt):
        """Coulomb friction per side with stiction.

        Side velocities couple through mass and yaw inertia: dv_L = (A f_L + B f_R) dt + ...,
        with A = 1/m + c^2/I and B = 1/m - c^2/I. Each side's friction is the force that would stop
        it this step, clamped to the Coulomb limit mu m g / 2 (two wheels): solved exactly when both
        sides stick, else by projected Gauss-Seidel (contraction |B/A| = 0.39, so 8 sweeps suffice).
        """
        p = self.p
        m, inertia, c = p.mass_kg, self.inertia_kg_m2, p.half_track_m
        diag = 1.0 / m + c * c / inertia
        cross = 1.0 / m - c * c / inertia
        yaw_term = c * resist / inertia
        limit = self.side_friction_n
        free_left = v_left + dt * (diag * drive_left + cross * drive_right - yaw_term)
        free_right = v_right + dt * (cross * drive_left + diag * drive_right + yaw_term)
        # Both sides sticking: the exact 2x2 solution, if within the friction limits.
        det = (diag * diag - cross * cross) * dt
        f_left = -(diag * free_left - cross * free_right) / det
        f_right = -(diag * free_right - cross * free_left) / det
        if abs(f_left) <= limit and abs(f_right) <= limit:
            return f_left, f_right
        for _ in range(8):
            before = f_left, f_right
            f_left = min(max(-(free_left + dt * cross * f_right) / (diag * dt), -limit), limit)
            f_right = min(max(-(free_right + dt * cross * f_left) / (diag * dt), -limit), limit)
            if (f_left, f_right) == before:      # a fixed point: further sweeps would not change it
                break
        return f_left, f_right

    def _drain_battery(self, forces, v_left, v_right, dt):
        p = self.p
        mech_w = (abs(forces[0] + forces[1]) * abs(v_left) + abs(forces[2] + forces[3]) * abs(v_right))
        # Static thrust costs power too (stalled motors): ~ 4 W per newton, a DC-motor rule of thumb.
        stall_w = 4.0 * (abs(forces[0]) + abs(forces[1]) + abs(forces[2]) + abs(forces[3]))
        power_w = p.idle_power_w + (mech_w + stall_w) / p.drive_efficiency
        volts = battery_voltage(p.battery_cells, self.soc)
        self.current_a = power_w / volts
        self.soc = max(0.0, self.soc - self.current_a * dt / (p.battery_capacity_ah * 3600.0))

    def battery_recharge(self, power_w: float, dt: float) -> None:
        volts = battery_voltage(self.p.battery_cells, self.soc)
        self.soc = min(1.0, self.soc + power_w / volts * dt / (self.p.battery_capacity_ah * 3600.0))

    # --- outputs --------------------------------------------------------------------------
    def _update_truth(self):
        t = self._truth
        cy, sy = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        t.pos_ned_m[0], t.pos_ned_m[1], t.pos_ned_m[2] = self.north_m, self.east_m, 0.0
        t.vel_ned_m_s[0], t.vel_ned_m_s[1], t.vel_ned_m_s[2] = self.speed_m_s * cy, self.speed_m_s * sy, 0.0
        half = 0.5 * self.yaw_rad
        t.quat_wxyz[0], t.quat_wxyz[1], t.quat_wxyz[2], t.quat_wxyz[3] = math.cos(half), 0.0, 0.0, math.sin(half)
        t.omega_body_rad_s[0], t.omega_body_rad_s[1], t.omega_body_rad_s[2] = 0.0, 0.0, self.yaw_rate_rad_s
        f = t.specific_force_body_m_s2
        f[0], f[1], f[2] = self.accel_m_s2, self.speed_m_s * self.yaw_rate_rad_s, -GRAVITY_M_S2
        t.battery_remaining = self.soc
        t.battery_voltage_v = battery_voltage(self.p.battery_cells, self.soc)
        t.battery_current_a = self.current_a
        t.on_ground = True

    @property
    def truth(self) -> TruthState:
        return self._truth

    @property
    def wheel_speeds_rad_s(self):
        """(left, right) wheel angular speeds, for odometry and the kinematic check."""
        half = self.p.half_track_m
        r = self.p.wheel_radius_m
        return ((self.speed_m_s + half * self.yaw_rate_rad_s) / r,
                (self.speed_m_s - half * self.yaw_rate_rad_s) / r)

    def deck_surface(self, north_m: float, east_m: float):
        """The pad surface under (north, east), or None when the point is off the deck.

        Returns (surface_down_m, surface_velocity_ned, yaw_rate_rad_s): what a helicopter standing
        there touches and is carried with.
        """
        p = self.p
        cy, sy = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dn, de = north_m - self.north_m, east_m - self.east_m
        along = dn * cy + de * sy - p.deck_offset_x_m
        across = -dn * sy + de * cy
        if abs(along) > p.deck_length_m / 2 or abs(across) > p.deck_width_m / 2:
            return None
        # Velocity of the deck point: v_cg + omega x r.
        vn = self.speed_m_s * cy - self.yaw_rate_rad_s * de
        ve = self.speed_m_s * sy + self.yaw_rate_rad_s * dn
        return (-p.deck_height_m, (vn, ve, 0.0), self.yaw_rate_rad_s)

    def deck_centre_ned(self):
        p = self.p
        return (self.north_m + p.deck_offset_x_m * math.cos(self.yaw_rad),
                self.east_m + p.deck_offset_x_m * math.sin(self.yaw_rad), -p.deck_height_m)

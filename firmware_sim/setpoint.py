"""What guidance asks of a vehicle's controllers: the contract between the navigator (modes,
missions, trajectories) and the per-vehicle control loops.

Rover kinds: idle | hold | track | velocity | manual.
Helicopter kinds:
  idle        disarmed: motor off, everything neutral.
  ground      armed on the ground: rotor spun up (or spinning up), collective low, no attitude control
              authority used beyond keeping the skids level; integrators held.
  trajectory  flying: position target (NED, m; any axis may be None = not controlled) with velocity and
              acceleration feed-forward (NED; None = zero), yaw (rad; None = hold current) and yaw-rate
              feed-forward. A velocity-only setpoint has target_ned None and velocity_ned set.
  attitude    offboard SET_ATTITUDE_TARGET (PX4's attitude / body-rate offboard): attitude_rad (roll,
              pitch, yaw; NED, rad) or body_rates_rad_s (p, q, r) replaces the position and velocity
              loops; thrust (normalised 0..1, PX4's collective thrust; None = the altitude loop holds
              the altitude) replaces the altitude loop. A rover never gets one (it refuses the message).
  land        descend at descent_rate_m_s over target_ned's north/east (or hold the current horizontal
              position when None), slowing for the last metre; the controller reports touchdown in
              `landed`. `target_velocity_ned` moves the landing point (a moving deck).
"""
from dataclasses import dataclass


@dataclass
class Setpoint:
    kind: str = "idle"
    target_ned: tuple | None = None
    origin_ned: tuple | None = None   # start of the straight track to the target (rover)
    speed_m_s: float = 0.0
    stop_at_target: bool = True
    yaw_rad: float | None = None
    velocity_ned: tuple | None = None
    manual: tuple | None = None   # (throttle, steering) in [-1, 1]
    next_ned: tuple | None = None     # the waypoint after a pass-through target, to slow for the corner
    accel_ned: tuple | None = None    # helicopter: acceleration feed-forward
    yaw_rate_rad_s: float = 0.0       # helicopter: yaw-rate feed-forward
    descent_rate_m_s: float = 0.5     # helicopter land
    target_velocity_ned: tuple | None = None   # helicopter land / follow: velocity of the target point
    attitude_rad: tuple | None = None          # helicopter attitude: (roll, pitch, yaw) target
    body_rates_rad_s: tuple | None = None      # helicopter attitude: (p, q, r) target instead
    thrust: float | None = None                # helicopter attitude: normalised thrust 0..1

"""The vehicle kinds of the internal plant: their physics and sensor suites, their control-cycle
(sensor) rates, their wind, and the seeds the world gives them, in one place for the world (which
steps plants itself on the PX4 simulator link) and for a vehicle hosting its own plant."""
import math
from dataclasses import dataclass

from .plants.heli import HeliPlant
from .plants.ugv import UgvParams, UgvPlant
from .sensors import LandingCamera, SensorNoise, SensorSuite
from .wind import Wind

KINDS = ("rover", "heli")
# Control-cycle (sensor) rate by vehicle: the rover's speed and heading loops run at 50 Hz
# (reference vehicle-dynamics.md 7.6: 50-100 Hz), the helicopter's rate loop at 400 Hz.
DEFAULT_SENSOR_RATE_HZ = {"rover": 50.0, "heli": 400.0}
CHARGER_POWER_W = 400.0  # the deck's charger: a 12S 5 Ah pack (222 Wh) from empty in ~35 min
_UGV = UgvParams()       # every UGV's geometry and pack (no per-vehicle plant parameters yet)


@dataclass
class WindSpec:
    speed_m_s: float = 0.0
    dir_from_deg: float = 0.0
    turbulence: str = "none"


def vehicle_seed(world_seed: int, index: int) -> int:
    """Vehicle index's seed of its sensors, plant and wind."""
    return world_seed * 1000 + index


def camera_seed(world_seed: int, index: int) -> int:
    return world_seed * 1000 + 500 + index


def make_plant(kind: str, seed: int, wind: WindSpec):
    if kind == "rover":
        return UgvPlant()
    if kind == "heli":
        return HeliPlant(seed=seed, wind=Wind(speed_m_s=wind.speed_m_s, dir_from_deg=wind.dir_from_deg,
                                              turbulence=wind.turbulence, seed=seed))
    raise ValueError(f"unknown vehicle kind {kind!r}: 'rover' or 'heli'")


def make_sensors(frame, world_seed: int, index: int, noise: SensorNoise | None):
    return SensorSuite(frame, seed=vehicle_seed(world_seed, index), noise=noise)


def make_camera(kind: str, world_seed: int, index: int):
    """The helicopter's downward landing camera (None for a rover)."""
    return LandingCamera(camera_seed(world_seed, index)) if kind == "heli" else None


def battery_capacity_ah(kind: str) -> float:
    """The pack of a vehicle kind (what a BATTERY_STATUS's current_consumed is counted against)."""
    if kind == "heli":
        from .plants.heli_params import HELI_PARAMS
        return HELI_PARAMS.battery_capacity_ah
    return _UGV.battery_capacity_ah


def deck_row(north_m, east_m, yaw_rad, speed_m_s, yaw_rate_rad_s, params=None):
    """The deck table row (plantlib.h COOP_DECK_*) of a UGV at this pose: its geometry is the UGV
    plant's own (UgvParams)."""
    p = params or _UGV
    return (north_m, east_m, yaw_rad, speed_m_s, yaw_rate_rad_s, p.deck_height_m, p.deck_length_m / 2,
            p.deck_width_m / 2, p.deck_offset_x_m)


def nearest_pad(rows, pos_ned, age_s=0.0):
    """Centre (NED) of the deck nearest to pos_ned, its rows extrapolated over age_s (what the
    helicopter's downward camera looks for)."""
    best, best_d2 = None, math.inf
    for north, east, yaw, speed, yaw_rate, height, _, _, offset in rows:
        north += speed * math.cos(yaw) * age_s
        east += speed * math.sin(yaw) * age_s
        yaw += yaw_rate * age_s
        centre = (north + offset * math.cos(yaw), east + offset * math.sin(yaw), -height)
        d2 = (centre[0] - pos_ned[0]) ** 2 + (centre[1] - pos_ned[1]) ** 2
        if d2 < best_d2:
            best, best_d2 = centre, d2
    return best

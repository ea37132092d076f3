"""The autopilot's notion of time.

Everything that acts on the vehicle (control loops, streams, mission timers, failsafes on the
vehicle's own state) runs on simulated time, taken from HIL_SENSOR.time_usec, so lockstep runs are
deterministic. Timers that wait for a *peer on the wall clock* (a GCS retry, a GCS heartbeat, offboard
setpoints, the plant link itself) use the monotonic wall clock, because at a 50x speed-up a client's
0.5 s retry is 25 s of simulated time.
"""
import time


class Clock:
    def __init__(self):
        self.sim_s = 0.0
        self.sim_valid = False

    def advance(self, time_usec: int):
        self.sim_s = time_usec * 1e-6
        self.sim_valid = True

    @staticmethod
    def wall() -> float:
        return time.monotonic()

    @property
    def boot_ms(self) -> int:
        return int(self.sim_s * 1000) & 0xFFFFFFFF

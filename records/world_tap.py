"""The world's side of recording, through the two hooks a lockstep world offers:

  world.tap(vehicle_index, "in" | "out", raw bytes)  every plant-link read and write, world side
  world.observers: callable(world) after each physics step, here for ground truth at truth_rate_hz

The world's "out" (sensors, grants) is the vehicle's "in": records are filed in the vehicle's direction, as
the autopilots' own taps are. Only world.time_s, world.tap_time_s (the simulated time a packet is stamped with), world.step_count,
world.dt and each
world.slots[i].truth (pos_ned_m, vel_ned_m_s, quat_wxyz, battery_remaining) are read.
"""
from . import tap as tapwire

TRUTH_RATE_HZ = 50.0
PLANT_LINK = "plant"


class WorldTap:
    def __init__(self, world, address, sysids, truth_rate_hz=TRUTH_RATE_HZ):
        """sysids[i]: the MAVLink system id of the world's vehicle i."""
        self.world = world
        self.sysids = list(sysids)
        self.sender = tapwire.TapSender(address, 0, lambda: world.tap_time_s)
        self.every = max(1, round(1.0 / (truth_rate_hz * world.dt))) if truth_rate_hz > 0 else 0
        world.tap = self.packet
        if self.every:
            world.observers.append(self.observe)

    def packet(self, index, direction, data):
        vehicle_direction = 1 if direction == "in" else 0      # world "in" = autopilot "out"
        self.sender.add(tapwire.KIND_PACKET, self.sysids[index], vehicle_direction, PLANT_LINK, data)

    def observe(self, world):
        if world.step_count % self.every:
            return
        sim_us = int(round(world.time_s * 1e6))
        for i, slot in enumerate(world.slots):
            t = slot.truth
            payload = tapwire.TRUTH.pack(*t.pos_ned_m, *t.vel_ned_m_s, *t.quat_wxyz, t.battery_remaining)
            self.sender.add(tapwire.KIND_TRUTH, self.sysids[i], 0, "truth", payload, sim_us=sim_us)

    @property
    def dropped(self):
        return self.sender.dropped

    def close(self):
        self.world.tap = None
        if self.observe in self.world.observers:
            self.world.observers.remove(self.observe)
        self.sender.close()

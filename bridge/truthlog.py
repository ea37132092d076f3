"""Ground-truth CSV of every vehicle, written by the world (for determinism checks and reports)."""
TRUTH_LOG_RATE_HZ = 50


class TruthLog:
    def __init__(self, path, world):
        self.file = open(path, "w")
        self.file.write("t_s,vehicle,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,qw,qx,qy,qz,battery\n")
        self.every = max(1, round(1.0 / (TRUTH_LOG_RATE_HZ * world.dt)))
        world.observers.append(self)

    def __call__(self, world):
        if world.step_count % self.every:
            return
        for i, slot in enumerate(world.slots):
            t = slot.truth
            values = [*t.pos_ned_m, *t.vel_ned_m_s, *t.quat_wxyz, t.battery_remaining]
            self.file.write(f"{world.time_s:.4f},{i}," + ",".join(repr(v) for v in values) + "\n")

    def close(self):
        self.file.close()

"""A MAVLink-agnostic UDP relay between the vehicles and a GCS that can cut one vehicle's link for a
while, or drop a share of the datagrams both ways (a bad radio, seeded): real network faults on real
sockets, for the planner's link-loss tests and the lossy-transfer tests.

Vehicles send to `listen_port`; each vehicle's traffic goes on to the GCS from a socket of its own,
so the GCS still sees one address per vehicle; replies go back the same way.
"""
import random
import select
import socket
import threading
import time


class Relay:
    def __init__(self, listen_port, gcs_port, loss_probability=0.0, seed=0):
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", listen_port))
        self.gcs = ("127.0.0.1", gcs_port)
        self.back = {}            # vehicle address -> socket towards the GCS
        self.sysid_of = {}        # vehicle address -> MAVLink system id (from its frames)
        self.cut = {}             # sysid -> wall time the cut ends
        self.dropped = 0
        self.loss_probability = loss_probability
        self.rng = random.Random(seed)
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def cut_link(self, sysid, seconds):
        self.cut[sysid] = time.monotonic() + seconds

    def _is_cut(self, addr):
        end = self.cut.get(self.sysid_of.get(addr))
        if end is not None and time.monotonic() < end:
            return True
        return self.loss_probability > 0 and self.rng.random() < self.loss_probability

    def _run(self):
        while self.running:
            sockets = [self.front, *self.back.values()]
            ready, _, _ = select.select(sockets, [], [], 0.1)
            for sock in ready:
                data, addr = sock.recvfrom(65536)
                if sock is self.front:
                    if len(data) > 5 and data[0] == 0xFD:
                        self.sysid_of.setdefault(addr, data[5])
                    back = self.back.get(addr)
                    if back is None:
                        back = self.back[addr] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        back.bind(("127.0.0.1", 0))
                    if self._is_cut(addr):
                        self.dropped += 1
                        continue
                    back.sendto(data, self.gcs)
                else:
                    vehicle = next(a for a, s in self.back.items() if s is sock)
                    if self._is_cut(vehicle):
                        self.dropped += 1
                        continue
                    self.front.sendto(data, vehicle)

    def close(self):
        self.running = False
        self.thread.join()
        self.front.close()
        for s in self.back.values():
            s.close()

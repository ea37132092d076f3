"""python -m tests.fuzz.world_alone --kind heli --port P: a world serving one vehicle's plant port
(the PX4 simulator link, TCP) with no autopilot of its own, so a fuzzer can be its one client (on
a stack's plant port the connected autopilot would have it refuse a stranger). Paced at real time
so it idles while nobody is connected; stops on SIGTERM.
"""
import argparse
import signal

from bridge.world import VehicleSpec, World


def main():
    ap = argparse.ArgumentParser(prog="python -m tests.fuzz.world_alone", description=__doc__)
    ap.add_argument("--kind", default="heli", choices=["heli", "rover"])
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--speedup", type=float, default=1.0)
    args = ap.parse_args()
    world = World([VehicleSpec(args.kind, args.port)], speedup=args.speedup, log=lambda t: print(t, flush=True))
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    print(f"[world] serving the {args.kind} plant port on TCP {args.port}", flush=True)
    try:
        world.run(should_stop=lambda: bool(stopping))
    finally:
        world.close()
    print("[world] stopped", flush=True)


if __name__ == "__main__":
    main()

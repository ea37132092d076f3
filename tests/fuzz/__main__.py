"""python -m tests.fuzz: the long fuzz run (`make fuzz`). Every target gets --frames frames (default
1,000,000): the GCS, MAVSDK and TCP ports of a live helicopter autopilot, the plant port of a live
world, and the X-Plane decoder. Hypothesis draws a corpus from the dialect's strategies, a seeded mixer
multiplies it (corpus.py); then the acknowledged writes (writes.py) and the final checks. Prints
progress (frames/s) and a summary table; exits 1 on any crash, traceback, lost process or change
nobody acknowledged. The same --seed sends the same frames.
"""
import argparse
import random
import sys
import tempfile
import time

from . import corpus, harness, writes
from . import strategies as S


def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1_000_000, help="frames per target (default 1,000,000)")
    ap.add_argument("--targets", default=",".join(harness.TARGETS),
                    help=f"comma-separated, of {','.join(harness.TARGETS)} (default all)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the corpus and the mixer (default 0)")
    ap.add_argument("--corpus", type=int, default=2000, help="examples hypothesis draws per target (default 2000)")
    ap.add_argument("--writes", type=int, default=500,
                    help="PARAM_SETs, and a tenth as many list writes, in the writes phase (default 500)")
    ap.add_argument("--batch", type=int, default=200, help="frames between two synchronisations (default 200)")
    ap.add_argument("--instance-offset", type=int, default=200,
                    help="the stack's instance offset: its ports and sysid (default 200, clear of the tests')")
    ap.add_argument("--work-dir", help="where the stack's logs and parameters go (default: a temporary directory)")
    return ap.parse_args(argv)


def frame_source(rig, name, args):
    if name == "xplane":
        port = rig.port("xplane")
        return corpus.DatagramMixer(corpus.collect(S.xplane_datagram(port.indices), args.corpus, args.seed),
                                    args.seed).frame
    names = rig.message_names(name)
    strategy = S.gcs_message(rig.sysid, rig.param_names) if name != "plant" else S.messages_of(names, 1)
    srcs = ((250, 190), (255, 0), (rig.sysid, 1), (1, 1)) if name != "plant" else ((rig.sysid, 1), (250, 190))
    return corpus.MessageMixer(corpus.collect(strategy, args.corpus, args.seed), rig.sysid, args.seed, srcs).frame


def writes_phase(rig, args, log):
    start = time.monotonic()
    for msg in corpus.collect(writes.param_set(rig.sysid, rig.param_names), args.writes, args.seed):
        writes.write_param(rig.client, rig.ledger, msg)
    for opening, items in corpus.collect(writes.list_write(rig.sysid), max(1, args.writes // 10), args.seed):
        writes.write_list(rig.client, rig.ledger, opening, items)
    led = rig.ledger
    log(f"writes: {led.param_writes} PARAM_SET ({led.param_changes} changed a value), {led.list_writes} list "
        f"writes ({led.lists_accepted} accepted) in {time.monotonic() - start:.1f} s")


def main(argv=None):
    args = parse_args(argv)
    names = [n.strip() for n in args.targets.split(",") if n.strip()]
    unknown = [n for n in names if n not in harness.TARGETS]
    if unknown or not names:
        sys.exit(f"error: unknown target {', '.join(unknown) or '(none)'}; known: {', '.join(harness.TARGETS)}")
    log = lambda text: print(text, flush=True)     # noqa: E731
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="coopsitl-fuzz-") as tmp:
        rig = harness.Rig(args.work_dir or tmp, offset=args.instance_offset, seed=args.seed)
        results = []
        try:
            log(f"fuzz: helicopter sysid {rig.sysid} (instance {rig.offset}), plant-port world on TCP "
                f"{rig.world_port}; {args.frames:,} frames per target, seed {args.seed}")
            for name in names:
                source = frame_source(rig, name, args)
                sizes = random.Random(args.seed).randint
                results.append(harness.fuzz_target(rig, name, source, args.frames, args.batch, log,
                                                   lambda: sizes(1, harness.FRAMES_PER_DATAGRAM)))
                log(f"{name}: done, {results[-1].frames:,} frames in {results[-1].wall_s:.1f} s")
            if any(n in names for n in ("gcs", "offboard", "tcp")) and args.writes:
                writes_phase(rig, args, log)
            final = harness.Result("checks", problems=rig.final_checks())
            tracebacks, failures = rig.new_failures()
            final.tracebacks, final.crashes = len(tracebacks), len(failures)
            final.problems += tracebacks + failures
            results.append(final)
        finally:
            rig.close()
    log("\n" + harness.summary_table(results))
    for r in results:
        for problem in r.problems[:20]:
            log(f"  {r.target}: {problem}")
    failed = [r.target for r in results if not r.ok]
    log(f"\n{'FAILED: ' + ', '.join(failed) if failed else 'no failures'} "
        f"({time.monotonic() - started:.0f} s wall)")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()

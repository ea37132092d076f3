"""python -m records: recordings of runs (run.mcap and .tlog files).

  python -m records info FILE                 what a recording holds (MCAP or tlog, complete or not)
  python -m records recover FILE [-o OUT]     rewrite a truncated MCAP (a killed run) up to its last
                                              complete chunk, with a fresh index
  python -m records record --dir DIR --listen 127.0.0.1:PORT
                                              record tap datagrams (bridge up --record starts this)
"""
import argparse
import json
import os
import signal
import socket
import sys

from .tap import parse_address

RECORDER_NICENESS = 19


def _set_niceness(niceness):
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
    except OSError:             # raising the priority again needs the privilege to; then we stay low
        pass


def cmd_record(args):
    stopping = []
    own_niceness = os.getpriority(os.PRIO_PROCESS, 0)

    def stop(*_):
        # The run is over: what is still queued and the finalising must not starve behind whatever
        # else loads the machine (at niceness 19 beside busy processes it took minutes).
        stopping.append(True)
        _set_niceness(own_niceness)
    signal.signal(signal.SIGTERM, stop)
    # Ctrl-C reaches the whole process group; the world stops us (SIGTERM) once its autopilots are done.
    signal.signal(signal.SIGINT, signal.SIG_IGN if args.fd is not None else stop)
    from .recorder import Recorder, RecorderServer
    if args.fd is not None:
        sock = socket.socket(fileno=args.fd)
    else:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(parse_address(args.listen))
        except (ValueError, OSError) as exc:
            sys.exit(f"error: --listen {args.listen}: {exc}")
    home = tuple(float(v) for v in args.home.split(",")) if args.home else None
    links = args.links.split(",") if args.links else None
    recorder = Recorder(args.dir, home=home, metadata=json.loads(args.metadata), links=links)
    server = RecorderServer(recorder, sock)
    if args.fd is None:                        # standalone: say where we listen (and that we are up)
        host, port = sock.getsockname()
        print(f"[records] recording {host}:{port} into {recorder.directory}", flush=True)
    if args.fd is not None:
        # Beside a lockstep world: the world and autopilots come first, the recorder takes the CPU
        # they leave (its socket buffer absorbs the lag), so recording barely slows the run.
        os.nice(RECORDER_NICENESS)
    parent = os.getppid()
    server.serve(lambda: bool(stopping) or (args.fd is not None and os.getppid() != parent))
    _set_niceness(own_niceness)     # also when the world died without stopping us
    server.finish()
    if server.lost_datagrams:
        print(f"[records] {server.lost_datagrams} tap datagrams lost (the recorder fell behind)", file=sys.stderr)
    return 0


def cmd_recover(args):
    from .recovery import RecoveryError, recover
    try:
        report = recover(args.file, args.output, in_place=args.in_place)
    except (OSError, RecoveryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(report.describe())
    return 0


def cmd_info(args):
    from .reader import RecordingError, open_recording
    try:
        rec = open_recording(args.file)
        print(rec.describe())
    except (OSError, RecordingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m records", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("recover", help="rewrite a truncated MCAP up to its last complete chunk, with an index")
    r.add_argument("file")
    r.add_argument("-o", "--output", help="where to write (default FILE with .recovered.mcap)")
    r.add_argument("--in-place", action="store_true", help="replace FILE (the original is kept as FILE.truncated)")
    r.set_defaults(run=cmd_recover)
    i = sub.add_parser("info", help="channels, message counts and time span of a recording")
    i.add_argument("file", help="a run.mcap, a .tlog or a run directory")
    i.set_defaults(run=cmd_info)
    rec = sub.add_parser("record", help="record tap datagrams into a run directory")
    rec.add_argument("--dir", required=True, help="run directory (run.mcap, vehicle<N>-<link>.tlog, run.json)")
    where = rec.add_mutually_exclusive_group(required=True)
    where.add_argument("--listen", metavar="HOST:PORT", help="UDP address to receive taps on")
    where.add_argument("--fd", type=int, help="an inherited, bound UDP socket (used by bridge up)")
    rec.add_argument("--home", metavar="LAT,LON,ALT_M", help="the world's origin, for LocationFix")
    rec.add_argument("--links", help="link names to keep, comma-separated (default all)")
    rec.add_argument("--metadata", default="{}", help="JSON object stored in run.json and the MCAP")
    rec.set_defaults(run=cmd_record)
    args = ap.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())

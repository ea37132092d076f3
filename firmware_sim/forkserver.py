"""python -m firmware_sim.forkserver: start autopilot processes by forking one that has already
imported everything (numpy, pymavlink's dialect, the compiled libraries, the autopilot and its plant).

`bridge up` starts one per stack and asks it for each vehicle: a fork costs milliseconds where a new
interpreter costs ~0.5 s of CPU, and the children share the imported code's pages (copy-on-write),
so a hundred autopilots start in seconds and cost a few MB each.

Control link: a Unix SOCK_SEQPACKET socket inherited as --control-fd. Requests are JSON packets,
`{"argv": [...]}` with any file descriptors to hand down attached (SCM_RIGHTS); in argv, "{fd0}",
"{fd1}", ... stand for them as the child will number them. Replies: `{"pid": N}` for each request,
and `{"exit": N, "code": C}` when a child ends (C < 0: killed by signal -C).

No autopilot outlives its stack, kill -9 of `bridge up` included: this process dies with its parent
(Linux PR_SET_PDEATHSIG, SIGKILL), and so does every child with this process. A death signal follows
only the direct parent, so each child also watches the read end of a pipe whose only write end
`bridge up` holds (--lifeline-fd): at its EOF the child kills itself, whatever became of this server.
"""
import argparse
import ctypes
import gc
import json
import os
import signal
import socket
import sys
import threading
import time

PR_SET_NAME, PR_SET_PDEATHSIG = 15, 1
MAX_FDS = 8
STOP_GRACE_S = 5.0             # for the children to stop on SIGTERM when bridge up closes the control link


def die_with_parent(sig=signal.SIGTERM):
    """Ask the kernel for `sig` when the parent process ends (and act now if it already has)."""
    parent = os.getppid()
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG)")
    if os.getppid() != parent:
        os.kill(os.getpid(), sig)


def die_with_lifeline(fd):
    """SIGKILL ourselves once the pipe's write end (held by `bridge up` alone) is closed. A thread that
    sleeps in read(2): nothing else of the process changes."""
    def watch():
        while True:
            try:
                if not os.read(fd, 1):
                    break
            except InterruptedError:
                continue
            except OSError:
                break
        os.kill(os.getpid(), signal.SIGKILL)
    threading.Thread(target=watch, name="lifeline", daemon=True).start()


def name_process(argv):
    """What `ps -o comm` and top show for a child: autopilot-heli3 (its kind and system id)."""
    def option(name, default):
        return argv[argv.index(name) + 1] if name in argv[:-1] else default
    name = f"autopilot-{option('--vehicle', 'rover')}{option('--sysid', '')}".encode()[:15]
    ctypes.CDLL(None).prctl(PR_SET_NAME, ctypes.c_char_p(name), 0, 0, 0)


def preload():
    """Everything an autopilot process imports, once, before the first fork."""
    import bridge.hosted  # noqa: F401
    import firmware_sim.__main__  # noqa: F401
    from firmware_sim.streams import git_hash8
    git_hash8()             # one `git rev-parse` for the stack, not one per vehicle


def serve(control: socket.socket, lifeline=None):
    entry = sys.modules["firmware_sim.__main__"]
    children = set()

    def reap(*_):
        while True:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            children.discard(pid)
            code = os.waitstatus_to_exitcode(status)
            try:
                control.send(json.dumps({"exit": pid, "code": code}).encode())
            except OSError:
                pass

    signal.signal(signal.SIGCHLD, reap)
    gc.freeze()            # the imported objects stay shared: no collection in a child ever touches them
    while True:
        try:
            data, fds, _, _ = socket.recv_fds(control, 65536, MAX_FDS)
        except InterruptedError:
            continue
        if not data:
            break                      # bridge up has gone: so do we (and, by their signal, the children)
        request = json.loads(data)
        argv = [arg.format(**{f"fd{i}": fd for i, fd in enumerate(fds)}) for arg in request["argv"]]
        signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGCHLD])     # reaped only once it is counted
        pid = os.fork()
        if pid == 0:
            control.close()
            signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGCHLD])
            code = run_child(entry, argv, fds, lifeline)
            os._exit(code)
        children.add(pid)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGCHLD])
        for fd in fds:
            os.close(fd)
        control.send(json.dumps({"pid": pid}).encode())
    for pid in list(children):
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    # A moment to stop cleanly; then our exit sends the rest their death signal (SIGKILL).
    deadline = time.monotonic() + STOP_GRACE_S
    while children and time.monotonic() < deadline:
        time.sleep(0.02)                   # SIGCHLD reaps them meanwhile


def run_child(entry, argv, fds, lifeline=None):
    """In the forked child: an autopilot process as `python -m firmware_sim ARGV` would be."""
    for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_DFL)
    try:
        die_with_parent(signal.SIGKILL)
        if lifeline is not None:
            die_with_lifeline(lifeline)
        name_process(argv)
        for fd in fds:
            os.set_inheritable(fd, False)
        entry.main(argv)
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, int) and exc.code is not None:
            print(exc.code, file=sys.stderr)
    except BaseException:                  # noqa: BLE001 (a child reports its own crash, then ends)
        import traceback
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    return code


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m firmware_sim.forkserver", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--control-fd", type=int, required=True, help="the inherited control socket")
    ap.add_argument("--lifeline-fd", type=int,
                    help="read end of a pipe only bridge up writes to: every child dies at its EOF")
    args = ap.parse_args(argv)
    die_with_parent(signal.SIGKILL)
    if args.lifeline_fd is not None:
        os.set_inheritable(args.lifeline_fd, False)   # the children get it by fork(), nothing by exec
    control = socket.socket(fileno=args.control_fd)
    preload()
    serve(control, args.lifeline_fd)


if __name__ == "__main__":
    main()

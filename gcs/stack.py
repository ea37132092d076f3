"""Bring up a stack (`python -m bridge up`) as a child process for a planner run, and stop it."""
import json
import os
import signal
import subprocess
import sys

from records.recorder import MANIFEST

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# `bridge up` bounds its own shutdown: 5 s for each autopilot, then up to 60 s for the recorder to
# finalise the recording. Killing it sooner leaves the recorder writing after the report is out.
STOP_TIMEOUT_S = 120.0


class Stack:
    def __init__(self, run_dir, kinds, speedup="max", seed=0, gcs_port=14600, instance_offset=0,
                 extra=(), record=True):
        self.run_dir = run_dir
        self.record = record
        self.truth_path = os.path.join(run_dir, "truth.csv")
        self.log_path = os.path.join(run_dir, "stack.log")
        cmd = [sys.executable, "-m", "bridge", "up", "--vehicles", ",".join(kinds), "--speedup", str(speedup),
               "--seed", str(seed), "--gcs-port", str(gcs_port), "--instance-offset", str(instance_offset),
               "--truth-log", self.truth_path, "--param-dir", os.path.join(run_dir, "params"), "--quiet", *extra]
        if record:
            cmd += ["--record", run_dir]     # every link and the ground truth: run.mcap, *.tlog
        self.log = open(self.log_path, "w")
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT)

    def alive(self):
        return self.proc.poll() is None

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                print("stack: stopping (finalising the recording) ...", flush=True)
                try:
                    self.proc.wait(timeout=STOP_TIMEOUT_S - 5)
                except subprocess.TimeoutExpired:
                    print(f"warning: the stack did not stop within {STOP_TIMEOUT_S:.0f} s and was killed; see "
                          f"{self.log_path}", file=sys.stderr, flush=True)
                    self.proc.kill()
                    self.proc.wait()
        self.log.close()

    def recording_incomplete(self):
        """Why the run's recording is not whole, or None (also None when not recording)."""
        if not self.record:
            return None
        try:
            with open(os.path.join(self.run_dir, MANIFEST)) as f:
                complete = json.load(f).get("complete", False)
        except (OSError, ValueError):
            complete = False
        return None if complete else (f"the recording in {self.run_dir} was not finalised "
                                      f"(python -m records recover {os.path.join(self.run_dir, 'run.mcap')})")


"""Small pymavlink helpers for tests: a GCS connection that waits for messages and sends commands, and a recorder."""
import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")     # pymavlink speaks MAVLink 1 unless told otherwise
from pymavlink import mavutil  # noqa: E402


class Client:
    def __init__(self, url, source_system=250, source_component=190):
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component, dialect="common")

    @property
    def mav(self):
        return self.conn.mav

    def wait_heartbeat(self, timeout=10):
        hb = self.conn.wait_heartbeat(timeout=timeout)
        assert hb is not None, "no HEARTBEAT from the vehicle"
        self.target = (self.conn.target_system, 1)
        return hb

    def recv(self, types, timeout=5.0, condition=None):
        """Next message of the given type(s) (that satisfies condition), or None at timeout."""
        deadline = time.monotonic() + timeout
        types = [types] if isinstance(types, str) else list(types)
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=max(0.0, deadline - time.monotonic()))
            if msg is not None and (condition is None or condition(msg)):
                return msg
        return None

    def drain(self):
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(self, command, *params, timeout=3.0, target=None):
        """COMMAND_LONG; returns the matching COMMAND_ACK (or None)."""
        p = list(params) + [0.0] * (7 - len(params))
        ts, tc = target or self.target
        self.mav.command_long_send(ts, tc, command, 0, *p)
        return self.recv("COMMAND_ACK", timeout, lambda m: m.command == command)

    def wait_ready(self, timeout=30):
        """Until SYS_STATUS reports the pre-arm check healthy (GPS fix, estimator ready)."""
        bit = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
        msg = self.recv("SYS_STATUS", timeout, lambda m: m.onboard_control_sensors_health & bit)
        assert msg is not None, "vehicle never became ready to arm"

    def close(self):
        self.conn.close()


class Recorder(threading.Thread):
    """A Client whose background thread (started by the caller) keeps every message from the autopilot (compid 1)
    of one vehicle (`sysid`), or of every vehicle on the link (None)."""

    TYPES = None                    # the message types to keep; None keeps all of them
    SUMMARY_KINDS = ("HEARTBEAT",)  # summary() shows the last message of each of these

    def __init__(self, url, sysid=None):
        super().__init__(daemon=True)
        self.client = Client(url)
        self.sysid = sysid
        self.cond = threading.Condition()
        self.msgs = []
        self.halt = threading.Event()

    def run(self):
        while not self.halt.is_set():
            msg = self.client.conn.recv_match(type=self.TYPES, blocking=True, timeout=0.2)
            if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcComponent() != 1:
                continue
            if self.sysid is not None and msg.get_srcSystem() != self.sysid:
                continue
            with self.cond:
                self.msgs.append(msg)
                self.cond.notify_all()

    def close(self):
        self.halt.set()
        self.join(timeout=2)
        self.client.close()

    def mark(self):
        with self.cond:
            return len(self.msgs)

    def since(self, mark, kind=None):
        with self.cond:
            return [m for m in self.msgs[mark:] if kind is None or m.get_type() == kind]

    def latest(self, kind):
        with self.cond:
            return next((m for m in reversed(self.msgs) if m.get_type() == kind), None)

    def wait(self, kind, condition=None, timeout=5.0, since=None, what=None):
        """First message of `kind` (after index `since`, default: from now) satisfying condition."""
        i = self.mark() if since is None else since
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                while i < len(self.msgs):
                    msg = self.msgs[i]
                    i += 1
                    if msg.get_type() == kind and (condition is None or condition(msg)):
                        return msg
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.cond.wait(min(left, 0.2))
        raise AssertionError(f"no {what or kind} within {timeout:g} s on the GCS link; {self.summary()}")

    def wait_ready(self, timeout=20.0):
        """Until a SYS_STATUS (recorded from the start) reports the pre-arm check healthy."""
        bit = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
        self.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & bit, timeout,
                  since=0, what="SYS_STATUS with PREARM_CHECK healthy")

    def summary(self):
        """The last message of each of SUMMARY_KINDS, for failure reports."""
        return "; ".join(f"last {kind} {self.latest(kind)}" for kind in self.SUMMARY_KINDS)


class Link(Recorder):
    """A Recorder that waits for the vehicle's first HEARTBEAT, records from then on in the background,
    and sends commands to it (to `sysid`'s autopilot when given, else to the first vehicle heard)."""

    def __init__(self, url, sysid=None):
        super().__init__(url, sysid)
        self.client.wait_heartbeat()
        self.target = (sysid, 1) if sysid is not None else self.client.target
        self.mav = self.client.mav
        self.start()

    def send_command(self, command, *params, frame=None, x=0, y=0, z=0.0):
        """COMMAND_LONG, or COMMAND_INT in `frame`; returns the mark before it, to wait for its ACK from."""
        p = list(params) + [0.0] * (7 - len(params))
        mark = self.mark()
        if frame is None:
            self.mav.command_long_send(*self.target, command, 0, *p)
        else:
            self.mav.command_int_send(*self.target, frame, command, 0, 0, *p[:4], x, y, z)
        return mark

    def command(self, command, *params, frame=None, x=0, y=0, z=0.0, timeout=3.0):
        """send_command(); returns its COMMAND_ACK."""
        mark = self.send_command(command, *params, frame=frame, x=x, y=y, z=z)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout, since=mark)

"""MAVSDK test helpers: a connected System with its log captured, polling waits, and a pymavlink wire recorder."""
import contextlib
import time

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk, log_subscribe, log_unsubscribe

from geodesy import distance_m
from tests.mavclient import Recorder


def wait_until(condition, timeout, describe, interval=0.1):
    """Poll `condition()` until it is true; on timeout fail with `describe()` (called then, so it is current)."""
    start = time.monotonic()
    deadline = start + timeout
    while True:
        if condition():
            return time.monotonic() - start
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s: {describe()}")
        time.sleep(interval)


class WireRecorder(Recorder):
    """Records what the autopilot (compid 1) streams to the GCS UDP port, in a background thread."""

    TYPES = ["GLOBAL_POSITION_INT", "MISSION_ITEM_REACHED", "MISSION_CURRENT", "STATUSTEXT", "HEARTBEAT"]
    SUMMARY_KINDS = ("HEARTBEAT", "MISSION_CURRENT")
    SUMMARY_TEXTS = 8               # how many of the last STATUSTEXTs summary() shows

    def of(self, kind, since=0):
        return self.since(since, kind)

    def statustexts(self, since=0):
        return [m.text for m in self.of("STATUSTEXT", since)]

    def wait_sim_s(self, seconds, timeout=30.0):
        """Until `seconds` of the autopilot's (simulated) time have passed on the wire, however fast the
        machine runs the stack; returns the index of the first message after that moment."""
        now = self.wait("GLOBAL_POSITION_INT", timeout=timeout).time_boot_ms
        self.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms >= now + seconds * 1000.0, timeout,
                  what=f"GLOBAL_POSITION_INT {seconds:g} s of simulated time later")
        return self.mark()

    def summary(self):
        reached = [m.seq for m in self.of("MISSION_ITEM_REACHED")]
        return (f"wire: {super().summary()}; MISSION_ITEM_REACHED seqs {reached}; "
                f"STATUSTEXTs {self.statustexts()[-self.SUMMARY_TEXTS:]}")


@contextlib.contextmanager
def mavsdk_system(stack, stack_log_chars=3000, index=0):
    """A MAVSDK instance (ground-station ids 245/190) connected to vehicle `index` of the stack (its
    offboard port); yields that vehicle's autopilot System."""
    logs = []

    def on_log(level, message, file, line):
        logs.append(f"mavsdk [{level.name}] {message}")
        return True            # keep it out of stdout; printed below, so pytest shows it on failure

    log_subscribe(on_log)
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        url = stack.mavsdk_url(index)
        result = mavsdk.add_any_connection(url)
        assert result == ConnectionResult.SUCCESS, f"add_any_connection({url}) -> {result.name}"
        system = mavsdk.first_autopilot(10.0)
        assert system is not None, (f"MAVSDK saw no autopilot (compid-1 HEARTBEAT) on {url} "
                                    f"within 10 s; stack log:\n{stack.log()[-2000:]}")
        assert system.get_system_id() == stack.sysid(index), \
            f"{url} is vehicle {stack.sysid(index)}'s port, but MAVSDK found system {system.get_system_id()}"
        yield system
    finally:
        mavsdk.destroy()
        log_unsubscribe()
        print("\n".join(logs[-300:]))
        print(f"--- stack log (tail) ---\n{stack.log()[-stack_log_chars:]}")


def health_text(telemetry):
    return f"health {telemetry.health()}"


def wait_healthy_and_armable(telemetry, timeout=20.0):
    """health() starts all false and fills in from SYS_STATUS/HOME_POSITION: poll until every flag is true."""
    def all_ok():
        h = telemetry.health()
        return all((h.is_gyrometer_calibration_ok, h.is_accelerometer_calibration_ok,
                    h.is_magnetometer_calibration_ok, h.is_local_position_ok, h.is_global_position_ok,
                    h.is_home_position_ok))
    wait_until(all_ok, timeout, lambda: f"telemetry.health() never all true: {health_text(telemetry)}")
    assert telemetry.health_all_ok(), f"health_all_ok() false although every flag is true: {health_text(telemetry)}"
    wait_until(lambda: telemetry.health().is_armable, timeout,
               lambda: f"is_armable never true (SYS_STATUS PREARM_CHECK health bit): {health_text(telemetry)}")


def wait_mode(telemetry, mode, timeout=5.0, wire=None):
    wait_until(lambda: telemetry.flight_mode() == mode, timeout,
               lambda: f"flight mode is {telemetry.flight_mode().name}, expected {mode.name}"
                       + (f"; {wire.summary()}" if wire else ""))


def dist_to(position, lat, lon):
    return distance_m(position.latitude_deg, position.longitude_deg, lat, lon)

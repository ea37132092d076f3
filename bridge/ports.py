"""Port plan of DESIGN section 1 (PX4 multi-vehicle convention), shared by bring-up and docs."""
from dataclasses import dataclass


@dataclass(frozen=True)
class VehiclePorts:
    instance: int           # vehicle index + instance offset
    sysid: int
    plant_tcp: int          # bridge listens, autopilot connects
    offboard_udp: int       # autopilot sends to this port (MAVSDK listens)
    offboard_local: int     # autopilot's own UDP port for the offboard link
    gcs_udp: int            # autopilot sends to this port (QGC / MAVProxy / gcs listen)
    gcs_local: int          # autopilot's own UDP port for the GCS link
    gcs_tcp: int            # autopilot listens (MAVProxy --master tcp:...)
    xplane_udp: int         # the bridge's fixed local port towards this vehicle's X-Plane (reference §7.2)


# PX4 sends to MAVSDK's 14540+i from 14580+i; but 14580+i is instance i+40's MAVSDK port: in a stack
# that reaches instance 40, vehicles would take each other for clients. Such a stack's offboard links
# send from OFFBOARD_LOCAL_FAR+i instead (clients reply to whatever port they hear from).
OFFBOARD_LOCAL_FAR = 24000


def far_offboard(last_instance: int) -> bool:
    """Whether a stack whose highest instance is this one moves its offboard links' own ports."""
    return last_instance >= 40


def ports_for(index: int, instance_offset: int = 0, gcs_udp: int = 14550, sysid_base: int | None = None,
              far: bool = False) -> VehiclePorts:
    """Vehicle `index` of a stack: ports of instance index + instance_offset, system id
    sysid_base + index (default: the instance + 1)."""
    k = index + instance_offset
    return VehiclePorts(instance=k, sysid=(k + 1) if sysid_base is None else sysid_base + index,
                        plant_tcp=4560 + k, offboard_udp=14540 + k,
                        offboard_local=(OFFBOARD_LOCAL_FAR if far else 14580) + k, gcs_udp=gcs_udp,
                        gcs_local=18570 + k, gcs_tcp=5760 + 10 * k, xplane_udp=49100 + k)

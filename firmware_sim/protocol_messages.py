"""The few messages the autopilot sends that pymavlink's common dialect lacks: the standard-modes
messages (in its development dialect) and PROTOCOL_VERSION (300: in no dialect pymavlink 2.4 ships),
packed here from the MAVLink definition. Each packs with the common dialect's MAVLink object."""
import struct

from pymavlink.dialects.v20 import common, development

AVAILABLE_MODES_ID = development.MAVLINK_MSG_ID_AVAILABLE_MODES              # 435
CURRENT_MODE_ID = development.MAVLINK_MSG_ID_CURRENT_MODE                    # 436
AVAILABLE_MODES_MONITOR_ID = development.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR  # 437
PROTOCOL_VERSION_ID = 300


def available_modes(number_modes, mode_index, standard_mode, custom_mode, properties, name):
    return development.MAVLink_available_modes_message(number_modes, mode_index, standard_mode, custom_mode,
                                                       properties, name.encode()[:35])


def current_mode(standard_mode, custom_mode, intended_custom_mode):
    return development.MAVLink_current_mode_message(standard_mode, custom_mode, intended_custom_mode)


def available_modes_monitor(seq):
    return development.MAVLink_available_modes_monitor_message(seq)


class MAVLink_protocol_version_message(common.MAVLink_message):
    """PROTOCOL_VERSION: version, min_version, max_version (uint16), spec_version_hash and
    library_version_hash (uint8[8])."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version, min_version, max_version, spec_version_hash, library_version_hash):
        common.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, mav, force_mavlink1=False):
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version, *self.spec_version_hash,
                                     *self.library_version_hash)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def protocol_version(version, min_version, max_version, spec_hash, library_hash):
    return MAVLink_protocol_version_message(version, min_version, max_version, spec_hash, library_hash)

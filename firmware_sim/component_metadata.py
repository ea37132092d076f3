"""Component metadata (mavlink.io/en/services/component_information.html): the general metadata JSON
and the parameter metadata JSON, built from the vehicle's own parameter table and served read-only
over MAVLink FTP, and the messages that point to them: COMPONENT_METADATA (397) and the older
COMPONENT_INFORMATION (395). MAVSDK asks for 397; QGC 4.x for 397, then 395.

pymavlink 2.4's common dialect has neither message, so they are defined here, as mavgen would
generate them (the same fields, wire order and CRC extra as mavlink's common.xml).

The parameter file follows QGC's and PX4's parameter metadata schema (COMP_METADATA_TYPE_PARAMETER):
name, type, shortDesc, longDesc, units, min, max, default and enum values, taken from each
parameter's definition: its doc's "[unit]", and for integers "text: 0 label, 1 label, ..." lists.
"""
import json
import os
import re
import struct

from pymavlink.dialects.v20 import common as mavlink

from .ftp import crc32
from .params import INT32

METADATA_DIR = "metadata"        # in the FTP sandbox; read-only to clients
GENERAL_FILE, PARAMETER_FILE = "general.json", "parameters.json"
COMP_METADATA_TYPE_GENERAL, COMP_METADATA_TYPE_PARAMETER = 0, 1
URI_LEN = 100
MSG_ID_COMPONENT_INFORMATION, MSG_ID_COMPONENT_METADATA = 395, 397
GROUPS = {"MIS": "Mission", "NAV": "Mission", "RTL": "Return Mode", "MPC": "Position Control",
          "FLW": "Follow target", "COM": "Commander", "BAT": "Battery", "GF": "Geofence",
          "FD": "Failure Detector", "EKF2": "EKF2", "ATT": "Attitude Estimator", "SYS": "System",
          "CAL": "Sensor Calibration", "SITL": "Simulation"}


def _message_class(msg_id, name, crc_extra, fields):
    """A pymavlink message class for (name, C type, array length) fields given in wire order."""
    names = [f[0] for f in fields]
    fmt = "<" + "".join(f"{n}s" if n else {"uint32_t": "I"}[t] for _, t, n in fields)

    def __init__(self, *values):
        mavlink.MAVLink_message.__init__(self, msg_id, name)
        self._fieldnames = names
        self._instance_field, self._instance_offset = None, -1
        for (field, _, n), value in zip(fields, values):
            if n:             # a string: its bytes kept for packing, its text shown (as mavgen's classes do)
                raw = value.encode() if isinstance(value, str) else bytes(value)
                setattr(self, f"_{field}_raw", raw[:n])
                value = raw.split(b"\0", 1)[0].decode("ascii", errors="replace")
            setattr(self, field, value)

    def pack(self, mav, force_mavlink1=False):
        values = [getattr(self, f"_{f}_raw") if n else getattr(self, f) for f, _, n in fields]
        return self._pack(mav, crc_extra, self.unpacker.pack(*values), force_mavlink1=force_mavlink1)

    attrs = dict(id=msg_id, msgname=name, fieldnames=names, ordered_fieldnames=names,
                 fieldtypes=[t for _, t, _ in fields], fielddisplays_by_name={}, fieldenums_by_name={},
                 fieldunits_by_name={}, native_format=bytearray(fmt.replace("100s", "c"), "ascii"),
                 orders=list(range(len(fields))), lengths=[1] * len(fields),
                 array_lengths=[n for _, _, n in fields], crc_extra=crc_extra, unpacker=struct.Struct(fmt),
                 instance_field=None, instance_offset=-1, __init__=__init__, pack=pack)
    return type(f"MAVLink_{name.lower()}_message", (mavlink.MAVLink_message,), attrs)


ComponentMetadataMessage = _message_class(
    MSG_ID_COMPONENT_METADATA, "COMPONENT_METADATA", 182,
    [("time_boot_ms", "uint32_t", 0), ("file_crc", "uint32_t", 0), ("uri", "char", URI_LEN)])
# Wire order (the uint32s first); constructed with these keyword names by component_information().
ComponentInformationMessage = _message_class(
    MSG_ID_COMPONENT_INFORMATION, "COMPONENT_INFORMATION", 0,
    [("time_boot_ms", "uint32_t", 0), ("general_metadata_file_crc", "uint32_t", 0),
     ("peripherals_metadata_file_crc", "uint32_t", 0), ("general_metadata_uri", "char", URI_LEN),
     ("peripherals_metadata_uri", "char", URI_LEN)])
MESSAGES = {MSG_ID_COMPONENT_METADATA: ComponentMetadataMessage,
            MSG_ID_COMPONENT_INFORMATION: ComponentInformationMessage}


# --- the parameter metadata --------------------------------------------------------------------------
UNIT_NAMES = {"standard deviations": "SD"}     # PX4's spelling where ours is a word


def _units(doc):
    m = re.search(r"\[([^\]]+)\]", doc)
    unit = m.group(1).split(",")[0].strip() if m else None
    return UNIT_NAMES.get(unit, unit)


def _split_top(text):
    """Split at commas and semicolons outside parentheses."""
    items, depth, current = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch in ",;" and depth == 0:
            items.append(current.strip())
            current = ""
        else:
            current += ch
    return [i for i in items + [current.strip()] if i]


def _enum_values(doc):
    """'what: 0 label, 1 label, ...' -> [(0, 'label'), ...] (an item without a number continues the one before)."""
    if ":" not in doc:
        return []
    values = []
    for item in _split_top(doc.split(":", 1)[1]):
        m = re.match(r"^(-?\d+)\s*(?:=\s*)?(\D.*)$", item)
        if m:
            values.append((int(m.group(1)), m.group(2).strip()))
        elif values:
            values[-1] = (values[-1][0], f"{values[-1][1]}, {item}")
        else:
            return []
    return values if len(values) >= 2 else []


def _short_desc(doc, name, has_values):
    """The doc without its unit; of an enum's, the part before the list."""
    text = re.sub(r"\s*\[[^\]]*\]", "", doc)
    text = (text.split(":", 1)[0] if has_values else text).strip() or name
    return text[0].upper() + text[1:]


def parameter_entry(d, vehicle_group):
    listed = _enum_values(d.doc) if d.kind == INT32 else []
    entry = {"name": d.name, "type": "Int32" if d.kind == INT32 else "Float",
             "default": d.default, "group": GROUPS.get(d.name.split("_", 1)[0], vehicle_group),
             "shortDesc": _short_desc(d.doc, d.name, bool(listed)), "longDesc": d.doc}
    units = _units(d.doc)
    if units:
        entry["units"] = units
    for key, bound in (("min", d.min), ("max", d.max)):
        if bound not in (float("inf"), float("-inf")):
            entry[key] = bound
    values = listed
    if not values and d.kind == INT32 and (d.min, d.max) == (0, 1):
        values = [(0, "Disabled"), (1, "Enabled")]
    if values:
        entry["values"] = [{"value": v, "description": text} for v, text in values]
    if d.kind != INT32:
        entry["decimalPlaces"] = 3
    return entry


def parameter_metadata(defs, vehicle_group):
    return {"version": 1, "scope": "Firmware",
            "parameters": [parameter_entry(d, vehicle_group) for d in defs]}


def _encode(document):
    return json.dumps(document, indent=1, ensure_ascii=False).encode() + b"\n"


def _uri(name):
    return f"mftp://[;comp=1]/{METADATA_DIR}/{name}"


class ComponentMetadata:
    """Writes the metadata files into the FTP sandbox and builds the messages that announce them."""

    def __init__(self, ftp_root, defs, kind, firmware_version="1.15.0"):
        group = {"rover": "Rover", "heli": "Helicopter"}.get(kind, kind)
        params = _encode(parameter_metadata(defs, group))
        general = _encode({
            "version": 1, "vendorName": "coopsitl", "modelName": f"coopsitl {group}",
            "firmwareVersion": firmware_version, "hardwareVersion": "SITL",
            "metadataTypes": [{"type": COMP_METADATA_TYPE_PARAMETER, "uri": _uri(PARAMETER_FILE),
                               "fileCrc": crc32(params)}]})
        directory = os.path.join(ftp_root, METADATA_DIR)
        os.makedirs(directory, exist_ok=True)
        for name, content in ((PARAMETER_FILE, params), (GENERAL_FILE, general)):
            _write_if_changed(os.path.join(directory, name), content)
        self.general_crc = crc32(general)
        self.general_uri = _uri(GENERAL_FILE)

    def component_metadata(self, time_boot_ms):
        return ComponentMetadataMessage(time_boot_ms & 0xFFFFFFFF, self.general_crc, self.general_uri)

    def component_information(self, time_boot_ms):
        return ComponentInformationMessage(time_boot_ms & 0xFFFFFFFF, self.general_crc, 0, self.general_uri, "")


def _write_if_changed(path, content):
    """Atomically, and only when different (another process may be reading the old one)."""
    try:
        with open(path, "rb") as f:
            if f.read() == content:
                return
    except OSError:
        pass
    tmp = f"{path}.tmp"
    with open(tmp, "wb") as f:
        f.write(content)
    os.replace(tmp, path)

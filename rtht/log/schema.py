"""The MCAP log contract: topics, ros2msg schemas, CDR layouts, event encoding.

Everything a writer or a reader of an rtht log must agree on lives here, so the loop's packing
struct, replay's numpy dtype and the schema text that Foxglove decodes come from one field list
and cannot drift apart.

Messages are ros2msg schemas with little-endian CDR payloads. A CDR payload is a 4-byte
encapsulation header followed by the fields, each aligned to its own size relative to the end
of that header. The fixed-size messages (Cycle, SimTruth) are laid out so no padding is ever
needed (8-byte fields first, the two uint32 together), which is what lets one ``struct.Struct``
and one packed numpy dtype describe them exactly; an import-time check enforces it.
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

__all__ = [
    "CDR_HEADER",
    "CYCLE_DTYPE",
    "CYCLE_FIELDS",
    "CYCLE_SCHEMA",
    "CYCLE_SCHEMA_NAME",
    "CYCLE_STRUCT",
    "LOG_SCHEMA",
    "LOG_SCHEMA_NAME",
    "LEVEL_UNKNOWN",
    "LEVEL_DEBUG",
    "LEVEL_INFO",
    "LEVEL_WARNING",
    "LEVEL_ERROR",
    "LEVEL_FATAL",
    "METADATA_NAME",
    "SIM_DTYPE",
    "SIM_FIELDS",
    "SIM_SCHEMA",
    "SIM_SCHEMA_NAME",
    "SIM_STRUCT",
    "TOPIC_CYCLE",
    "TOPIC_EVENTS",
    "TOPIC_SIM",
    "decode_event",
    "decode_event_details",
    "encode_event",
    "keyword_method",
    "format_event_message",
]

TOPIC_CYCLE = "/rtht/cycle"
TOPIC_SIM = "/rtht/sim"
TOPIC_EVENTS = "/rtht/events"
METADATA_NAME = "rtht.config"

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
PROFILE = "ros2"

CYCLE_SCHEMA_NAME = "rtht_msgs/msg/Cycle"
SIM_SCHEMA_NAME = "rtht_msgs/msg/SimTruth"
LOG_SCHEMA_NAME = "foxglove_msgs/msg/Log"

#: CDR encapsulation header: representation CDR_LE (0x0001), options 0.
CDR_HEADER = b"\x00\x01\x00\x00"

# foxglove_msgs/msg/Log levels.
LEVEL_UNKNOWN = 0
LEVEL_DEBUG = 1
LEVEL_INFO = 2
LEVEL_WARNING = 3
LEVEL_ERROR = 4
LEVEL_FATAL = 5

# ros2msg type -> (struct code, numpy code, size in bytes)
_PRIMITIVES: dict[str, tuple[str, str, int]] = {
    "uint64": ("Q", "<u8", 8),
    "float64": ("d", "<f8", 8),
    "uint32": ("I", "<u4", 4),
}

# (name, ros2msg type, comment with the unit). Order is the wire order: do not reorder
# without keeping every field aligned to its size (checked below).
_CYCLE_SPEC: tuple[tuple[str, str, str], ...] = (
    ("seq", "uint64", "cycle index k"),
    ("t", "float64", "s, model time k*dt"),
    ("lateness", "float64", "s, wake-up minus deadline"),
    ("compute", "float64", "s, wake-up to command written"),
    ("state", "uint32", "safety state code"),
    ("flags", "uint32", "bit set of active limits and faults"),
    ("r1", "float64", "m, excitation demand r1"),
    ("r2", "float64", "m, excitation demand r2"),
    ("x_num", "float64", "m, numerical model interface displacement (the demand)"),
    ("v_num", "float64", "m/s, numerical model interface velocity"),
    ("r_prime", "float64", "m, MCSMD demand r' (NaN when unused)"),
    ("x_meas", "float64", "m, measured interface displacement"),
    ("f_meas", "float64", "N, measured interface force on the numerical substructure"),
    ("x2_meas", "float64", "m, measured displacement of mass A (NaN when not instrumented)"),
    ("u", "float64", "m, actuator command at the interface"),
    ("u_r2", "float64", "m, actuator command for r2"),
    ("k", "float64", "adaptive gain K (dimensionless)"),
    ("kr", "float64", "adaptive gain K_r (dimensionless)"),
    ("y_e", "float64", "C_e times the tracking error"),
)

_SIM_SPEC: tuple[tuple[str, str, str], ...] = (
    ("seq", "uint64", "cycle index k, same as /rtht/cycle seq"),
    ("x1", "float64", "m, true interface displacement"),
    ("x2", "float64", "m, true displacement of mass A"),
    ("f", "float64", "N, true interface force on the numerical substructure"),
    ("x_r2", "float64", "m, true displacement of the r2 actuator"),
    ("emu_x1", "float64", "m, emulated (whole) system: displacement of mass B"),
    ("emu_x2", "float64", "m, emulated (whole) system: displacement of mass A"),
    ("emu_f", "float64", "N, emulated (whole) system: force of spring/damper c on mass B"),
)


def _check_aligned(spec: tuple[tuple[str, str, str], ...]) -> None:
    """Refuse a field order that would need CDR padding (struct/dtype would then be wrong)."""
    offset = 0
    for name, typ, _ in spec:
        size = _PRIMITIVES[typ][2]
        if offset % size:
            raise AssertionError(f"CDR field {name!r} at offset {offset} is not {size}-aligned")
        offset += size


def _schema_text(title: str, spec: tuple[tuple[str, str, str], ...]) -> str:
    width = max(len(f"{typ} {name}") for name, typ, _ in spec)
    lines = [f"# {title}"]
    lines += [f"{f'{typ} {name}':<{width}}  # {comment}" for name, typ, comment in spec]
    return "\n".join(lines) + "\n"


def _struct(spec: tuple[tuple[str, str, str], ...]) -> struct.Struct:
    return struct.Struct("<4s" + "".join(_PRIMITIVES[typ][0] for _, typ, _ in spec))


def _dtype(spec: tuple[tuple[str, str, str], ...]) -> np.dtype:
    # "_cdr" is the encapsulation header; packed (no align) so itemsize == struct size.
    return np.dtype([("_cdr", "V4")] + [(name, _PRIMITIVES[typ][1]) for name, typ, _ in spec])


_check_aligned(_CYCLE_SPEC)
_check_aligned(_SIM_SPEC)

CYCLE_FIELDS: tuple[str, ...] = tuple(name for name, _, _ in _CYCLE_SPEC)


def keyword_method(fields: tuple[str, ...], target: str):
    """A method ``m(self, *, f1, ..., fn)`` that calls ``self.<target>(f1, ..., fn)``: the
    schema's field names become keyword-only parameters, so a record is written by name and
    Python checks every call against the field list (a missing, unknown or misspelt name is
    a TypeError), with no per-call dict. Generated once, at import."""
    names = ", ".join(fields)
    src = f"def method(self, *, {names}):\n    return self.{target}({names})\n"
    namespace: dict[str, Any] = {}
    exec(compile(src, f"<{target} by name>", "exec"), namespace)  # noqa: S102 - our own names
    return namespace["method"]
SIM_FIELDS: tuple[str, ...] = tuple(name for name, _, _ in _SIM_SPEC)

CYCLE_SCHEMA = _schema_text("rtht: one control cycle (1 per deadline). SI units.", _CYCLE_SPEC)
SIM_SCHEMA = _schema_text("rtht: simulated rig truth, one per cycle (sim backend only).", _SIM_SPEC)

#: Pack a whole Cycle CDR payload: ``CYCLE_STRUCT.pack(CDR_HEADER, seq, t, ..., y_e)``.
CYCLE_STRUCT = _struct(_CYCLE_SPEC)
#: Pack a whole SimTruth CDR payload: ``SIM_STRUCT.pack(CDR_HEADER, seq, x1, ..., emu_f)``.
SIM_STRUCT = _struct(_SIM_SPEC)

CYCLE_DTYPE = _dtype(_CYCLE_SPEC)
SIM_DTYPE = _dtype(_SIM_SPEC)

assert CYCLE_DTYPE.itemsize == CYCLE_STRUCT.size
assert SIM_DTYPE.itemsize == SIM_STRUCT.size

_TIME_DEFINITION = "int32 sec\nuint32 nanosec\n"

LOG_SCHEMA = (
    "# foxglove_msgs/msg/Log: a log message\n"
    "builtin_interfaces/Time timestamp  # timestamp of the log message\n"
    "uint8 UNKNOWN=0\n"
    "uint8 DEBUG=1\n"
    "uint8 INFO=2\n"
    "uint8 WARNING=3\n"
    "uint8 ERROR=4\n"
    "uint8 FATAL=5\n"
    "uint8 level  # log level\n"
    "string message  # log message\n"
    "string name  # process or node name\n"
    "string file  # filename\n"
    "uint32 line  # line number in the file\n"
    "\n"
    "================================================================================\n"
    "MSG: builtin_interfaces/Time\n" + _TIME_DEFINITION
)

_u32 = struct.Struct("<I")
_time_level = struct.Struct("<iIB")  # sec, nanosec at offsets 0 and 4, level at 8


def _pad4(buf: bytearray) -> None:
    # Offsets are relative to the end of the 4-byte header, which is itself 4 long, so the
    # absolute buffer length has the same residue mod 4.
    buf += b"\x00" * (-len(buf) % 4)


def _put_string(buf: bytearray, text: str) -> None:
    data = text.encode("utf-8")
    _pad4(buf)
    buf += _u32.pack(len(data) + 1)
    buf += data
    buf += b"\x00"


def encode_event(stamp_ns: int, level: int, name: str, message: str) -> bytes:
    """CDR-encode a ``foxglove_msgs/msg/Log`` event, so Foxglove shows it in its Log panel.

    Convention for rtht events:

    - ``name`` is a dotted event code: ``state``, ``fault.stroke``, ``warning.rt``,
      ``command.stop``, ... Tools filter and count events by it.
    - ``message`` is the human text, optionally followed by a newline and a one-line JSON object
      with the machine-readable details (e.g. the values that tripped a limit). Use
      :func:`decode_event_details` to split them. Non-finite floats are written as the
      ``NaN``/``Infinity`` tokens Python's ``json`` reads back.
    - ``file`` is empty and ``line`` is 0: events are not source-code log lines.

    ``stamp_ns`` is nanoseconds on the log's clock; it becomes ``timestamp`` (sec, nanosec).
    """
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    buf = bytearray(CDR_HEADER)
    buf += _time_level.pack(sec, nanosec, level)
    _put_string(buf, message)
    _put_string(buf, name)
    _put_string(buf, "")  # file
    _pad4(buf)
    buf += _u32.pack(0)  # line
    return bytes(buf)


def _get_string(data: bytes, offset: int) -> tuple[str, int]:
    offset += -(offset - 4) % 4
    (length,) = _u32.unpack_from(data, offset)
    offset += 4
    text = data[offset : offset + length - 1].decode("utf-8") if length > 1 else ""
    return text, offset + length


def decode_event(data: bytes) -> tuple[int, int, str, str]:
    """Decode a little-endian ``foxglove_msgs/msg/Log`` CDR payload.

    Returns ``(stamp_ns, level, name, message)``; the inverse of :func:`encode_event` without
    needing the ros2 dynamic decoder (replay reads many events).
    """
    if data[1] != 1:
        raise ValueError("only little-endian CDR (CDR_LE) is supported")
    sec, nanosec, level = _time_level.unpack_from(data, 4)
    message, offset = _get_string(data, 13)
    name, _ = _get_string(data, offset)
    return sec * 1_000_000_000 + nanosec, level, name, message


def format_event_message(text: str, details: dict[str, Any] | None) -> str:
    """Join human text and machine-readable details into one Log ``message`` field."""
    if not details:
        return text
    return text + "\n" + json.dumps(details, sort_keys=True, separators=(",", ":"))


def decode_event_details(message: str) -> tuple[str, dict[str, Any]]:
    """Split a Log ``message`` into ``(text, details)``; details is ``{}`` when there are none.

    The details are the last line, and only if it parses as a JSON object, so a plain message
    that happens to contain newlines or braces stays intact.
    """
    head, sep, tail = message.rpartition("\n")
    if sep and tail.startswith("{"):
        try:
            details = json.loads(tail)
        except ValueError:
            return message, {}
        if isinstance(details, dict):
            return head, details
    return message, {}

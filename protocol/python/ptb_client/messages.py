"""Encode and decode every message of the ptbd protocol (docs/protocol.md sections 1 and 5).

A message is a plain ``dict`` keyed by the IDL's member names, nested for ``header`` and the
``Percentiles`` members: ``{"header": {"protocol_version": 1, "sequence_number": 7, ...},
"speed_rad_s": 10.0, ...}``. :func:`decode` checks what a receiver must (section 5, steps 1-6
and non-finite numbers) and raises :class:`DecodeError` naming the rule.
"""

from __future__ import annotations

import math
from typing import Any, Dict

from .idl import CONSTANTS, LAYOUTS, Layout

#: The protocol version this package speaks (``Header.protocol_version``).
PROTOCOL_VERSION = 1
#: CDR little endian, options 0.
ENCAPSULATION = b"\x00\x01\x00\x00"
#: Largest payload a receiver parses.
MAX_PAYLOAD_BYTES = 4096

#: The message types (IDL struct names) that travel on their own key.
MESSAGES = (
    "DynoSetpoint",
    "DynoMeasurement",
    "DriverPedals",
    "PowertrainTelemetry",
    "DaemonState",
    "LoopStatistics",
    "DaemonView",
)

SetpointMode = CONSTANTS["SetpointMode"]
DriveMode = CONSTANTS["DriveMode"]
RunPhase = CONSTANTS["RunPhase"]
STATUS = CONSTANTS["status"]
PRESENT = CONSTANTS["present"]


class DecodeError(ValueError):
    """A payload a receiver must reject; ``rule`` is the step of docs/protocol.md section 5."""

    def __init__(self, rule: str, detail: str):
        super().__init__(f"{rule}: {detail}")
        self.rule = rule


def layout(message: str) -> Layout:
    """The layout of ``message`` (an IDL struct name)."""
    try:
        return LAYOUTS[message]
    except KeyError:
        raise ValueError(f"unknown message `{message}`: one of {', '.join(MESSAGES)}") from None


def payload_size(message: str) -> int:
    """Bytes on the wire: the encapsulation header and the body."""
    return len(ENCAPSULATION) + layout(message).size


def encode(message: str, value: Dict[str, Any]) -> bytes:
    """The payload of ``value``; a missing ``header.protocol_version`` is 1, padding is zero."""
    lay = layout(message)
    values = []
    for field in lay.fields:
        node: Any = value
        for part in field.path:
            if field.path == ("header", "protocol_version") and part not in node:
                node = PROTOCOL_VERSION
                break
            node = node[part]
        values.append(node)
    body = lay.body.pack(*values)
    return ENCAPSULATION + body + bytes(lay.size - len(body))


def decode(message: str, payload: bytes) -> Dict[str, Any]:
    """The message in ``payload``, checked as a receiver must."""
    lay = layout(message)
    n = len(payload)
    if n > MAX_PAYLOAD_BYTES:
        raise DecodeError("Oversized", f"{n} bytes > {MAX_PAYLOAD_BYTES}")
    if n < 4:
        raise DecodeError("Truncated", f"{n} bytes")
    if payload[:2] != b"\x00\x01":
        raise DecodeError("Encapsulation", f"{payload[:2].hex()} is not CDR_LE (00 01)")
    body = payload[4:]
    if len(body) >= 2:
        version = int.from_bytes(body[:2], "little")
        if version != PROTOCOL_VERSION:
            raise DecodeError("WrongVersion", f"protocol_version {version} != {PROTOCOL_VERSION}")
    if len(body) < lay.body.size:
        raise DecodeError("Truncated", f"{len(body)} body bytes < {lay.size}")
    extra = len(body) - lay.size
    if extra > 0 and not (extra <= 3 and len(body) % 4 == 0):
        raise DecodeError("TrailingBytes", f"{extra} bytes after the body")
    out: Dict[str, Any] = {}
    for field, raw in zip(lay.fields, lay.body.unpack_from(body)):
        if isinstance(raw, float) and not math.isfinite(raw):
            raise DecodeError("NonFinite", ".".join(field.path))
        node = out
        for part in field.path[:-1]:
            node = node.setdefault(part, {})
        node[field.path[-1]] = raw
    return out

"""The layouts read from the IDL against the numbers of docs/protocol.md, the IDL's own offset
comments and the documented golden bytes; encode/decode round trips and every rejection."""

from __future__ import annotations

import math
import re
import struct

import pytest

from ptb_client import idl, keys
from ptb_client.messages import MESSAGES, DecodeError, SetpointMode, decode, encode, payload_size


def test_payload_sizes_are_the_documented_ones():
    # docs/protocol.md section 1, the table of body and payload bytes.
    assert {m: payload_size(m) for m in MESSAGES} == {
        "DynoSetpoint": 76,
        "DynoMeasurement": 76,
        "DriverPedals": 68,
        "PowertrainTelemetry": 124,
        "DaemonState": 116,
        "LoopStatistics": 196,
        "DaemonView": 175,
    }


def test_offsets_agree_with_the_idl_comments():
    text = idl.IDL_PATH.read_text()
    for name, body in re.findall(r"struct\s+(\w+)\s*\{([^{}]*)\}", text):
        documented = {
            member: int(offset)
            for member, offset in re.findall(r"\w+\s+(\w+);\s*//\s*offset\s+(\d+)", body)
        }
        layout = idl.LAYOUTS[name]
        top = {}
        for f in layout.fields:
            top.setdefault(f.path[0], f.offset)
        assert documented, name
        for member, offset in documented.items():
            assert top[member] == offset, f"{name}.{member}"


def test_the_documented_setpoint_bytes():
    # docs/protocol.md 1.4 (the Rust test `setpoint_golden_bytes` proves the same bytes).
    golden = bytes.fromhex(
        "00010000" "0100000000000000" "0807060504030201" "1817161514131211"
        "000000000000f83f" "0000000000005940" "00000000000000c0" "fca9f1d24d62503f"
        "0100000000000000" "2827262524232221"
    )
    value = {
        "header": {"sequence_number": 0x0102030405060708, "publish_time_ns": 0x1112131415161718},
        "test_time_s": 1.5,
        "speed_rad_s": 100.0,
        "acceleration_rad_s2": -2.0,
        "hold_s": 0.001,
        "mode": SetpointMode["SAFE_STOP"],
        "run_id": 0x2122232425262728,
    }
    assert encode("DynoSetpoint", value) == golden
    decoded = decode("DynoSetpoint", golden)
    assert decoded["header"]["protocol_version"] == 1
    assert decoded == {**value, "header": {"protocol_version": 1, **value["header"]}}
    # And the documented struct format of section 7.
    assert golden == struct.pack(
        "<4sH6xQQddddB7xQ", b"\x00\x01\x00\x00", 1, 0x0102030405060708, 0x1112131415161718,
        1.5, 100.0, -2.0, 0.001, 1, 0x2122232425262728,
    )


def zeros(message):
    """A message of zeros (version 1) as nested dicts."""
    value: dict = {}
    for f in idl.LAYOUTS[message].fields:
        node = value
        for part in f.path[:-1]:
            node = node.setdefault(part, {})
        node[f.path[-1]] = {"boolean": False, "double": 0.0}.get(f.kind, 0)
    value["header"]["protocol_version"] = 1
    return value


@pytest.mark.parametrize("message", MESSAGES)
def test_every_message_round_trips(message):
    value = zeros(message)
    value["header"]["sequence_number"] = 42
    payload = encode(message, value)
    assert len(payload) == payload_size(message)
    assert decode(message, payload) == value
    # Up to 3 bytes of padding to a multiple of 4 are tolerated.
    padding = (-len(payload)) % 4
    if padding:
        assert decode(message, payload + bytes(padding)) == value


def test_bad_payloads_are_rejected_with_the_rule():
    good = encode("DynoMeasurement", zeros("DynoMeasurement"))
    cases = {
        "Oversized": bytes(5000),
        "Truncated": good[:40],
        "Encapsulation": b"\x00\x00" + good[2:],
        "WrongVersion": good[:4] + b"\x02\x00" + good[6:],
        "TrailingBytes": good + bytes(8),
    }
    for rule, payload in cases.items():
        with pytest.raises(DecodeError) as e:
            decode("DynoMeasurement", payload)
        assert e.value.rule == rule
    nan = zeros("DynoMeasurement")
    nan["shaft_torque_nm"] = math.nan
    with pytest.raises(DecodeError, match="NonFinite: shaft_torque_nm"):
        decode("DynoMeasurement", encode("DynoMeasurement", nan))


def test_keys():
    assert keys.key("bed1", "DynoSetpoint") == "ptb/v1/bed1/dyno/setpoint"
    assert keys.key("*", "DaemonState") == "ptb/v1/*/daemon/state"
    assert keys.daemon_control("b") == "ptb/v1/b/daemon/control"
    with pytest.raises(ValueError):
        keys.key("a/b", "DynoSetpoint")

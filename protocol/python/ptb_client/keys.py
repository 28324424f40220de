"""The key expressions of docs/protocol.md section 2: ``ptb/v1/<bed_id>/<suffix>``."""

from __future__ import annotations

import re

#: The key suffix of each message type.
SUFFIX = {
    "DynoSetpoint": "dyno/setpoint",
    "DriverPedals": "driver/pedals",
    "DynoMeasurement": "dyno/measurement",
    "PowertrainTelemetry": "powertrain/telemetry",
    "DaemonState": "daemon/state",
    "LoopStatistics": "daemon/loop",
    "DaemonView": "daemon/view",
}

_BED_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def validate_bed_id(bed_id: str) -> str:
    """``bed_id`` if it is a valid bed id (1-64 of A-Z a-z 0-9 _ -), else ValueError."""
    if not _BED_ID.match(bed_id):
        raise ValueError(f"bed id `{bed_id}`: 1 to 64 of A-Z a-z 0-9 _ -")
    return bed_id


def key(bed_id: str, message: str) -> str:
    """The key of ``message`` (an IDL struct name) for ``bed_id``; ``*`` for every bed."""
    bed = bed_id if bed_id == "*" else validate_bed_id(bed_id)
    return f"ptb/v1/{bed}/{SUFFIX[message]}"


def bed_alive(bed_id: str) -> str:
    """The bed's liveliness token."""
    return f"ptb/v1/{bed_id}/alive/bed"


def daemon_alive(bed_id: str) -> str:
    """The daemon's liveliness token."""
    return f"ptb/v1/{bed_id}/alive/daemon"


def daemon_control(bed_id: str) -> str:
    """The control queryable of ``ptbd serve``."""
    return f"ptb/v1/{bed_id}/daemon/control"


def daemon_status(bed_id: str) -> str:
    """The status queryable of ``ptbd serve``."""
    return f"ptb/v1/{bed_id}/daemon/status"

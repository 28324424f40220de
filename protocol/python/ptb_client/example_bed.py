"""A minimal lock-step bed: the start of a lab's own bed adapter (docs/protocol.md section 3).

It answers every set-point of a run with one measurement, as the protocol's lock-step clock
requires: it waits for the set-point and the pedals of the same step, advances its time by the
set-point's ``hold_s``, and publishes a ``DynoMeasurement`` echoing the set-point's sequence
number and run. It binds to the run of the first step (sequence 0) and ignores other runs while
that run is active; before each measurement it publishes the step's ``PowertrainTelemetry``
(``present`` 0: this bed has no powertrain signals), which the daemon waits for; a repeated
step is answered with the same messages again; a probe
(``hold_s`` 0, mode IDLE) is answered with the present state without advancing time. Its
liveliness token ``ptb/v1/<bed>/alive/bed`` is declared while it serves.

The "powertrain" is an electric drive on the dyno shaft (the gearbox output of the daemon's
default drivetrain), torque-limited at low speed and power-limited above, with a first-order
torque lag; it answers the accelerator only (the daemon's chassis model brakes the vehicle with
the brake pedal). The dyno holds the shaft at the set-point speed (an ideal speed controller). A real adapter replaces
:meth:`Plant.step` with the dyno's and the powertrain controller's fieldbus.

    python -m ptb_client.example_bed --bed bed1 --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional

import zenoh

from . import keys
from .client import session_config
from .messages import DecodeError, DriveMode, SetpointMode, decode, encode

#: A run whose last step is older than this no longer holds the bed (as bed-sim's RUN_QUIET).
RUN_QUIET_S = 0.2


@dataclass
class Plant:
    """An electric drive behind an ideal speed-controlled dyno; SI units."""

    max_power_w: float = 200e3
    max_torque_nm: float = 5e3
    torque_time_constant_s: float = 0.05
    time_s: float = 0.0
    speed_rad_s: float = 0.0
    torque_nm: float = 0.0

    def demanded_torque_nm(self, accelerator: float, drive: bool) -> float:
        """Drive torque from the accelerator, limited by torque and power."""
        accelerator = min(max(accelerator, 0.0), 1.0) if drive else 0.0
        limit = min(self.max_torque_nm, self.max_power_w / max(abs(self.speed_rad_s), 1e-3))
        return accelerator * limit

    def step(self, setpoint: Dict[str, Any], pedals: Dict[str, Any]) -> None:
        """Advances by the set-point's ``hold_s``: the torque lags its demand, the dyno follows
        the set-point speed and acceleration."""
        hold_s = setpoint["hold_s"]
        drive = pedals["drive_mode"] == DriveMode["DRIVE"]
        demand = self.demanded_torque_nm(pedals["accelerator"], drive)
        self.torque_nm += (demand - self.torque_nm) * (1.0 - math.exp(-hold_s / self.torque_time_constant_s))
        if setpoint["mode"] == SetpointMode["IDLE"]:
            self.torque_nm = 0.0
        else:
            self.speed_rad_s = setpoint["speed_rad_s"] + setpoint["acceleration_rad_s2"] * hold_s
        self.time_s += hold_s


@dataclass
class Stats:
    """What the bed did."""

    steps: int = 0
    probes: int = 0
    repeated: int = 0
    rejected: int = 0
    other_run: int = 0
    runs: int = 0


@dataclass
class Bed:
    """The lock-step logic, without I/O: feed it set-points and pedals, it returns the
    measurement to publish (or ``None``)."""

    plant_factory: Any = Plant
    plant: Plant = field(default_factory=Plant)
    stats: Stats = field(default_factory=Stats)
    run_id: Optional[int] = None
    last_step_at: float = -math.inf
    pedals: Optional[Dict[str, Any]] = None
    pending: Optional[Dict[str, Any]] = None
    last: Optional[Dict[str, Any]] = None

    def _measurement(self, sequence: int, run_id: int) -> Dict[str, Any]:
        return {
            "header": {"sequence_number": sequence, "publish_time_ns": time.time_ns()},
            "setpoint_sequence": sequence,
            "bed_time_s": self.plant.time_s,
            "shaft_torque_nm": self.plant.torque_nm,
            "speed_rad_s": self.plant.speed_rad_s,
            "status": 0,
            "run_id": run_id,
        }

    def last_sequence(self) -> Optional[int]:
        """The step last answered (probes excluded)."""
        return None if self.last is None else self.last["setpoint_sequence"]

    def _other_run(self, run_id: int, now: float) -> bool:
        return self.run_id is not None and run_id != self.run_id and now - self.last_step_at < RUN_QUIET_S

    def on_setpoint(self, sp: Dict[str, Any], now: float) -> Optional[Dict[str, Any]]:
        """A set-point arrived; the measurement to publish, if any."""
        if sp["hold_s"] == 0.0 and sp["mode"] == SetpointMode["IDLE"]:
            self.stats.probes += 1
            bound = self.run_id if now - self.last_step_at < RUN_QUIET_S else 0
            return self._measurement(sp["header"]["sequence_number"], bound or 0)
        if self._other_run(sp["run_id"], now):
            self.stats.other_run += 1
            return None
        self.pending = sp
        return self._try_step(now)

    def on_pedals(self, pedals: Dict[str, Any], now: float) -> Optional[Dict[str, Any]]:
        """Pedals arrived; the measurement to publish, if any."""
        if self._other_run(pedals["run_id"], now):
            self.stats.other_run += 1
            return None
        self.pedals = pedals
        return self._try_step(now)

    def _try_step(self, now: float) -> Optional[Dict[str, Any]]:
        sp, pedals = self.pending, self.pedals
        if sp is None or pedals is None:
            return None
        seq = sp["header"]["sequence_number"]
        if pedals["header"]["sequence_number"] != seq or pedals["run_id"] != sp["run_id"]:
            return None
        self.pending = None
        if seq == 0 and (self.run_id != sp["run_id"] or (self.last and self.last["setpoint_sequence"] > 0)):
            # A new run: the plant from rest, its time from 0.
            self.plant = self.plant_factory()
            self.last = None
            self.stats.runs += 1
        elif self.run_id != sp["run_id"]:
            self.stats.other_run += 1
            return None
        self.run_id = sp["run_id"]
        self.last_step_at = now
        if self.last is not None and self.last["setpoint_sequence"] == seq:
            self.stats.repeated += 1
            return self.last
        if self.last is not None and self.last["setpoint_sequence"] > seq:
            self.stats.rejected += 1
            return None
        self.plant.step(sp, pedals)
        self.stats.steps += 1
        self.last = self._measurement(seq, sp["run_id"])
        return self.last

    def telemetry(self, measurement: Dict[str, Any]) -> Dict[str, Any]:
        """The telemetry of the step ``measurement`` answers, of its run: no signals present."""
        value: Dict[str, Any] = {
            name: 0.0
            for name in (
                "storage_soc", "storage_voltage_v", "storage_current_a", "storage_energy_j",
                "engine_speed_rad_s", "engine_torque_nm", "emachine_speed_rad_s", "emachine_torque_nm",
            )
        }
        value.update(
            header=dict(measurement["header"]),
            bed_time_s=measurement["bed_time_s"],
            present=0,
            gear=0,
            shifting=False,
            run_id=measurement["run_id"],
        )
        return value


def serve(session: zenoh.Session, bed_id: str, stop: threading.Event, bed: Optional[Bed] = None) -> Stats:
    """Serves ``bed_id`` on ``session`` until ``stop`` is set; the statistics."""
    bed = bed or Bed()
    inbox: "queue.Queue[tuple]" = queue.Queue()
    subscribers = [
        session.declare_subscriber(
            keys.key(bed_id, message),
            lambda sample, m=message: inbox.put((m, sample.payload.to_bytes())),
        )
        for message in ("DynoSetpoint", "DriverPedals")
    ]
    publisher = session.declare_publisher(
        keys.key(bed_id, "DynoMeasurement"),
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.DROP,
        express=True,
    )
    telemetry = session.declare_publisher(
        keys.key(bed_id, "PowertrainTelemetry"),
        priority=zenoh.Priority.DATA_HIGH,
        congestion_control=zenoh.CongestionControl.DROP,
    )
    token = session.liveliness().declare_token(keys.bed_alive(bed_id))
    try:
        while not stop.is_set():
            try:
                message, payload = inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                value = decode(message, payload)
            except DecodeError:
                bed.stats.rejected += 1
                continue
            now = time.monotonic()
            handler = bed.on_setpoint if message == "DynoSetpoint" else bed.on_pedals
            measurement = handler(value, now)
            if measurement is not None:
                if measurement["setpoint_sequence"] == bed.last_sequence():
                    telemetry.put(encode("PowertrainTelemetry", bed.telemetry(measurement)))
                publisher.put(encode("DynoMeasurement", measurement))
    finally:
        token.undeclare()
        for subscriber in subscribers:
            subscriber.undeclare()
    return bed.stats


def main(argv: Optional[list] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ptb_client.example_bed", description=__doc__.split("\n\n")[0])
    parser.add_argument("--bed", default="bed1", help="bed id in the keys (default bed1)")
    parser.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447)")
    parser.add_argument("--zenoh-config", type=Path, help="Zenoh JSON5 client file (ptbd zenoh-config's <bed>-bed.json5)")
    parser.add_argument("--max-power-kw", type=float, default=200.0, help="drive power limit (default 200)")
    args = parser.parse_args(argv)
    try:
        keys.validate_bed_id(args.bed)
    except ValueError as e:
        print(f"--bed: {e}", file=sys.stderr)
        return 2
    if not (args.max_power_kw > 0 and math.isfinite(args.max_power_kw)):
        print(f"--max-power-kw {args.max_power_kw}: must be > 0", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = zenoh.open(session_config(connect=args.connect, config_file=args.zenoh_config))
    power_w = args.max_power_kw * 1e3
    bed = Bed(plant_factory=lambda: Plant(max_power_w=power_w), plant=Plant(max_power_w=power_w))
    print(f"example bed `{args.bed}` ({args.max_power_kw:.0f} kW) serving lock-step", file=sys.stderr)
    stats = serve(session, args.bed, stop, bed)
    print(
        f"example bed: {stats.runs} runs, {stats.steps} steps, {stats.probes} probes, "
        f"{stats.repeated} repeated, {stats.rejected} rejected, {stats.other_run} of other runs",
        file=sys.stderr,
    )
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

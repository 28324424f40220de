"""The example bed: its lock-step logic without I/O, and `ptbd run` driving it over Zenoh for a
whole run (a valid test)."""

from __future__ import annotations

import json
import sys

from conftest import ANY_LOOPBACK_PORT, REPO, SHORT_SCHEDULE

from ptb_client.example_bed import Bed, Plant
from ptb_client.messages import DriveMode, SetpointMode, decode, encode


def setpoint(seq, run_id=7, speed=10.0, hold=0.01, mode=SetpointMode["SPEED"]):
    return {
        "header": {"sequence_number": seq, "publish_time_ns": 0, "protocol_version": 1},
        "test_time_s": seq * hold, "speed_rad_s": speed, "acceleration_rad_s2": 0.0,
        "hold_s": hold, "mode": mode, "run_id": run_id,
    }


def pedals(seq, run_id=7, accelerator=1.0):
    return {
        "header": {"sequence_number": seq, "publish_time_ns": 0, "protocol_version": 1},
        "test_time_s": 0.0, "accelerator": accelerator, "brake": 0.0,
        "drive_mode": DriveMode["DRIVE"], "run_id": run_id,
    }


def test_the_lockstep_logic():
    bed = Bed()
    # A step is answered when both its set-point and its pedals are there.
    assert bed.on_setpoint(setpoint(0), 0.0) is None
    m = bed.on_pedals(pedals(0), 0.0)
    assert m["setpoint_sequence"] == 0 and m["run_id"] == 7 and m["bed_time_s"] == 0.01
    # Full accelerator at 10 rad/s: 5000 N·m demanded (200 kW / 10 rad/s is more), lag 0.05 s.
    assert abs(m["shaft_torque_nm"] - 5000 * (1 - 2.718281828459045 ** (-0.2))) < 1e-6
    # Its telemetry: the step's sequence and run, no signals.
    t = decode("PowertrainTelemetry", encode("PowertrainTelemetry", bed.telemetry(m)))
    assert t["header"]["sequence_number"] == 0 and t["present"] == 0 and t["bed_time_s"] == 0.01
    assert t["run_id"] == 7
    # A repeated set-point (its pedals are there) is the same answer; the plant does not advance.
    again = bed.on_setpoint(setpoint(0), 0.01)
    assert again == m and bed.stats.repeated == 1
    assert bed.on_pedals(pedals(0), 0.01) is None
    # A probe: the present state, bound run, no time advanced.
    probe = bed.on_setpoint(setpoint(2**64 - 1, run_id=0, hold=0.0, mode=SetpointMode["IDLE"]), 0.02)
    assert probe["bed_time_s"] == 0.01 and probe["run_id"] == 7
    # Another run while this one is active is ignored and counted.
    assert bed.on_setpoint(setpoint(0, run_id=8), 0.03) is None
    assert bed.stats.other_run == 1
    # After the run has been quiet, a new run starts the plant from rest.
    bed.on_setpoint(setpoint(0, run_id=8), 5.0)
    fresh = bed.on_pedals(pedals(0, run_id=8, accelerator=0.0), 5.0)
    assert fresh["run_id"] == 8 and fresh["bed_time_s"] == 0.01 and fresh["shaft_torque_nm"] == 0.0
    assert bed.stats.runs == 2


def test_power_limit():
    plant = Plant(max_power_w=200e3, max_torque_nm=5e3)
    plant.speed_rad_s = 100.0
    assert plant.demanded_torque_nm(1.0, True) == 2000.0  # 200 kW / 100 rad/s
    assert plant.demanded_torque_nm(1.0, False) == 0.0


def test_ptbd_run_drives_the_example_bed_through_a_whole_run(tmp_path, ptbd, processes):
    bed = "pyb"
    schedule = tmp_path / "short.csv"
    schedule.write_text(SHORT_SCHEDULE)
    config = tmp_path / "run.toml"
    # The daemon listens on a port the OS chose and waits up to 20 s for the bed's token.
    config.write_text(
        f'rated_power_kw = 200\nschedule = "{schedule}"\ncertification = false\n'
        f'[bed]\nid = "{bed}"\ntimeout_ms = 20000\n[zenoh]\nlisten = ["{ANY_LOOPBACK_PORT}"]\n'
    )
    out = tmp_path / "out"
    run, endpoint = processes.listening(
        ptbd, "run", "--config", config, "--bed", "lockstep", "--out", out
    )
    processes.start(sys.executable, "-m", "ptb_client.example_bed", "--bed", bed, "--connect", endpoint)
    assert run.wait(timeout=600) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["valid"] is True, summary
    assert summary["steps"] == 8000  # 80 s at 100 Hz
    assert summary["max_speed_deviation_kmh"] < 2.0
    assert summary["system_work_kwh"] > 0.5

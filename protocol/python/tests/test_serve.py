"""The client against a real `ptbd serve` and a real `bed-sim` over Zenoh on loopback: status,
a refused command, load/arm/start/wait of a lock-step run, the state and data streams."""

from __future__ import annotations

import threading
import time

from conftest import ANY_LOOPBACK_PORT, REPO, SHORT_SCHEDULE

from ptb_client import Client
from ptb_client.messages import RunPhase


def test_a_lockstep_run_commanded_and_watched_from_python(tmp_path, ptbd, bed_sim, processes):
    bed = "py1"
    serve = tmp_path / "serve.toml"
    serve.write_text(
        f'[bed]\nid = "{bed}"\n[zenoh]\nlisten = ["{ANY_LOOPBACK_PORT}"]\n'
        '[run]\nclock = "lockstep"\ndata_dir = "data"\ntests_dir = "."\nstate_rate_hz = 20\n'
    )
    _, endpoint = processes.listening(ptbd, "--log-format", "json", "serve", "--config", serve)
    with Client(connect=[endpoint]) as client:
        deadline = time.monotonic() + 30
        while True:
            try:
                status = client.status(bed)
                break
            except Exception:
                assert time.monotonic() < deadline, "the service never answered"
                time.sleep(0.2)
        assert status["state"] == "IDLE" and status["bed"] == bed and status["clock"] == "lockstep"

        # A refused command names the rule, and changes nothing.
        refused = client.control(bed, "start")
        assert refused["ok"] is False
        assert refused["error"] == "start needs an ARMED test; the state is IDLE"
        unknown = client.control(bed, "fly")
        assert "unknown command `fly`" in unknown["error"]

        states, measurements = [], []
        lock = threading.Lock()

        def on_state(b, s):
            with lock:
                states.append((b, s))

        def on_measurement(b, m):
            with lock:
                measurements.append(m)

        client.subscribe(bed, "DaemonState", on_state)
        client.subscribe(bed, "DynoMeasurement", on_measurement)

        schedule = tmp_path / "short.csv"
        schedule.write_text(SHORT_SCHEDULE)
        # 80 s are far from charge-neutral: the balance is not what this test checks.
        test = (
            f'rated_power_kw = 200\nschedule = "{schedule}"\ncertification = false\n'
            "[charge_balance]\nmax_energy_ratio = 0.5\n"
        )
        loaded = client.load(bed, test, source="short.toml")
        assert loaded["ok"] is True and loaded["state"] == "LOADED", loaded

        processes.start(
            bed_sim, "--config", REPO / "configs/bed-sim/parallel-hybrid.toml",
            "--bed-id", bed, "--connect", endpoint,
        )
        deadline = time.monotonic() + 30
        while not (armed := client.control(bed, "arm"))["ok"]:
            assert time.monotonic() < deadline, armed
            time.sleep(0.3)
        assert armed["state"] == "ARMED"
        started = client.control(bed, "start")
        assert started["ok"] is True and started["state"] == "RUNNING", started
        run_id = int(started["run_id"])

        done = client.wait(bed, timeout_s=300)
        assert done["state"] == "FINISHED"
        result = done["last_result"]
        assert result["valid"] is True and result["completed"] is True, result
        assert result["run_id"] == str(run_id)
        # 80 s of schedule at 100 Hz.
        with lock:
            running = [s for b, s in states if s["phase"] == RunPhase["RUNNING"]]
            ours = [m for m in measurements if m["run_id"] == run_id]
        assert running and all(s["run_id"] == run_id for s in running)
        assert max(s["test_time_s"] for s in running) <= 80.0
        assert max(s["vehicle_speed_mps"] for s in running) > 15.0  # 60 km/h = 16.7 m/s
        assert len(ours) >= 7900, len(ours)
        # The work the service reports is the work the state stream carried at the end.
        assert abs(running[-1]["system_work_j"] / 3.6e6 - result["system_work_kwh"]) < 0.05 * result["system_work_kwh"]
        assert client.rejected == {}

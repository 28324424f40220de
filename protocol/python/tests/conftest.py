"""Fixtures: the repository, the `ptbd` and `bed-sim` binaries that `cargo test --workspace`
built (or $PTBD_BIN / $BED_SIM_BIN), scratch directories, and processes that listen on a
loopback port the operating system chose and say which (`Processes.listening`)."""

from __future__ import annotations

import os
import re
import subprocess
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


def binary(env: str, name: str) -> Path:
    path = Path(os.environ.get(env, REPO / "target" / "debug" / name))
    if not path.exists():
        pytest.fail(f"{path} is missing: run `cargo build -p ptbd -p bed-sim-node` (or scripts/test)")
    return path


@pytest.fixture(scope="session")
def ptbd() -> Path:
    return binary("PTBD_BIN", "ptbd")


@pytest.fixture(scope="session")
def bed_sim() -> Path:
    return binary("BED_SIM_BIN", "bed-sim")


#: Listen here: the operating system chooses the port.
ANY_LOOPBACK_PORT = "tcp/127.0.0.1:0"


class Processes:
    """Child processes, terminated at the end of the test."""

    def __init__(self) -> None:
        self.children: list = []

    def start(self, *args, **kwargs) -> subprocess.Popen:
        kwargs.setdefault("stderr", subprocess.DEVNULL)
        child = subprocess.Popen([str(a) for a in args], **kwargs)
        self.children.append(child)
        return child

    def listening(self, *args, timeout_s: float = 20.0) -> tuple[subprocess.Popen, str]:
        """Starts a process that listens on ANY_LOOPBACK_PORT and names the endpoint it got on
        a log line with "listening" (`ptbd`'s, `bed-sim`'s); returns it and that endpoint. The
        rest of its stderr is read and dropped, so the pipe never fills."""
        child = self.start(*args, stderr=subprocess.PIPE, text=True)
        found: list[str] = []
        ready = threading.Event()

        def read() -> None:
            for line in child.stderr:
                if not ready.is_set() and "listening" in line:
                    ports = [p for p in re.findall(r"tcp/127\.0\.0\.1:(\d+)", line) if p != "0"]
                    if ports:
                        found.append(f"tcp/127.0.0.1:{ports[0]}")
                        ready.set()

        threading.Thread(target=read, daemon=True).start()
        assert ready.wait(timeout_s), f"{args[0]} named no endpoint it listens on within {timeout_s} s"
        return child, found[0]

    def close(self) -> None:
        for child in self.children:
            if child.poll() is None:
                child.terminate()
        deadline = time.monotonic() + 10
        for child in self.children:
            try:
                child.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                child.kill()


@pytest.fixture
def processes():
    p = Processes()
    yield p
    p.close()


#: 80 s: launch, accelerate to 60 km/h uphill, cruise, brake to a stop.
SHORT_SCHEDULE = "time_s,speed_kmh,gradient_percent\n0,0,0\n3,0,0\n30,60,2\n55,60,0\n75,0,-1\n80,0,0\n"

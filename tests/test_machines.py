"""The three machine services against the REAL supervisor, a REAL physics world and the REAL planner.

Every service runs as its own process on a router on an ephemeral loopback port; the
physics service steps the cell's MuJoCo world headless, faster than real time.  Tests
observe only the bus: the supervisor's journal (its log), the machines' status, and the
physics service's body and conveyor state.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.common import keys
from services.common.protocol.machine import MachineStatus
from services.common.protocol.physics import BodyState, ConveyorState, ResetRobotRequest, SpawnBoxRequest
from services.supervisor.client import SupervisorClient

REPO = Path(__file__).resolve().parents[1]
RATE = os.environ.get("OVERSEER_TEST_PHYSICS_RATE", "5")  # N x real time (max may starve the machines)


class Proc:
    """A service subprocess with its output in a log file."""

    def __init__(self, name: str, argv: list[str], logdir: Path):
        self.name = name
        self.log_path = logdir / f"{name}.log"
        self._log = open(self.log_path, "a", encoding="utf-8")
        self.proc = subprocess.Popen([sys.executable, "-m", "services.cli", *argv], cwd=REPO, stdout=self._log,
                                     stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


class Cell:
    """Router-side view of a cell brought up process by process."""

    def __init__(self, router, session, logdir: Path, cell: str = "paper"):
        self.router, self.session, self.logdir, self.cell = router, session, logdir, cell
        self.procs: dict[str, Proc] = {}
        self.body: BodyState | None = None
        self.belt: ConveyorState | None = None
        self.status: dict[str, MachineStatus] = {}
        self._subs = [
            session.declare_subscriber(keys.body_state(cell, "robot"), self._on_body),
            session.declare_subscriber(keys.conveyor_state(cell, "belt"), self._on_belt),
            session.declare_subscriber(keys.machine_status(cell), self._on_status),
        ]
        self.client = SupervisorClient(session, cell)

    def _on_body(self, s):
        self.body = BodyState.decode(s.payload)

    def _on_belt(self, s):
        self.belt = ConveyorState.decode(s.payload)

    def _on_status(self, s):
        st = MachineStatus.decode(s.payload)
        self.status[st.machine] = st

    def start(self, name: str, argv: list[str], alive: str | None = None, timeout: float = 60.0) -> Proc:
        p = Proc(name, [*argv, "--connect", self.router.endpoint], self.logdir)
        self.procs[name] = p
        self.wait_alive(alive or name, p, timeout)
        return p

    def wait_alive(self, service: str, p: Proc, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        key = keys.alive(self.cell, service)
        while time.monotonic() < deadline:
            if p.proc.poll() is not None:
                raise RuntimeError(f"{p.name} exited with {p.proc.returncode}:\n{p.output()}")
            if list(self.session.liveliness().get(key, timeout=1.0)):
                return
            time.sleep(0.1)
        raise TimeoutError(f"{p.name} not alive after {timeout} s:\n{p.output()}")

    def supervisor(self, journal: Path) -> Proc:
        return self.start("supervisor", ["supervisor", "--model", "paper", "--cell", self.cell,
                                         "--journal", str(journal)])

    def physics(self) -> Proc:
        p = self.start("physics", ["physics", "--cell", self.cell, "--rate", RATE])
        assert self.wait(lambda: self.body is not None and self.belt is not None, 30)
        return p

    def planner(self) -> Proc:
        return self.start("planner", ["planner", "--cell", self.cell], timeout=120)

    def robot(self, task: str, *extra: str) -> Proc:
        return self.start(f"{task}_task", ["robot", "--task", task, "--cell", self.cell, *extra])

    def conveyor(self) -> Proc:
        return self.start("conveyor", ["conveyor", "--cell", self.cell])

    def query(self, name: str, msg) -> None:
        replies = list(self.session.get(keys.sim_query(self.cell, name), payload=msg.encode(), timeout=10))
        assert replies and replies[0].ok is not None, f"sim/{name} failed"

    def events(self) -> list[int]:
        return [e.event for e in self.client.log() if e.kind == "event"]

    def wait(self, pred, timeout: float, every: float = 0.1) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(every)
        return bool(pred())

    def wait_events(self, events: list[int], timeout: float) -> bool:
        return self.wait(lambda: self.events()[:len(events)] == events or len(self.events()) > len(events), timeout,
                         every=0.3) and self.events()[:len(events)] == events

    def logs(self) -> str:
        return "\n".join(f"===== {n}\n{p.output()[-4000:]}" for n, p in self.procs.items())

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.client.close()
        for name in reversed(list(self.procs)):
            self.procs[name].stop()


@pytest.fixture
def cell(router, tmp_path):
    with router.session() as session:
        c = Cell(router, session, tmp_path)
        try:
            yield c
        finally:
            c.close()

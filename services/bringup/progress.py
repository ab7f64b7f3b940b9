"""How the bring-up shows the event stream: one line per accepted event with a progress bar.

The progress of a delivery is the position of the last accepted event on the paper's
nominal run 1-3-5-19-7-21-9-11-13 (supervisor states 0-1-3-4-5-7-8-10-11); a failure
event sends it back to the start (the recovery events lead to the initial state).
"""

from __future__ import annotations

import sys

from services.common.protocol.supervisor import LogEntry

NOMINAL = (1, 3, 5, 19, 7, 21, 9, 11, 13)
FAILURES = {0: "first task failed", 2: "box dropped", 4: "second task failed"}


class Progress:
    def __init__(self, width: int = 18, stream=None):
        self.width = width
        self.stream = stream or sys.stdout
        self.step = 0
        self.events = 0
        self.failures = 0

    def advance(self, entry: LogEntry) -> int:
        if entry.kind != "event":
            self.step = 0
            return self.step
        self.events += 1
        if entry.event in FAILURES:
            self.failures += 1
            self.step = 0
        elif entry.event in NOMINAL:
            self.step = NOMINAL.index(entry.event) + 1
            if entry.event == 13:
                self.step = len(NOMINAL)
        else:  # recovery flags 15, 17, 23 bring the cell back to its initial state
            self.step = 0
        return self.step

    def bar(self) -> str:
        n = len(NOMINAL)
        full = round(self.width * self.step / n)
        return f"[{'#' * full}{'.' * (self.width - full)}] {self.step}/{n}"

    def line(self, entry: LogEntry, sim_time: float | None, wall: float) -> str:
        self.advance(entry)
        t = entry.data.get("sim_time") if isinstance(entry.data, dict) else None
        if not isinstance(t, (int, float)):
            t = sim_time
        sim = f"sim {t:8.2f} s" if isinstance(t, (int, float)) else "sim      -   "
        code = "" if entry.event is None else f"{entry.event:>2}"
        mark = " !" if entry.event in FAILURES or entry.kind != "event" else "  "
        return (f"{sim} | wall {wall:7.1f} s | #{entry.supervisor_seq:<4} {entry.machine:<12} {code} "
                f"{entry.name:<26}{mark} -> state {entry.state:<3} {self.bar()}")

    def show(self, entry: LogEntry, sim_time: float | None, wall: float) -> None:
        print(self.line(entry, sim_time, wall), file=self.stream, flush=True)

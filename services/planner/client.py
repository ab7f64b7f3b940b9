"""Asking the planner service for a path, from a robot service, a tool or a test.

`PlannerClient.plan` returns the PlanReply (ok or with its failure code and reason); it
raises `PlannerUnreachable` only when no valid reply came back at all (no service, bus
down, timeout), which a caller must treat differently from "no path exists".
"""

from __future__ import annotations

from services.common import keys
from services.common.protocol.planner import PlanReply, PlanRequest, Pose2
from services.common.wire import WireError


class PlannerUnreachable(RuntimeError):
    """No (valid) reply from the planner service within the timeout."""


class PlannerClient:
    def __init__(self, session, cell: str, timeout_margin_s: float = 5.0):
        self.session = session
        self.key = keys.planner_plan(cell)
        self.margin = timeout_margin_s

    def plan(self, start: Pose2 | str, goal: Pose2 | str, budget_s: float = 2.0,
             start_tolerance: float = 0.0) -> PlanReply:
        """A path from start to goal (poses or site names); waits budget_s + margin."""
        request = PlanRequest(start=start, goal=goal, budget_s=budget_s, start_tolerance=start_tolerance)
        return self.plan_raw(request.encode(), timeout=budget_s + self.margin)

    def plan_raw(self, payload: bytes | None, timeout: float) -> PlanReply:
        errors = []
        for reply in self.session.get(self.key, payload=payload, timeout=timeout):
            if reply.ok is not None:
                try:
                    return PlanReply.decode(reply.ok.payload)
                except WireError as exc:
                    errors.append(f"undecodable reply: {exc}")
            else:
                errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
        if errors:
            raise PlannerUnreachable(f"{self.key}: {'; '.join(errors)}")
        raise PlannerUnreachable(f"{self.key}: no reply within {timeout:.1f} s (is `overseer planner` running?)")

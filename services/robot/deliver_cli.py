"""`overseer deliver --cell paper [--first-goal X,Y --second-goal X,Y]`: start a delivery.

Checks that the cell can start one (supervisor reachable and running, in a state where
the first task may start walking, both robot tasks running), gives the second task its
goal, then the first task its goal; the first task then asks the supervisor for event 1.
Exit codes: 0 started, 1 the cell cannot start a delivery now (the message says why),
2 bad arguments.
"""

from __future__ import annotations

import argparse
import sys

from services.common.session import BusOptions, add_bus_arguments, open_session


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument("--first-goal", default=None, metavar="X,Y[,YAW]",
                        help="first goal, in front of the belt (default: the world's site first_goal)")
    parser.add_argument("--second-goal", default=None, metavar="X,Y[,YAW]",
                        help="second goal, on the upper floor (default: the world's site second_goal)")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for each answer")


def run(args: argparse.Namespace) -> int:
    from services.common.protocol.machine import Goal, MachineCommand
    from services.robot.operator import OperatorError, command, is_running, machines_text, read_state
    from services.robot.places import parse_xy

    goals = {}
    for name in ("first_goal", "second_goal"):
        text = getattr(args, name)
        if text is None:
            goals[name] = None
            continue
        try:
            x, y, yaw = parse_xy(text)
        except ValueError as exc:
            print(f"overseer deliver: --{name.replace('_', '-')}: {exc}", file=sys.stderr)
            return 2
        goals[name] = Goal(x=x, y=y, yaw=yaw)
    try:
        with open_session(BusOptions.from_args(args)) as session:
            st = read_state(session, args.cell, args.timeout)
            if st.mode == "halted":
                raise OperatorError(f"the supervisor is halted: {st.reason}\nclear the cell, then run "
                                    f"`overseer supervisor reset --cell {args.cell}`")
            if 1 not in st.enabled.get("first_task", []):
                busy = [m for m, s in st.machines.items() if s != 0]
                why = (f"a delivery is under way ({machines_text(st)})" if busy else
                       f"every machine is Idle, but the supervisor is in state {st.state}, in the middle of a "
                       f"delivery (the belt or the second task still has to act; enabled: {st.enabled})")
                fail = [m for m, n in st.machine_states.items() if n == "Fail"]
                hint = (f"\n{', '.join(fail)} in Fail: once the cell is cleared, `overseer ack --cell {args.cell}`"
                        if fail else "")
                raise OperatorError(f"the cell is not in a state to start a delivery: {why}. A delivery starts in "
                                    f"supervisor state 0 (every machine Idle).{hint}")
            for m in ("first_task", "second_task"):
                if not is_running(session, args.cell, m):
                    task = "first" if m == "first_task" else "second"
                    raise OperatorError(f"{m} is not running: start `overseer robot --task {task} --cell {args.cell}`")
            if not is_running(session, args.cell, "conveyor"):
                print("overseer deliver: warning: the conveyor service is not running "
                      f"(`overseer conveyor --cell {args.cell}`); the delivery will wait for it", file=sys.stderr)
            second = command(session, args.cell, "second_task",
                             MachineCommand(action="goal", goal=goals["second_goal"]), args.timeout)
            if not second.accepted:
                raise OperatorError(f"second_task refused the second goal: {second.reason}")
            first = command(session, args.cell, "first_task",
                            MachineCommand(action="deliver", goal=goals["first_goal"]), args.timeout)
            if not first.accepted:
                raise OperatorError(f"first_task refused the delivery: {first.reason}")
            print(f"delivery started on cell {args.cell}: {first.reason}; {second.reason}")
            return 0
    except OperatorError as exc:
        print(f"overseer deliver: {exc}", file=sys.stderr)
        return 1

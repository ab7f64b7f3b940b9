"""`overseer chaos`: deliveries under SIGKILLs and physical faults, with the proofs.

    overseer chaos --cell paper --trials N --seed S [--kill supervisor,physics,...] [--compose]

Each trial starts the cell, delivers, kills services and injects a fault on the way (see
services/bringup/chaos.py) and checks safety (L(S/G)), lost or duplicated events, the
delivery within --trial-timeout, and motion without a grant.  Ends with one line:

    chaos: trials=N deliveries=D safety_violations=0 lost_events=0 duplicate_events=0 ungranted_actions=0 kills=K faults=F

Exit codes: 0 every trial delivered and every count of violations is 0; 1 otherwise;
2 bad arguments.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.bringup import chaos
from services.bringup.chaos import DEFAULT_KILL, FAULTS, ChaosOptions
from services.bringup.up_cli import _rate


def _names(allowed, what):
    def parse(text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        bad = [n for n in names if n not in allowed]
        if bad:
            raise argparse.ArgumentTypeError(f"unknown {what} {', '.join(bad)}; choose from {', '.join(allowed)}")
        return names
    return parse


KILLABLE = ("supervisor", "physics", "planner", "conveyor", "first_task", "second_task", "router")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cell", default="paper", help="cell name (default: %(default)s)")
    parser.add_argument("--trials", type=int, default=3, help="deliveries to run (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill and fault schedule (default: %(default)s)")
    parser.add_argument("--kill", type=_names(KILLABLE, "service"), default=DEFAULT_KILL,
                        help=f"services to SIGKILL (default: {','.join(DEFAULT_KILL)}; 'physics' resets the "
                             f"world, since the simulation keeps no state across restarts)")
    parser.add_argument("--kills-per-trial", type=int, default=2, help="SIGKILLs per trial (default: %(default)s)")
    parser.add_argument("--faults", type=_names(tuple(FAULTS), "fault"), default=tuple(FAULTS),
                        help="failure branches to provoke, one per trial in turn: first (0->17), box (2->15), "
                             "second (4->23); '' for none")
    parser.add_argument("--rate", type=_rate, default="max", help="simulation speed (default: %(default)s)")
    parser.add_argument("--trial-timeout", type=float, default=600.0,
                        help="liveness bound: seconds for each delivery (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: out/chaos-<timestamp>)")
    parser.add_argument("--compose", action="store_true",
                        help="run the cell with docker compose and SIGKILL the service's process inside its container "
                             "(build the image first: docker/build-image.sh)")
    parser.add_argument("-v", "--verbose", action="store_true", help="stream every event of every trial")


def run(args: argparse.Namespace) -> int:
    if args.trials < 1 or args.kills_per_trial < 0 or args.trial_timeout <= 0:
        print("overseer chaos: --trials >= 1, --kills-per-trial >= 0, --trial-timeout > 0", file=sys.stderr)
        return 2
    opts = ChaosOptions(cell=args.cell, trials=args.trials, seed=args.seed, kill=args.kill,
                        kills_per_trial=args.kills_per_trial, faults=args.faults, rate=args.rate,
                        trial_timeout=args.trial_timeout, compose=args.compose, verbose=args.verbose)
    if args.out is not None:
        opts.out = args.out
    results, line = chaos.run(opts, say=lambda m: print(m, flush=True))
    print(line, flush=True)
    ok = all(r.delivered for r in results) and all(
        not (r.report.safety_violations or r.report.lost or r.report.duplicates or r.report.ungranted)
        for r in results)
    return 0 if ok else 1


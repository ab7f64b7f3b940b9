"""Real-time factor of the paper cell's world on one core.

Timed in process CPU time (the machine is shared; wall time would measure the neighbours).
Scenarios (each `--seconds` of simulated time, belt running at 0.2 m/s with the box on it):
  bare        mj_step only, no controller (the reference: what the physics alone costs)
  pd          robot standing under the joint PD stand/lie controller
  stand       robot standing under the locomotion controller (the service's default)
  stand+state as `stand`, plus body and conveyor state computed at 50 Hz, as the service does
  walk        locomotion controller trotting at 0.3 m/s (the next issue's target: >= 5x)

    overseer bench physics [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402

from services.physics.sim import Simulation  # noqa: E402


def _measure(sim: Simulation, seconds: float, step, state: bool = False) -> float:
    sim.conveyor.spawn_box()
    sim.conveyor.set_speed(0.2)
    sim.run(0.5)  # settle
    n = int(round(seconds / sim.dt))
    every = int(round(0.02 / sim.dt))
    t0 = time.process_time()
    for i in range(n):
        step()
        if state and i % every == 0:
            sim.body.state()
            sim.conveyor.state()
    return seconds / (time.process_time() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="overseer bench physics", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per scenario")
    args = ap.parse_args(argv)

    rows = []
    sim = Simulation(controller="pd")
    m, d = sim.model, sim.data
    print(f"world: nq={m.nq} nv={m.nv} nu={m.nu} ngeom={m.ngeom} timestep={m.opt.timestep} s; "
          f"{args.seconds:g} s simulated per scenario, one thread")

    def bare():
        sim.conveyor.step()
        mujoco.mj_step(m, d)

    rows.append(("bare (mj_step, belt running)", _measure(sim, args.seconds, bare)))
    sim = Simulation(controller="pd")
    rows.append(("robot standing, joint PD", _measure(sim, args.seconds, lambda: sim.step())))
    try:
        loco = Simulation(controller="locomotion")
    except Exception as exc:  # the controller is another module; report instead of failing
        print(f"locomotion controller unavailable: {type(exc).__name__}: {exc}")
        loco = None
    if loco is not None:
        rows.append(("robot standing, locomotion controller", _measure(loco, args.seconds, lambda: loco.step())))
        loco2 = Simulation(controller="locomotion")
        rows.append(("  + body/conveyor state at 50 Hz", _measure(loco2, args.seconds, lambda: loco2.step(), True)))
        walk = Simulation(controller="locomotion")
        walk.body.set_command(vx=0.3, mode="walk")
        rows.append(("robot trotting 0.3 m/s, locomotion", _measure(walk, min(args.seconds, 8.0), lambda: walk.step())))
    ref = rows[0][1]
    print(f"{'scenario':42s} {'RTF':>8s} {'vs bare':>8s}")
    for name, rtf in rows:
        print(f"{name:42s} {rtf:8.1f}x {rtf / ref:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""SUPCON speed: des against libFAUDES (faudes.SupCon) and TCT (pitct.supcon); des MINSTATE.

The transfer line with breakdowns (des.examples.transfer_line): n machines
0 -start(c)-> 1 -done(u)-> 0, 1 -fail(u)-> 2 -repair(c)-> 0 and n-1 buffers of
capacity 1 (no overflow, no underflow). Every tool gets the same plant
(SYNC of the machines, built by des) and the same specification (SYNC of the
buffers self-looped with the other plant events), and is timed on SUPCON alone.
Each (tool, n) runs in its own subprocess, so the peak memory (ru_maxrss,
including the interpreter and the input automata) is that run's alone.
The des run then also times MINSTATE on its supervisor (des.minstate, BFS
numbering; the supervisor is already minimal, so this is the cost of proving it);
--no-minstate skips it.

    overseer bench synthesis                 # n = 6..10, TCT up to n = 7
    overseer bench synthesis --n 9 10 --no-tct
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TOOLS = ("des", "faudes", "tct")


# ------------------------------------------------------------------ workers
def _problem(n):
    sys.path.insert(0, str(ROOT))
    from des.examples import transfer_line_problem
    return transfer_line_problem(n)


def _peak() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _run_des(n, minstate=True):
    import des
    plant, spec = _problem(n)
    t = time.perf_counter()
    sup = des.supcon(plant, spec)
    out = dict(seconds=time.perf_counter() - t, states=sup.n_states,
               transitions=sup.n_transitions, peak_bytes=_peak())
    if minstate:
        t = time.perf_counter()
        m = des.minstate(sup)
        out.update(minstate_seconds=time.perf_counter() - t, min_states=m.n_states,
                   min_transitions=m.n_transitions, minstate_peak_bytes=_peak())
    return out


def _run_faudes(n):
    import faudes
    from des.oracles import to_faudes
    plant, spec = _problem(n)
    g, e = to_faudes(plant), to_faudes(spec, system=False)
    result = faudes.Generator()
    t = time.perf_counter()
    faudes.SupCon(g, e, result)
    return time.perf_counter() - t, int(result.Size()), int(result.TransRelSize())


def _run_tct(n):
    import pitct
    plant, spec = _problem(n)
    with tempfile.TemporaryDirectory(prefix="bench-tct-") as tmp:
        os.chdir(tmp)
        pitct.init(str(Path(tmp) / "des"), overwrite=True)
        for name, a in (("PLANT", plant), ("SPEC", spec)):
            pitct.create(name, a.n_states, [tuple(r) for r in a.transitions.tolist()],
                         a.marked.tolist())
        t = time.perf_counter()
        pitct.supcon("SUP", "PLANT", "SPEC")
        dt = time.perf_counter() - t
        return dt, int(pitct.statenum("SUP")), int(pitct.transnum("SUP"))


def worker(tool: str, n: int, minstate: bool = True) -> None:
    if tool == "des":
        out = _run_des(n, minstate)
    else:
        seconds, states, trans = {"faudes": _run_faudes, "tct": _run_tct}[tool](n)
        out = dict(seconds=seconds, states=states, transitions=trans, peak_bytes=_peak())
    print("RESULT " + json.dumps(out))


# ------------------------------------------------------------------ driver
def measure(tool: str, n: int, timeout: float | None, minstate: bool = True) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    start = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", tool,
                               str(n)] + ([] if minstate else ["--no-minstate"]),
                              capture_output=True, text=True, env=env,
                              timeout=timeout, cwd=str(ROOT))
    except subprocess.TimeoutExpired:
        return dict(error=f"timeout after {timeout:.0f} s")
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            out = json.loads(line[7:])
            out["wall"] = time.perf_counter() - start
            return out
    tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return dict(error=f"exit {proc.returncode}: {tail}")


def fmt_size(r: dict | None) -> str:
    if not r:
        return "-"
    if "error" in r:
        return "FAILED"
    return f"{r['states']:,}/{r['transitions']:,}"


def fmt_time(r: dict | None) -> str:
    if not r:
        return "-"
    if "error" in r:
        return "-"
    return f"{r['seconds']:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=list(range(6, 11)),
                    help="line lengths (default 6..10)")
    ap.add_argument("--no-tct", action="store_true", help="skip TCT")
    ap.add_argument("--no-faudes", action="store_true", help="skip libFAUDES")
    ap.add_argument("--tct-max", type=int, default=7,
                    help="largest n for TCT (TCT needs ~200 s at n=8; default 7)")
    ap.add_argument("--timeout", type=float, default=900.0, help="per-run timeout, seconds")
    ap.add_argument("--no-minstate", action="store_true",
                    help="do not time des MINSTATE on the des supervisor")
    ap.add_argument("--json", metavar="PATH", help="also write the measurements as JSON")
    ap.add_argument("--worker", nargs=2, metavar=("TOOL", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker[0], int(args.worker[1]), not args.no_minstate)
        return 0

    tools = ["des"] + ([] if args.no_faudes else ["faudes"]) + \
        ([] if args.no_tct else ["tct"])
    print(f"SUPCON on the transfer line with breakdowns; tools: {', '.join(tools)}; "
          f"{os.cpu_count()} CPUs", flush=True)
    rows = []
    mismatch = False
    for n in args.n:
        res = {}
        for tool in tools:
            if tool == "tct" and n > args.tct_max:
                continue
            print(f"  n={n:2d} {tool:6s} ...", end="", flush=True)
            r = measure(tool, n, args.timeout, not args.no_minstate)
            res[tool] = r
            if "error" in r:
                print(f" {r['error']}", flush=True)
            else:
                print(f" {r['states']:,} states, {r['transitions']:,} transitions, "
                      f"{r['seconds']:.2f} s, peak {r['peak_bytes'] / 2**20:,.0f} MiB",
                      flush=True)
                if "minstate_seconds" in r:
                    print(f"         minstate: {r['min_states']:,} states, "
                          f"{r['min_transitions']:,} transitions, "
                          f"{r['minstate_seconds']:.2f} s, peak "
                          f"{r['minstate_peak_bytes'] / 2**20:,.0f} MiB", flush=True)
        sizes = {(r["states"], r["transitions"]) for r in res.values() if "error" not in r}
        d = res.get("des")
        if d and "min_states" in d and (d["min_states"], d["min_transitions"]) != \
                (d["states"], d["transitions"]):
            # the supervisor of the transfer line is minimal: MINSTATE must keep it
            mismatch = True
            print(f"  MISMATCH at n={n}: des minstate gives {d['min_states']:,}/"
                  f"{d['min_transitions']:,} from {d['states']:,}/{d['transitions']:,}",
                  flush=True)
        if len(sizes) > 1:
            mismatch = True
            print(f"  MISMATCH at n={n}: " + ", ".join(f"{t} {fmt_size(r)}"
                                                      for t, r in res.items()), flush=True)
        rows.append((n, res, len(sizes) > 1))

    head = (f"{'n':>3} {'supervisor (states/trans)':>28} {'des s':>8} {'faudes s':>9} "
            f"{'tct s':>8} {'des/faudes':>11} {'des/tct':>8} {'des peak MiB':>13} "
            f"{'minstate s':>11}  agree")
    print()
    print(head)
    print("-" * len(head))
    for n, res, bad in rows:
        d, f, t = res.get("des"), res.get("faudes"), res.get("tct")
        ok = lambda r: r and "error" not in r  # noqa: E731
        ratio_f = f"{d['seconds'] / f['seconds']:.3f}" if ok(d) and ok(f) else "-"
        ratio_t = f"{d['seconds'] / t['seconds']:.3f}" if ok(d) and ok(t) else "-"
        peak = f"{d['peak_bytes'] / 2**20:,.0f}" if ok(d) else "-"
        size = fmt_size(d if ok(d) else (f if ok(f) else t))
        mins = f"{d['minstate_seconds']:.2f}" if ok(d) and "minstate_seconds" in d else "-"
        print(f"{n:>3} {size:>28} {fmt_time(d):>8} {fmt_time(f):>9} {fmt_time(t):>8} "
              f"{ratio_f:>11} {ratio_t:>8} {peak:>13} {mins:>11}  "
              f"{'MISMATCH' if bad else 'yes'}")
    print()
    print("seconds: SUPCON alone (inputs built beforehand); peak: ru_maxrss of the des run "
          "up to the end of SUPCON (interpreter, inputs and result included); minstate s: "
          "des.minstate on the des supervisor. Target: des/faudes <= 0.25 at n=9, 10; "
          "des peak < 4096 MiB at n=10.")
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"cpus": os.cpu_count(), "runs": [{"n": n, "agree": not bad, **res}
                                              for n, res, bad in rows]}, indent=2))
        print(f"measurements written to {args.json}")
    if mismatch:
        print("MISMATCH: the tools disagree on supervisor sizes (see above)")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

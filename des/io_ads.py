"""TCT's ASCII `.ADS` format ("ASCII DES"), the file TCT's FD command turns into a DES.

Layout (as TCT writes its templates; lines starting with ``#`` are comments)::

    # CTCT ADS auto-generated

    NAME

    State size (State set will be (0,1....,size-1)):
    # <-- Enter state size, in range 0 to 2000000, on line below.
    4

    Marker states:
    # <-- Enter marker states, one per line.
    # To mark all states, enter *.
    # If no marker states, leave line blank.
    # End marker list with blank line.
    0

    Vocal states:
    # ...
    (state vocal_output pairs; overseer has no vocal output and ignores them)

    Transitions:
    # <-- Enter transition triple, one per line.
    # Format: Exit_(Source)_State  Transition_Label  Entrance_(Target)_State.
    0 1 1
    1 3 2

TCT's initial state is always 0 and controllability is the parity of the code, so the
writer renumbers (swaps the initial state with 0) and the format cannot carry an
alphabet beyond the events on transitions.  Names and non-parity controllability are
kept in ``# overseer:`` comment lines (with the alphabet), which TCT ignores and `parse_ads` reads back.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from des.automaton import Automaton
from des.io_errors import ReadError

_HEADERS = {
    "state size": "size",
    "marker states": "marked",
    "vocal states": "vocal",
    "transitions": "transitions",
}
_META = re.compile(r"^#\s*overseer:\s*(\w+)\s+(-?\d+)\s*(?:=\s?(.*))?$")


def _swap_initial(a: Automaton):
    """State permutation putting the initial state at 0 (TCT's convention)."""
    perm = list(range(a.n_states))
    if a.n_states and a.initial != 0:
        perm[0], perm[a.initial] = a.initial, 0
    return perm  # perm[old] = new (a transposition is its own inverse)


def format_ads(a: Automaton) -> str:
    """The `.ADS` text of an automaton."""
    perm = _swap_initial(a)
    out = ["# CTCT ADS auto-generated", "", a.name or "DES", ""]
    out += [
        "State size (State set will be (0,1....,size-1)):",
        "# <-- Enter state size, in range 0 to 2000000, on line below.",
        str(a.n_states),
        "",
        "Marker states:",
        "# <-- Enter marker states, one per line.",
        "# To mark all states, enter *.",
        "# If no marker states, leave line blank.",
        "# End marker list with blank line.",
    ]
    out += [str(m) for m in sorted(perm[s] for s in a.marked.tolist())]
    out += [
        "",
        "Vocal states:",
        "# <-- Enter vocal output states, one per line.",
        "# Format: State  Vocal_Output.  Vocal_Output in range 10 to 99.",
        "# Example: 0 10",
        "# If no vocal states, leave line blank.",
        "# End vocal list with blank line.",
        "",
        "Transitions:",
        "# <-- Enter transition triple, one per line.",
        "# Format: Exit_(Source)_State  Transition_Label  Entrance_(Target)_State.",
        "# Transition_Label in range 0 to 999.",
        "# Example: 2 0 1 (for transition labeled 0 from state 2 to state 1).",
        "",
    ]
    meta = []
    for code in sorted(set(a.alphabet) | set(a.event_names)):
        name = a.event_names.get(code)
        meta.append(f"# overseer: event {code}" + ("" if name is None else f" = {_one_line(name)}"))
    ctrl = set(a.controllable)
    for e in a.alphabet:
        if (e in ctrl) != (e % 2 == 1):
            meta.append(f"# overseer: {'controllable' if e in ctrl else 'uncontrollable'} {e}")
    if a.state_names is not None:
        inverse = sorted(range(a.n_states), key=lambda s: perm[s])
        for s in inverse:
            meta.append(f"# overseer: state {perm[s]} = {_one_line(a.state_names[s])}")
    rows = sorted((perm[s], e, perm[d]) for s, e, d in a.transitions.tolist())
    out += [f"{s} {e} {d}" for s, e, d in rows]
    if meta:
        out += [""] + meta
    return "\n".join(out) + "\n"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def parse_ads(text: str, *, file: str | None = None, name: str | None = None) -> Automaton:
    """Read `.ADS` text; ReadError with the line number on anything malformed."""

    def bad(msg: str, line: int | None) -> ReadError:
        return ReadError(msg, file=file, line=line)

    section = "header"
    title = None
    size = None
    size_line = None
    marked: list[tuple[int, int]] = []
    mark_all = False
    transitions: list[tuple[tuple[int, int, int], int]] = []
    event_names: dict[int, str] = {}
    state_names: dict[int, str] = {}
    ctrl_override: dict[int, bool] = {}
    declared: set[int] = set()
    seen = set()

    for lineno, raw in enumerate(text.splitlines(), start=1):
        if section == "transitions" and raw[:1].isdigit():  # fast path: "src event dst"
            toks = raw.split()
            if len(toks) == 3 and toks[1].isdigit() and toks[2].isdigit() and toks[0].isdigit():
                transitions.append(((int(toks[0]), int(toks[1]), int(toks[2])), lineno))
                continue
        stripped = raw.strip()
        meta = _META.match(stripped) if stripped[:1] == "#" else None
        if meta:
            kind, number, value = meta.group(1), int(meta.group(2)), meta.group(3)
            if kind == "event":
                declared.add(number)
                if value is not None:
                    event_names[number] = value
            elif kind == "state" and value is not None:
                state_names[number] = value
            elif kind in ("controllable", "uncontrollable"):
                ctrl_override[number] = kind == "controllable"
            continue
        body = raw.split("#", 1)[0].strip()
        if not body:
            continue
        head = body.rstrip().lower()
        key = None
        for prefix, sec in _HEADERS.items():
            if head.startswith(prefix) and (":" in head or head == prefix):
                key = sec
        if key is not None:
            if key in seen:
                raise bad(f"section {body.split(':')[0]!r} appears twice", lineno)
            seen.add(key)
            section = key
            continue
        if section == "header":
            if title is None:
                title = body
                continue
            raise bad(f"unexpected text {body!r} before 'State size'", lineno)
        if section == "size":
            if size is not None:
                raise bad(f"unexpected {body!r}: the state size was already given on "
                          f"line {size_line}", lineno)
            try:
                size = int(body)
            except ValueError:
                raise bad(f"state size must be an integer, got {body!r}", lineno) from None
            if size < 0:
                raise bad(f"state size must be >= 0, got {size}", lineno)
            size_line = lineno
        elif section == "marked":
            for tok in body.replace(",", " ").split():
                if tok == "*":
                    mark_all = True
                    continue
                try:
                    marked.append((int(tok), lineno))
                except ValueError:
                    raise bad(f"marker state must be an integer or *, got {tok!r}",
                              lineno) from None
        elif section == "vocal":
            toks = body.replace(",", " ").split()
            if len(toks) != 2 or not all(t.lstrip("-").isdigit() for t in toks):
                raise bad(f"vocal line must be 'state output', got {body!r}", lineno)
        elif section == "transitions":
            toks = body.replace(",", " ").replace("[", " ").replace("]", " ").split()
            if len(toks) % 3 != 0 or not toks:
                raise bad(f"transition must be 'source event target', got {body!r}", lineno)
            try:
                nums = [int(t) for t in toks]
            except ValueError:
                raise bad(f"transition must be three integers, got {body!r}", lineno) from None
            for k in range(0, len(nums), 3):
                transitions.append((tuple(nums[k:k + 3]), lineno))

    if size is None:
        raise bad("no 'State size' section (is this an .ADS file?)", None)
    for s, lineno in marked:
        if not 0 <= s < size:
            raise bad(f"marker state {s} out of range 0..{size - 1}", lineno)
    _check_transitions(transitions, size, bad)
    if size == 0 and transitions:
        raise bad("transitions given for an automaton of 0 states", transitions[0][1])
    alphabet = sorted({t[1] for t, _ in transitions} | set(ctrl_override) | declared)
    controllable = [e for e in alphabet if ctrl_override.get(e, e % 2 == 1)]
    names = None
    if state_names and size:
        names = [state_names.get(s, str(s)) for s in range(size)]
    return Automaton(
        size, np.array([t for t, _ in transitions], dtype=np.int64).reshape(-1, 3),
        marked=range(size) if mark_all else [s for s, _ in marked], initial=0,
        alphabet=alphabet, controllable=controllable,
        name=name or title or (Path(file).stem if file else "DES"),
        event_names=event_names, state_names=names)


def _check_transitions(transitions, size: int, bad) -> None:
    """Range and determinism of all transitions at once; the first problem by line."""
    if not transitions:
        return
    arr = np.array([t for t, _ in transitions], dtype=np.int64)
    lines = np.array([ln for _, ln in transitions], dtype=np.int64)
    src, ev, dst = arr[:, 0], arr[:, 1], arr[:, 2]
    problems = []  # (line, message)
    for what, col in (("source", src), ("target", dst)):
        out = np.flatnonzero((col < 0) | (col >= size))
        if out.size:
            i = int(out[0])
            problems.append((int(lines[i]), f"transition {src[i]} {ev[i]} {dst[i]}: {what} state "
                                            f"{col[i]} out of range 0..{size - 1}"))
    neg = np.flatnonzero(ev < 0)
    if neg.size:
        i = int(neg[0])
        problems.append((int(lines[i]), f"transition {src[i]} {ev[i]} {dst[i]}: event codes "
                                        f"are >= 0"))
    order = np.lexsort((lines, ev, src))
    s, e, d, ln = src[order], ev[order], dst[order], lines[order]
    clash = np.flatnonzero((s[1:] == s[:-1]) & (e[1:] == e[:-1]) & (d[1:] != d[:-1]))
    if clash.size:
        i = int(clash[np.argmin(ln[clash + 1])])
        problems.append((int(ln[i + 1]), f"nondeterministic: state {s[i]} has event {e[i]} to "
                                         f"{d[i]} (line {ln[i]}) and to {d[i + 1]}"))
    if problems:
        line, msg = min(problems)
        raise bad(msg, line)


def write_ads(a: Automaton, path) -> Path:
    path = Path(path)
    path.write_text(format_ads(a), encoding="ascii", errors="replace")
    return path


def read_ads(path) -> Automaton:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise ReadError(f"cannot read: {exc.strerror}", file=str(path)) from None
    return parse_ads(text, file=str(path))

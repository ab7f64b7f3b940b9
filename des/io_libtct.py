"""The `.DES` files of libtct (the TCT engine inside the `pitct` Python package).

libtct 2.0 stores a DES as a MessagePack map::

    {"name": "libtct", "version": "2.0", "size": N, "init": 0,
     "states": {q: {"marked": bool, "next": [[event, target], ...] or nil, "vocal": 0}}}

Writing this format lets TCT's own programs (SYNC, SUPCON, ...) run on automata built
here, and reading it brings their results back without going through pitct's Python
layer; the tests use both directions to check compatibility.  Like every TCT format it
has no alphabet beyond the events on transitions, no names and parity controllability;
the initial state is 0 (the writer swaps the initial state with 0).
"""

from __future__ import annotations

from pathlib import Path

import msgpack

from des.automaton import Automaton
from des.io_errors import ReadError


def to_bytes(a: Automaton) -> bytes:
    perm = list(range(a.n_states))
    if a.n_states and a.initial != 0:
        perm[0], perm[a.initial] = a.initial, 0
    nxt: dict[int, list[list[int]]] = {}
    for s, e, d in a.transitions.tolist():
        nxt.setdefault(perm[s], []).append([e, perm[d]])
    marked = {perm[s] for s in a.marked.tolist()}
    states = {}
    for q in range(a.n_states):
        rows = sorted(nxt.get(q, []))
        states[q] = {"marked": q in marked, "next": rows or None, "vocal": 0}
    doc = {"name": "libtct", "version": "2.0", "size": a.n_states, "init": 0,
           "states": states}
    return msgpack.packb(doc, use_bin_type=True)


def from_bytes(data: bytes, *, file: str | None = None, name: str | None = None) -> Automaton:
    def bad(msg: str) -> ReadError:
        return ReadError(msg, file=file)

    try:
        doc = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise bad(f"not a libtct .DES file (MessagePack: {exc})") from None
    if not isinstance(doc, dict) or "states" not in doc or "size" not in doc:
        raise bad("not a libtct .DES file (no 'size'/'states')")
    size = doc["size"]
    states = doc["states"] or {}
    if not isinstance(size, int) or size < 0 or not isinstance(states, dict):
        raise bad("malformed libtct .DES header")
    init = doc.get("init", 0)
    transitions, marked = [], []
    for q, info in states.items():
        if not isinstance(q, int) or not 0 <= q < size or not isinstance(info, dict):
            raise bad(f"malformed state entry {q!r}")
        if info.get("marked"):
            marked.append(q)
        for pair in info.get("next") or []:
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise bad(f"state {q}: malformed transition {pair!r}")
            transitions.append((q, int(pair[0]), int(pair[1])))
    try:
        return Automaton(size, transitions, marked=marked, initial=init if size else 0,
                         name=name or (Path(file).stem if file else "DES"))
    except ValueError as exc:
        raise bad(str(exc)) from None


def write_libtct(a: Automaton, path) -> Path:
    path = Path(path)
    path.write_bytes(to_bytes(a))
    return path


def read_libtct(path) -> Automaton:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ReadError(f"cannot read: {exc.strerror}", file=str(path)) from None
    return from_bytes(data, file=str(path))

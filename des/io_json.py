"""JSON form of an automaton: every attribute, names and controllability included.

The document is a plain object so that other tools (and people) can read it::

    {"format": "overseer-automaton", "version": 1, "name": "SUP",
     "n_states": 3, "initial": 0, "marked": [0],
     "alphabet": [1, 2], "controllable": [1],
     "transitions": [[0, 1, 1], [1, 2, 0]],
     "event_names": {"1": "start", "2": "done"},
     "state_names": ["idle", "busy", "..."]}        # or null

Event-name keys are strings because JSON object keys are.  Reading checks the shape of
every field and reports the first bad one by name; the automaton itself is checked by
`des.Automaton` (determinism, ranges), whose message is passed on.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from des.automaton import Automaton
from des.io_errors import ReadError

FORMAT = "overseer-automaton"
VERSION = 1


def to_dict(a: Automaton) -> dict:
    """The JSON-ready dictionary of an automaton."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "name": a.name,
        "n_states": int(a.n_states),
        "initial": int(a.initial),
        "marked": a.marked.tolist(),
        "alphabet": [int(e) for e in a.alphabet],
        "controllable": [int(e) for e in a.controllable],
        "transitions": a.transitions.tolist(),
        "event_names": {str(int(k)): str(v) for k, v in sorted(a.event_names.items())},
        "state_names": None if a.state_names is None else [str(s) for s in a.state_names],
    }


def from_dict(doc, *, file: str | None = None) -> Automaton:
    """Rebuild an automaton from `to_dict`'s dictionary; ReadError on any bad field."""

    def bad(msg: str) -> ReadError:
        return ReadError(msg, file=file)

    if not isinstance(doc, dict):
        raise bad(f"expected a JSON object, got {type(doc).__name__}")
    if doc.get("format", FORMAT) != FORMAT:
        raise bad(f"'format' is {doc.get('format')!r}, expected {FORMAT!r}")
    if doc.get("version", VERSION) != VERSION:
        raise bad(f"'version' {doc.get('version')!r} is not supported (this reader "
                  f"knows version {VERSION})")
    known = {"format", "version", "name", "n_states", "initial", "marked", "alphabet",
             "controllable", "transitions", "event_names", "state_names"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise bad(f"unknown key(s) {unknown}; known keys: {sorted(known)}")
    for key in ("n_states", "transitions"):
        if key not in doc:
            raise bad(f"missing key {key!r}")

    def integer(value, what):
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad(f"{what} must be an integer, got {value!r}")
        return value

    def int_list(key):
        value = doc.get(key)
        if value is None:
            return None
        if not isinstance(value, list):
            raise bad(f"{key!r} must be a list of integers, got {value!r}")
        return [integer(v, f"{key}[{i}]") for i, v in enumerate(value)]

    n_states = integer(doc["n_states"], "'n_states'")
    initial = integer(doc.get("initial", 0), "'initial'")
    rows = doc["transitions"]
    if not isinstance(rows, list):
        raise bad("'transitions' must be a list of [src, event, dst] triples")
    if all(type(r) is list and len(r) == 3 and type(r[0]) is int and type(r[1]) is int
           and type(r[2]) is int for r in rows):  # fast path, the usual case
        transitions = np.array(rows, dtype=np.int64).reshape(-1, 3)
    else:
        for i, row in enumerate(rows):
            if not isinstance(row, list) or len(row) != 3:
                raise bad(f"transitions[{i}] must be a [src, event, dst] triple, got {row!r}")
            for v in row:
                integer(v, f"transitions[{i}]")
        raise bad("'transitions' must hold integers")  # not reached: integer() raised
    names = doc.get("event_names") or {}
    if not isinstance(names, dict):
        raise bad("'event_names' must be an object {code: name}")
    event_names = {}
    for k, v in names.items():
        try:
            code = int(k)
        except ValueError:
            raise bad(f"event_names key {k!r} is not an event code") from None
        if not isinstance(v, str):
            raise bad(f"event_names[{k!r}] must be a string, got {v!r}")
        event_names[code] = v
    state_names = doc.get("state_names")
    if state_names is not None:
        if not isinstance(state_names, list) or not all(isinstance(s, str) for s in state_names):
            raise bad("'state_names' must be a list of strings or null")
    name = doc.get("name", "A")
    if not isinstance(name, str):
        raise bad(f"'name' must be a string, got {name!r}")
    try:
        return Automaton(n_states, transitions, marked=int_list("marked") or [],
                         initial=initial, alphabet=int_list("alphabet"),
                         controllable=int_list("controllable"), name=name,
                         event_names=event_names, state_names=state_names)
    except ValueError as exc:
        raise bad(str(exc)) from None


def dumps(a: Automaton, indent: int | None = 1) -> str:
    """JSON text of an automaton: one field per line, one transition per line."""
    d = to_dict(a)
    if indent is None:
        return json.dumps(d)
    pad = " " * indent
    lines = []
    for key, value in d.items():
        if key == "transitions" and value:
            body = ",\n".join(f"{pad * 2}[{s}, {e}, {d}]" for s, e, d in value)
            lines.append(f'{pad}"{key}": [\n{body}\n{pad}]')
        elif key in ("event_names", "state_names") and value:
            items = value.items() if isinstance(value, dict) else enumerate(value)
            parts = [(f"{json.dumps(k)}: " if isinstance(value, dict) else "") + json.dumps(v)
                     for k, v in items]
            opening, closing = ("{", "}") if isinstance(value, dict) else ("[", "]")
            body = ",\n".join(pad * 2 + p for p in parts)
            lines.append(f'{pad}"{key}": {opening}\n{body}\n{pad}{closing}')
        else:
            lines.append(f"{pad}{json.dumps(key)}: {json.dumps(value)}")
    return "{\n" + ",\n".join(lines) + "\n}"


def loads(text: str, *, file: str | None = None) -> Automaton:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ReadError(f"not valid JSON: {exc.msg} (column {exc.colno})", file=file,
                        line=exc.lineno) from None
    return from_dict(doc, file=file)


def write_json(a: Automaton, path) -> Path:
    path = Path(path)
    path.write_text(dumps(a) + "\n", encoding="utf-8")
    return path


def read_json(path) -> Automaton:
    path = Path(path)
    return loads(path.read_text(encoding="utf-8"), file=str(path))

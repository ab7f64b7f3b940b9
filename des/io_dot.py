"""Graphviz drawings of automata, in the conventions of the supervisory-control literature.

Controllable transitions are solid, uncontrollable ones dashed; marked states are
double circles; the initial state has an entry arrow.  Edge labels carry the event code
and, when known, its name ("19 moving box"); state labels the number and, when known,
the name.  `to_dot` needs nothing installed; `render` turns the text into SVG or PNG
with the `graphviz` package and needs Graphviz's `dot` binary (`dot_available()`).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from des.automaton import Automaton

BIG_GRAPH = 80  # transitions above which the layout trades polish for speed
HUGE_GRAPH = 300  # transitions above which `dot` takes many seconds: use `sfdp`


def _quote(text: str) -> str:
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_dot(a: Automaton, *, title: str | None = None, event_names: bool = True,
           state_names: bool = True, rankdir: str = "LR") -> str:
    """DOT text of `a`.  Set `event_names`/`state_names` False for code-only labels."""
    ctrl = set(a.controllable)
    lines = [
        f"digraph {_quote(a.name or 'DES')} {{",
        f"  rankdir={rankdir};",
        f"  label={_quote(title if title is not None else _default_title(a))};",
        "  labelloc=t;",
        '  fontname="Helvetica";',
        '  node [shape=circle, fontname="Helvetica", fontsize=11];',
        '  edge [fontname="Helvetica", fontsize=10];',
    ]
    if a.n_transitions > BIG_GRAPH:
        # dot's default crossing minimisation and spline routing take seconds here
        lines.append("  nslimit=2; mclimit=0.5; splines=line;")
    if a.n_states:
        lines.append('  __start [shape=point, width=0.08, label=""];')
        lines.append(f"  __start -> {int(a.initial)};")
    marked = set(a.marked.tolist())
    for s in range(a.n_states):
        label = str(s)
        if state_names and a.state_names is not None and a.state_names[s] not in ("", str(s)):
            label += "\n" + a.state_names[s]
        shape = "doublecircle" if s in marked else "circle"
        lines.append(f"  {s} [label={_quote(label)}, shape={shape}];")
    for src, ev, dst in a.transitions.tolist():
        label = str(ev)
        if event_names and ev in a.event_names:
            label += " " + a.event_names[ev]
        style = "solid" if ev in ctrl else "dashed"
        lines.append(f"  {src} -> {dst} [label={_quote(label)}, style={style}];")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _default_title(a: Automaton) -> str:
    return (f"{a.name}: {a.n_states} states, {a.n_transitions} transitions "
            f"(solid: controllable, dashed: uncontrollable)")


def write_dot(a: Automaton, path, **kwargs) -> Path:
    path = Path(path)
    path.write_text(to_dot(a, **kwargs), encoding="utf-8")
    return path


def dot_available() -> bool:
    """Whether Graphviz's `dot` program is installed (Debian package `graphviz`)."""
    return shutil.which("dot") is not None


def layout_engine(a: Automaton) -> str:
    """Graphviz engine for drawing `a`: layered `dot`, or force-directed `sfdp` when big."""
    return "sfdp" if a.n_transitions > HUGE_GRAPH else "dot"


def render(a_or_dot, path, *, format: str | None = None, engine: str | None = None,
           **kwargs) -> Path:
    """Draw an automaton (or DOT text) to `path`; the format defaults to its suffix.

    The engine defaults to `layout_engine(a)` (``"dot"`` for DOT text).  Raises
    RuntimeError when Graphviz is missing, saying what to install.
    """
    import graphviz

    path = Path(path)
    fmt = format or path.suffix.lstrip(".") or "svg"
    if fmt not in ("svg", "png", "pdf"):
        raise ValueError(f"unsupported drawing format {fmt!r} (svg, png or pdf)")
    if not dot_available():
        raise RuntimeError("Graphviz's `dot` is not installed (apt-get install graphviz); "
                           "the .dot file can still be drawn elsewhere")
    if isinstance(a_or_dot, str):
        text, engine = a_or_dot, engine or "dot"
    else:
        text, engine = to_dot(a_or_dot, **kwargs), engine or layout_engine(a_or_dot)
    source = graphviz.Source(text, engine=engine)
    if engine == "sfdp":
        source = graphviz.Source(text.replace("{\n", "{\n  overlap=prism;\n", 1), engine=engine)
    data = source.pipe(format=fmt)
    path.write_bytes(data)
    return path

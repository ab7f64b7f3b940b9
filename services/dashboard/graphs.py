"""The cell's automata as SVG for the page: des' DOT, drawn by Graphviz, with addressable ids.

Every state node gets the SVG id ``{prefix}-s{state}`` and every transition the id
``{prefix}-e-{src}-{event}-{dst}``, so the page can highlight the current state and mark
the transitions the supervisor enables without re-rendering anything.  The supervisor is
prefix ``sup``; a machine ``m-{machine id}``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import graphviz

from des.automaton import Automaton
from des.io_dot import dot_available, layout_engine, to_dot
from des.model import Cell

_NODE = re.compile(r"^(\s*)(\d+) \[(.*)\];$")
_EDGE = re.compile(r"^(\s*)(\d+) -> (\d+) \[label=\"(\d+)[^\"]*\"(.*)\];$")
_SVG_SIZE = re.compile(r'<svg width="[^"]*" height="[^"]*"')


@dataclass(frozen=True)
class Graph:
    """One drawn automaton: its SVG and what the page needs to address its parts."""

    key: str  # "supervisor" or a machine id
    prefix: str
    title: str
    svg: str
    states: list[str]
    transitions: list[tuple[int, int, int]]


def addressable_dot(a: Automaton, prefix: str) -> str:
    """des' DOT text of `a` with SVG ids on every state and transition, filled nodes, no title.

    Edges carry the event code only (the page lists the names; a tooltip shows them) and a
    product state's name "Idle, Walking, Idle" is written one component per line, which
    keeps the drawing compact enough to read at page width.
    """
    if a.state_names is not None:
        a = a.with_(state_names=[str(n).replace(", ", "\n") for n in a.state_names])
    out = []
    for line in to_dot(a, title="", event_names=False).splitlines():
        m = _EDGE.match(line)
        if m:
            indent, src, dst, ev, _ = m.groups()
            tip = a.event_names.get(int(ev), "").replace("\\", "").replace('"', "'")
            line = line[:-2] + f', id="{prefix}-e-{src}-{ev}-{dst}", tooltip="{ev} {tip}"];'
        else:
            m = _NODE.match(line)
            if m:
                line = line[:-2] + f', id="{prefix}-s{m.group(2)}"];'
        out.append(line)
        if line.strip().startswith("edge ["):
            out.append('  node [style=filled, fillcolor="#ffffff", color="#44546a"];')
            out.append('  edge [color="#5b6b7f", fontcolor="#33414f"];')
            out.append('  edge [fontsize=12];')
            out.append('  bgcolor="transparent"; pad=0.1; nodesep=0.2; ranksep=0.3;')
    return "\n".join(out) + "\n"


def svg_of(a: Automaton, prefix: str) -> str:
    """Inline-able SVG (no XML prolog) of `a`; raises RuntimeError without Graphviz."""
    if not dot_available():
        raise RuntimeError("Graphviz's `dot` is not installed (apt-get install graphviz)")
    engine = layout_engine(a)
    data = graphviz.Source(addressable_dot(a, prefix), engine=engine).pipe(format="svg").decode("utf-8")
    data = data[data.index("<svg"):].strip()  # no XML prolog or comments: inlined into the page
    # the page sizes the drawing (the viewBox keeps its proportions)
    return _SVG_SIZE.sub('<svg class="automaton" preserveAspectRatio="xMidYMid meet"', data, count=1)


def cell_graphs(cell: Cell) -> dict[str, Graph]:
    """The supervisor and every machine of `cell`, drawn once (the model does not change)."""
    out: dict[str, Graph] = {}
    sup = cell.supervisor()
    out["supervisor"] = Graph("supervisor", "sup", f"Supervisor S = SUPCON(G, E) of {cell.name}",
                              svg_of(sup, "sup"), _names(sup), [tuple(t) for t in sup.transitions.tolist()])
    for mid, a in cell.machines.items():
        title = cell.machine_titles.get(mid) or mid
        out[mid] = Graph(mid, f"m-{mid}", title, svg_of(a, f"m-{mid}"), _names(a),
                         [tuple(t) for t in a.transitions.tolist()])
    return out


def _names(a: Automaton) -> list[str]:
    if a.state_names is None:
        return [str(s) for s in range(a.n_states)]
    return [str(n) for n in a.state_names]

"""des: discrete-event systems and supervisory control (Ramadge-Wonham, TCT-compatible).

Events are integers (odd = controllable, even = uncontrollable unless an automaton
says otherwise). Every operation returns a new `Automaton` whose states are
reachable and numbered in breadth-first order of discovery from the initial
state, the events of a state taken in increasing code order (TCT's numbering).
"""
from des.automaton import Automaton

__all__ = ["Automaton"]

# readers, writers and models

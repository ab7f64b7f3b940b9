"""des: discrete-event systems and supervisory control (Ramadge-Wonham, TCT-compatible).

Events are integers (odd = controllable, even = uncontrollable unless an automaton
says otherwise). Every operation returns a new `Automaton` whose states are
reachable and numbered in breadth-first order of discovery from the initial
state, the events of a state taken in increasing code order (TCT's numbering).
"""
from des.automaton import Automaton
from des.compare import canonical, isomorph
from des.control import ControllabilityResult, condat, is_controllable, nonconflict
from des.minimize import minstate
from des.product import meet, sync
from des.reach import coreachable, is_nonblocking, is_trim, reachable, subautomaton, trim
from des.selfloop import selfloop
from des.supcon import supcon

__all__ = [
    "Automaton", "sync", "meet", "supcon", "trim", "selfloop", "minstate",
    "is_controllable", "ControllabilityResult", "nonconflict", "isomorph", "condat",
    "reachable", "coreachable", "subautomaton", "is_nonblocking", "is_trim", "canonical",
]

# readers, writers and models

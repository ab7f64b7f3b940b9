"""Differential tests: des against libFAUDES and TCT (pitct) on random small automata.

Results are compared as LANGUAGES -- marked language L_m and closed language L, by a
product walk that returns a distinguishing string -- and, against TCT, also as
automata (isomorphic, same sizes), since des follows TCT's constructions.
Inputs reach the oracles through their own APIs (faudes.System.SetTransition,
pitct.create) and results come back through their own readers (ToLists, pitct.trans).
"""

from __future__ import annotations

from collections import deque
from pathlib import Path

import pytest
from hypothesis import example, given, settings, strategies as st

import des
from des.model import load_cell
from des.oracles import to_faudes

faudes = pytest.importorskip("faudes")
pitct = pytest.importorskip("pitct")

EXAMPLES = dict(max_examples=40, deadline=None)
pytestmark = pytest.mark.filterwarnings("ignore:Too many number of state")


# --------------------------------------------------------------------- inputs
@st.composite
def automata(draw, events=(0, 1, 2, 3, 4, 5), max_states=5, density=3, min_marked=0):
    """Initial state 0 (TCT's convention), parity controllability, random marking."""
    n = draw(st.integers(1, max_states))
    rows = []
    for s in range(n):
        for e in events:
            if draw(st.integers(0, density)) == 0:
                rows.append((s, e, draw(st.integers(0, n - 1))))
    marked = draw(st.lists(st.integers(0, n - 1), min_size=min_marked, max_size=n, unique=True))
    return des.Automaton(n, rows, marked=marked)


plants = automata(events=(0, 1, 2, 3, 4, 5), density=2, min_marked=1)
# sparse specifications (often nothing survives) and complete ones (marking matters)
specs = st.one_of(automata(events=(0, 1, 2, 3, 5), density=1, min_marked=1),
                  automata(events=(0, 1, 2, 3, 5), density=0, min_marked=1),
                  automata(events=(0, 1, 2, 3, 4, 5), density=0, min_marked=1))


# ------------------------------------------------------------- language check
def language_difference(a: des.Automaton, b: des.Automaton, marked: bool):
    """A string in exactly one of L(a), L(b) (or L_m), or None when they are equal."""
    def step(aut, q, e):
        return -1 if q < 0 else (aut.next_state(q, e) if aut.next_state(q, e) is not None else -1)

    def is_marked(aut, q):
        return q >= 0 and aut.is_marked(q)

    qa = a.initial if a.n_states else -1
    qb = b.initial if b.n_states else -1
    if (qa < 0) != (qb < 0):
        return ()  # one language is empty, the other contains the empty string
    if qa < 0:
        return None
    start = (qa, qb)
    parent = {start: None}
    queue = deque([start])
    events = sorted(set(a.alphabet) | set(b.alphabet))
    while queue:
        pa, pb = queue.popleft()
        if marked and is_marked(a, pa) != is_marked(b, pb):
            return _trace(parent, (pa, pb))
        for e in events:
            na, nb = step(a, pa, e), step(b, pb, e)
            if na < 0 and nb < 0:
                continue
            if not marked and (na < 0) != (nb < 0):
                return _trace(parent, (pa, pb)) + (e,)
            if (na, nb) not in parent:
                parent[(na, nb)] = ((pa, pb), e)
                queue.append((na, nb))
    return None


def _trace(parent, node):
    out = []
    while parent[node] is not None:
        node, e = parent[node]
        out.append(e)
    return tuple(reversed(out))


def assert_same_languages(ours, theirs, what):
    for marked in (True, False):
        diff = language_difference(ours, theirs, marked)
        kind = "L_m" if marked else "L"
        assert diff is None, f"{what}: {kind} differ on string {list(diff)}"


def test_language_check_can_fail():
    a = des.Automaton(2, [(0, 1, 1), (1, 2, 0)], marked=[0])
    b = des.Automaton(2, [(0, 1, 1), (1, 2, 0)], marked=[1])
    c = des.Automaton(2, [(0, 1, 1)], marked=[0])
    assert language_difference(a, b, marked=True) == ()
    assert language_difference(a, b, marked=False) is None
    assert language_difference(a, c, marked=False) == (1, 2)
    assert language_difference(a, c, marked=True) == (1, 2)
    assert language_difference(a, des.Automaton.empty(), marked=False) == ()


# ------------------------------------------------------------------ libFAUDES
def from_faudes(g) -> des.Automaton:
    lists = g.ToLists()
    states, delta, init, marked = lists[0], lists[-3], lists[-2], lists[-1]
    if not states:
        return des.Automaton.empty()
    if not init:  # faudes keeps states but no initial state: empty language
        return des.Automaton.empty()
    # number from the initial state so that our automaton has the same initial state
    order = [init[0]] + [q for q in states if q != init[0]]
    num = {q: i for i, q in enumerate(order)}
    return des.Automaton(len(order), [(num[s], int(e[1:]), num[d]) for s, e, d in delta],
                         marked=[num[q] for q in marked])


def faudes_op(op, *gens):
    out = faudes.System() if op in (faudes.SupCon,) else faudes.Generator()
    op(*gens, out)
    return from_faudes(out)


# ------------------------------------------------------------------------ TCT
@pytest.fixture(scope="module")
def tct(tmp_path_factory):
    pitct.init(str(tmp_path_factory.mktemp("tct_oracle")), overwrite=True)


def to_tct(name: str, a: des.Automaton) -> str:
    assert a.initial == 0
    pitct.create(name, a.n_states, a.transition_list(), [int(m) for m in a.marked])
    return name


def from_tct(name: str) -> des.Automaton:
    size = pitct.statenum(name)
    if size == 0:
        return des.Automaton.empty()
    return des.Automaton(size, pitct.trans(name, convert=False),
                         marked=pitct.marker(name, convert=False))


def same_as_tct(ours: des.Automaton, theirs: des.Automaton, what: str):
    """Same automaton up to state numbering (TCT keeps only events on transitions)."""
    assert (ours.n_states, ours.n_transitions) == (theirs.n_states, theirs.n_transitions), what
    if ours.n_states:
        bare = des.Automaton(ours.n_states, ours.transitions, ours.marked, ours.initial)
        assert des.isomorph(bare, theirs), what


# ---------------------------------------------------------------------- tests
@settings(**EXAMPLES)
@given(automata(), automata(events=(1, 2, 5, 6, 7)))
def test_sync(tct, a, b):
    ours = des.sync(a, b)
    assert_same_languages(ours, faudes_op(faudes.Parallel, to_faudes(a), to_faudes(b)),
                          "SYNC vs faudes.Parallel")
    pitct.sync("SAB", to_tct("SA", a), to_tct("SB", b))
    theirs = from_tct("SAB")
    assert_same_languages(ours, theirs, "SYNC vs TCT sync")
    same_as_tct(ours, theirs, "SYNC vs TCT sync")


@settings(**EXAMPLES)
@given(automata(), automata())
def test_meet(tct, a, b):
    ours = des.meet(a, b)
    assert_same_languages(ours, faudes_op(faudes.Product, to_faudes(a), to_faudes(b)),
                          "MEET vs faudes.Product")
    pitct.meet("MAB", to_tct("MA", a), to_tct("MB", b))
    theirs = from_tct("MAB")
    assert_same_languages(ours, theirs, "MEET vs TCT meet")
    same_as_tct(ours, theirs, "MEET vs TCT meet")


@settings(**EXAMPLES)
@given(automata(max_states=6, density=2))
def test_trim(tct, a):
    ours = des.trim(a)
    g = to_faudes(a)
    g.Trim()
    assert_same_languages(ours, from_faudes(g), "TRIM vs faudes Trim")
    pitct.trim("TT", to_tct("TA", a))
    theirs = from_tct("TT")
    assert_same_languages(ours, theirs, "TRIM vs TCT trim")
    same_as_tct(ours, theirs, "TRIM vs TCT trim")


@settings(max_examples=80, deadline=None)
@given(plants, specs)
def test_supcon(tct, plant, spec):
    ours = des.supcon(plant, spec)
    union = set(plant.alphabet) | set(spec.alphabet)
    theirs_f = faudes_op(faudes.SupCon, to_faudes(plant, alphabet=union), to_faudes(spec, alphabet=union))
    assert_same_languages(ours, theirs_f, "SUPCON vs faudes.SupCon")
    pitct.supcon("SUP", to_tct("G", plant), to_tct("E", spec))
    theirs = from_tct("SUP")
    assert_same_languages(ours, theirs, "SUPCON vs TCT supcon")
    same_as_tct(ours, theirs, "SUPCON vs TCT supcon")
    if ours.n_states:
        assert des.is_controllable(plant, ours)
        assert des.is_nonblocking(ours)


@settings(**EXAMPLES)
@given(plants, specs)
def test_is_controllable_and_nonconflict(plant, spec):
    k = des.meet(plant, spec)  # a sublanguage of L(G)
    union = set(plant.alphabet) | set(spec.alphabet)
    fk, fg = to_faudes(k, alphabet=union), to_faudes(plant, alphabet=union)
    assert bool(des.is_controllable(plant, k)) == faudes.IsControllable(fg, fk)
    prod = faudes.Generator()
    faudes.Product(to_faudes(plant), to_faudes(spec), prod)
    assert des.nonconflict(plant, spec) == faudes.IsNonblocking(prod)


def tct_condat(plant: str, sup: str) -> dict[int, tuple[int, ...]]:
    """TCT's CONDAT, read from its printed table (pitct's own parser keeps two events)."""
    pitct.condat("DAT", plant, sup)
    pitct.printdat("DATTXT", "DAT")
    text = (Path(pitct.des.conf.SAVE_FOLDER) / "DATTXT.TXT").read_text()
    out: dict[int, list[int]] = {}
    state = None
    for tok in text.split("control data:", 1)[1].split():
        if tok.endswith(":"):
            state = int(tok[:-1])
            out[state] = []
        elif tok.isdigit() and state is not None:
            out[state].append(int(tok))
    return {s: tuple(sorted(v)) for s, v in out.items() if v}


PAPER = load_cell("paper")


@settings(**EXAMPLES)
@given(plants, specs)
# random cases rarely disable anything (1 of 40 did): the paper's cell disables 1 and 21 at once
@example(PAPER.plant(), PAPER.spec())
def test_condat(tct, plant, spec):
    sup = des.supcon(plant, spec)
    if not sup.n_states:
        return
    ours = {x: tuple(sorted(v)) for x, v in des.condat(plant, sup).items() if v}
    to_tct("CG", plant)
    write_sup = des.Automaton(sup.n_states, sup.transitions, sup.marked, sup.initial)
    assert write_sup.initial == 0
    to_tct("CS", write_sup)
    assert ours == tct_condat("CG", "CS")


@settings(**EXAMPLES)
@given(automata(max_states=6, density=2))
def test_minstate(tct, a):
    ours = des.minstate(a)
    g = to_faudes(a)
    fm = faudes.Generator()
    faudes.StateMin(g, fm)
    theirs_f = from_faudes(fm)
    assert_same_languages(ours, theirs_f, "MINSTATE vs faudes.StateMin")
    pitct.minstate("MM", to_tct("MA", a))
    theirs = from_tct("MM")
    assert_same_languages(ours, theirs, "MINSTATE vs TCT minstate")
    same_as_tct(ours, theirs, "MINSTATE vs TCT minstate")
    assert ours.n_states <= len(des.reachable(a))  # no unreachable state is kept


@settings(**EXAMPLES)
@given(automata(), st.lists(st.sampled_from([1, 2, 6, 7, 9]), unique=True, min_size=1))
def test_selfloop(tct, a, events):
    try:
        ours = des.selfloop(a, events)
    except ValueError:
        # only when an event already leads elsewhere: TCT would make it nondeterministic
        assert any(a.next_state(q, e) not in (None, q) for q in range(a.n_states) for e in events)
        return
    pitct.selfloop("SL", to_tct("SLA", a), events)
    same_as_tct(ours, from_tct("SL"), "SELFLOOP vs TCT selfloop")


@settings(**EXAMPLES)
@given(automata(), automata(), st.randoms(use_true_random=False))
def test_isomorph_and_nonconflict(tct, a, b, rnd):
    # des.isomorph compares reachable parts, TCT's whole automata: compare on reachable ones
    a, b = des.canonical(a), des.canonical(b)
    perm = list(range(1, a.n_states))
    rnd.shuffle(perm)
    perm = [0] + perm  # keep the initial state at 0 (TCT's convention)
    shuffled = des.Automaton(a.n_states, [(perm[s], e, perm[d]) for s, e, d in a.transition_list()],
                             marked=[perm[int(m)] for m in a.marked])
    to_tct("IA", a), to_tct("IB", b), to_tct("IS", shuffled)
    assert des.isomorph(a, shuffled) and pitct.isomorph("IA", "IS")
    assert des.isomorph(a, b) == pitct.isomorph("IA", "IB")
    assert des.nonconflict(a, b) == pitct.nonconflict("IA", "IB")

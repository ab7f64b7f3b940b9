"""Unit tests of the des core on small hand-checked automata, the paper's figures,
and a small transfer line against libFAUDES and TCT."""
from __future__ import annotations

import numpy as np
import pytest

import des
from des.examples import transfer_line, transfer_line_problem
from des.oracles import to_faudes


def rows(a: des.Automaton) -> list[tuple[int, int, int]]:
    return [tuple(int(x) for x in r) for r in a.transitions]


# --------------------------------------------------------------------- Automaton
def test_automaton_sorts_transitions_and_derives_alphabet_and_controllable():
    a = des.Automaton(3, [(1, 4, 2), (0, 3, 1), (1, 2, 0), (2, 5, 0)], marked=[2, 0])
    assert rows(a) == [(0, 3, 1), (1, 2, 0), (1, 4, 2), (2, 5, 0)]
    assert isinstance(a.transitions, np.ndarray) and a.transitions.dtype == np.int64
    assert a.n_states == 3 and a.n_transitions == 4
    assert a.marked.tolist() == [0, 2]
    assert a.alphabet == (2, 3, 4, 5)
    assert a.controllable == (3, 5)
    assert a.uncontrollable == (2, 4)
    assert a.next_state(1, 4) == 2 and a.next_state(1, 3) is None
    assert a.enabled(1) == [2, 4]
    assert a.is_marked(2) and not a.is_marked(1)
    assert a.successors(2).tolist() == [-1, 0, -1]
    assert a.table.shape == (3, 4)
    assert "3 states" in repr(a) and "4 transitions" in repr(a)


def test_automaton_explicit_alphabet_and_controllable():
    a = des.Automaton(1, [(0, 1, 0)], marked=[0], alphabet=[1, 2, 8], controllable=[2])
    assert a.alphabet == (1, 2, 8) and a.controllable == (2,)
    with pytest.raises(ValueError, match=r"events \[1\] occur on transitions"):
        des.Automaton(1, [(0, 1, 0)], alphabet=[2])
    with pytest.raises(ValueError, match="not in the alphabet"):
        des.Automaton(1, [(0, 1, 0)], controllable=[3])


def test_automaton_rejects_nondeterminism_naming_state_and_event():
    with pytest.raises(ValueError, match="state 1 has event 7 to both 0 and 2"):
        des.Automaton(3, [(0, 1, 1), (1, 7, 2), (1, 7, 0)])
    # the same transition twice is not nondeterministic
    assert des.Automaton(2, [(0, 1, 1), (0, 1, 1)]).n_transitions == 1


@pytest.mark.parametrize("kwargs, message", [
    (dict(n_states=2, transitions=[(0, 1, 2)]), "target state 2 out of range"),
    (dict(n_states=2, transitions=[(-1, 1, 0)]), "source state -1 out of range"),
    (dict(n_states=2, transitions=[(0, -3, 1)]), "negative event"),
    (dict(n_states=2, initial=2), "initial state 2 out of range"),
    (dict(n_states=2, marked=[5]), "marked state 5 out of range"),
    (dict(n_states=0, initial=1), "empty automaton"),
])
def test_automaton_rejects_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        des.Automaton(**kwargs)


def test_marked_as_boolean_mask():
    a = des.Automaton(3, [(0, 1, 1)], marked=np.array([True, False, True]))
    assert a.marked.tolist() == [0, 2]
    with pytest.raises(ValueError, match="boolean `marked` mask needs 3 entries"):
        des.Automaton(3, [], marked=np.array([True, False]))


def test_products_without_events_and_of_one_automaton():
    lone = des.Automaton(2, [], marked=[0])
    assert (des.sync(lone).n_states, des.meet(lone, lone).n_states) == (1, 1)
    a = des.Automaton(3, [(0, 1, 2), (1, 1, 0)], marked=[2])      # state 1 unreachable
    assert rows(des.sync(a)) == [(0, 1, 1)]


def test_sparse_code_index_gives_the_same_products(monkeypatch):
    import des._engine as engine
    plant, spec = transfer_line_problem(4)
    dense = (des.supcon(plant, spec), des.sync(*transfer_line(4)[0]))
    monkeypatch.setattr(engine, "DENSE_CODE_LIMIT", 1)
    sparse = (des.supcon(plant, spec), des.sync(*transfer_line(4)[0]))
    assert dense[0] == sparse[0] and dense[1] == sparse[1]


def test_empty_automaton_and_equality():
    e = des.Automaton(0)
    assert e.n_states == 0 and e.is_empty and e.n_transitions == 0
    a = des.Automaton(2, [(0, 1, 1)], [1])
    assert a == des.Automaton(2, [(0, 1, 1)], [1], name="other")
    assert a != des.Automaton(2, [(0, 1, 1)], [0])


# --------------------------------------------------------------------- products
A = des.Automaton(2, [(0, 1, 1), (1, 2, 0)], marked=[0], name="A")   # events 1, 2
B = des.Automaton(2, [(0, 2, 1), (1, 3, 0)], marked=[0], name="B")   # events 2, 3


def test_sync_shared_and_unshared_events():
    s, states = des.sync(A, B, with_states=True)
    # (0,0) -1-> (1,0) -2-> (0,1); (0,1) -1-> (1,1), -3-> (0,0); (1,1) -3-> (1,0)
    assert states.tolist() == [[0, 0], [1, 0], [0, 1], [1, 1]]
    assert rows(s) == [(0, 1, 1), (1, 2, 2), (2, 1, 3), (2, 3, 0), (3, 3, 1)]
    assert s.marked.tolist() == [0]
    assert s.alphabet == (1, 2, 3) and s.controllable == (1, 3)


def test_sync_of_disjoint_alphabets_is_the_shuffle():
    c = des.Automaton(2, [(0, 5, 1)], marked=[1])
    s = des.sync(A, c)
    assert (s.n_states, s.n_transitions) == (4, 6)
    # (0,0) -1-> (1,0), -5-> (0,1); (1,0) -2-> (0,0), -5-> (1,1); (0,1) -1-> (1,1); (1,1) -2-> (0,1)
    assert rows(s) == [(0, 1, 1), (0, 5, 2), (1, 2, 0), (1, 5, 3), (2, 1, 3), (3, 2, 2)]
    assert s.marked.tolist() == [2]  # (0, 1): marked in both


def test_meet_is_the_intersection():
    assert des.meet(A, B).n_states == 1 and des.meet(A, B).n_transitions == 0
    c = des.Automaton(3, [(0, 1, 1), (1, 2, 2)], marked=[2])
    m = des.meet(A, c)
    assert rows(m) == [(0, 1, 1), (1, 2, 2)]
    assert m.marked.tolist() == [2]         # (0, 2): marked in both
    assert m.alphabet == (1, 2)
    m2 = des.meet(A, des.Automaton(3, [(0, 1, 1), (1, 2, 2)], marked=[0, 2]))
    assert m2.marked.tolist() == [0, 2]     # (0,0) and (0,2) are marked in both


def test_sync_rejects_conflicting_controllability():
    x = des.Automaton(2, [(0, 1, 1)], controllable=[])
    with pytest.raises(ValueError, match="event 1 is uncontrollable in M1 but controllable in A"):
        des.sync(A, x)


# --------------------------------------------------------------------- trim etc.
def test_trim_removes_unreachable_and_blocking_states():
    a = des.Automaton(4, [(0, 1, 1), (1, 3, 2), (1, 5, 0), (3, 1, 0)], marked=[0])
    assert des.reachable(a).tolist() == [0, 1, 2]
    assert des.coreachable(a).tolist() == [0, 1, 3]
    t = des.trim(a)
    assert rows(t) == [(0, 1, 1), (1, 5, 0)] and t.marked.tolist() == [0]
    assert des.is_trim(t) and not des.is_trim(a) and not des.is_nonblocking(a)
    assert des.trim(des.Automaton(2, [(0, 1, 1)], marked=[])).n_states == 0


def test_selfloop_adds_loops_and_refuses_conflicts():
    s = des.selfloop(A, [7, 8])
    assert rows(s) == [(0, 1, 1), (0, 7, 0), (0, 8, 0), (1, 2, 0), (1, 7, 1), (1, 8, 1)]
    assert s.alphabet == (1, 2, 7, 8) and s.controllable == (1, 7)
    with pytest.raises(ValueError, match="state 0 of A already has event 1 to state 1"):
        des.selfloop(A, [1])


def test_minstate_merges_equivalent_states_only():
    a = des.Automaton(4, [(0, 1, 1), (1, 2, 2), (2, 1, 3), (3, 2, 0)], marked=[0, 2])
    m = des.minstate(a)
    assert rows(m) == [(0, 1, 1), (1, 2, 0)] and m.marked.tolist() == [0]
    # same marking, different enabled events: not merged
    b = des.Automaton(3, [(0, 1, 1), (1, 2, 2), (2, 3, 0)], marked=[])
    assert des.minstate(b).n_states == 3
    # unreachable states are dropped
    c = des.Automaton(3, [(0, 1, 0), (2, 1, 0)], marked=[0])
    assert des.minstate(c).n_states == 1


def test_minstate_of_a_deep_cycle_finds_the_period(monkeypatch):
    # marked every 50 states on a 200-cycle: distinguishing strings up to length 49
    cyc = des.Automaton(200, [(i, 1, (i + 1) % 200) for i in range(200)],
                        marked=list(range(0, 200, 50)))
    m = des.minstate(cyc)
    assert (m.n_states, m.n_transitions, m.marked.tolist()) == (50, 50, [0])
    # Moore stopped early and finished by Hopcroft: the same result
    monkeypatch.setattr(des.minimize, "MOORE_ROUNDS_PER_LOG2", 1)
    assert des.minstate(cyc) == m


def test_isomorph_ignores_numbering():
    a = des.Automaton(3, [(0, 1, 1), (1, 2, 2), (2, 3, 0)], marked=[2])
    b = des.Automaton(3, [(2, 1, 0), (0, 2, 1), (1, 3, 2)], marked=[1], initial=2)
    assert des.isomorph(a, b)
    assert not des.isomorph(a, b.with_(marked=[0]))
    # unreachable parts do not matter
    assert des.isomorph(a, des.Automaton(4, rows(a) + [(3, 1, 3)], marked=[2]))
    assert des.isomorph(des.Automaton(0), des.Automaton(0))


# --------------------------------------------------------------------- supcon
def small_factory():
    m1 = des.Automaton(2, [(0, 11, 1), (1, 12, 0)], marked=[0], name="M1")
    m2 = des.Automaton(2, [(0, 21, 1), (1, 22, 0)], marked=[0], name="M2")
    buf = des.Automaton(2, [(0, 12, 1), (1, 21, 0)], marked=[0], name="BUF")
    plant = des.sync(m1, m2)
    spec = des.selfloop(buf, [11, 22])
    return plant, spec


def test_supcon_small_factory_by_hand():
    plant, spec = small_factory()
    assert (plant.n_states, plant.n_transitions) == (4, 8)
    sup, pstates = des.supcon(plant, spec, with_states=True)
    # states (m1, m2, buffer): 0=(0,0,0) 1=(1,0,0) 2=(0,0,1) 3=(0,1,0) 4=(1,1,0) 5=(0,1,1)
    assert rows(sup) == [(0, 11, 1), (1, 12, 2), (2, 21, 3), (3, 11, 4), (3, 22, 0),
                         (4, 12, 5), (4, 22, 1), (5, 22, 2)]
    assert sup.marked.tolist() == [0]
    plant_pairs = des.sync(*small_factory_machines(), with_states=True)[1]
    assert [tuple(plant_pairs[g]) for g in pstates] == [(0, 0), (1, 0), (0, 0), (0, 1),
                                                        (1, 1), (0, 1)]
    assert des.is_controllable(plant, sup) and des.is_nonblocking(sup)
    assert des.condat(plant, sup) == {0: (21,), 1: (21,), 2: (11,), 3: (), 4: (), 5: (11,)}


def small_factory_machines():
    return (des.Automaton(2, [(0, 11, 1), (1, 12, 0)], marked=[0]),
            des.Automaton(2, [(0, 21, 1), (1, 22, 0)], marked=[0]))


def test_supcon_empty_when_no_supervisor_exists():
    plant = des.Automaton(3, [(0, 1, 1), (1, 2, 2)], marked=[2])
    spec = des.Automaton(2, [(0, 1, 1)], marked=[0, 1], alphabet=[1, 2])
    sup = des.supcon(plant, spec)
    assert sup.n_states == 0 and sup.n_transitions == 0
    assert des.supcon(plant, spec, with_states=True)[1].size == 0


def test_supcon_iterates_blocking_and_uncontrollable_removal():
    # 0 -1-> 1 -2(u)-> 2 -3-> 0 and 1 -5-> 0; the spec forbids 3, so 2 blocks,
    # then 1 is bad (uncontrollable 2 into it), so 1 is disabled at 0.
    plant = des.Automaton(3, [(0, 1, 1), (1, 2, 2), (2, 3, 0), (1, 5, 0)], marked=[0])
    spec = des.Automaton(1, [(0, 1, 0), (0, 2, 0), (0, 5, 0)], marked=[0], alphabet=[1, 2, 3, 5])
    sup = des.supcon(plant, spec)
    assert sup.n_states == 1 and sup.n_transitions == 0 and sup.marked.tolist() == [0]


def test_supcon_disables_plant_events_the_spec_does_not_know():
    plant = des.Automaton(2, [(0, 1, 1), (1, 3, 0), (0, 5, 0)], marked=[0])
    spec = des.Automaton(2, [(0, 1, 1), (1, 3, 0)], marked=[0])
    assert rows(des.supcon(plant, spec)) == [(0, 1, 1), (1, 3, 0)]


def test_supcon_rejects_disagreeing_controllability():
    plant = des.Automaton(2, [(0, 1, 1)], marked=[1])
    spec = des.Automaton(2, [(0, 1, 1)], marked=[1], controllable=[])
    with pytest.raises(ValueError, match="event 1 is controllable in the plant"):
        des.supcon(plant, spec)


def test_is_controllable_reports_the_offending_pair_and_event():
    plant = des.Automaton(3, [(0, 1, 1), (1, 3, 2), (2, 4, 0)], marked=[0])
    sup = des.Automaton(3, [(0, 1, 1), (1, 3, 2)], marked=[0])
    res = des.is_controllable(plant, sup)
    assert not res
    assert (res.sup_state, res.plant_state, res.event, res.trace) == (2, 2, 4, (1, 3))
    assert "uncontrollable event 4" in str(res)
    assert des.is_controllable(plant, plant)


def test_nonconflict():
    a = des.Automaton(3, [(0, 1, 1), (0, 3, 2)], marked=[1])
    b = des.Automaton(2, [(0, 1, 1)], marked=[1], alphabet=[1, 3])
    assert des.nonconflict(a, b)                       # only 1: (1,1) is marked
    c = des.Automaton(2, [(0, 3, 1)], marked=[1], alphabet=[1, 3])
    assert not des.nonconflict(a, c)                   # only 3: (2,1) is a dead end


# --------------------------------------------------------------------- the paper
SIGMA = [0, 1, 2, 3, 4, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23]


def follow(a, followers, strict=False):
    tr = [(0, a, 1)] + [(1, b, 0) for b in followers]
    tr += [(0, e, 0) for e in SIGMA if e != a and not (strict and e in followers)]
    return des.Automaton(2, tr, marked=[0], alphabet=SIGMA, name=f"follow{a}")


def paper_cell():
    m1 = des.Automaton(4, [(0, 1, 1), (1, 3, 2), (1, 0, 3), (2, 5, 0), (2, 0, 3), (3, 17, 0)],
                       marked=[0], name="first_task")
    m2 = des.Automaton(3, [(0, 19, 1), (1, 7, 0), (1, 2, 2), (2, 15, 0)], marked=[0],
                       name="conveyor")
    m3 = des.Automaton(5, [(0, 21, 2), (2, 9, 1), (2, 4, 3), (1, 11, 4), (1, 4, 3), (3, 23, 0),
                           (4, 13, 0)], marked=[0], name="second_task")
    specs = [follow(5, [19], True), follow(19, [7, 2]), follow(7, [21], True),
             follow(21, [9, 4]), follow(9, [11, 4]), follow(11, [13]), follow(0, [17]),
             follow(4, [23]), follow(2, [15])]
    return (m1, m2, m3), specs


PAPER_SUPERVISOR = {0: {1: 1}, 1: {0: 2, 3: 3}, 2: {17: 0}, 3: {0: 2, 5: 4}, 4: {19: 5},
                    5: {2: 6, 7: 7}, 6: {15: 0}, 7: {21: 8}, 8: {4: 9, 9: 10}, 9: {23: 0},
                    10: {4: 9, 11: 11}, 11: {13: 0}}


def test_paper_figures():
    machines, specs = paper_cell()
    plant, comp = des.sync(*machines, with_states=True)
    assert (plant.n_states, plant.n_transitions) == (60, 254)
    spec = des.meet(*specs)
    assert (spec.n_states, spec.n_transitions) == (10, 25)
    sup, pstates = des.supcon(plant, spec, with_states=True)
    assert (sup.n_states, sup.n_transitions) == (12, 17)
    got = {s: {e: sup.next_state(s, e) for e in sup.enabled(s)} for s in range(sup.n_states)}
    assert got == PAPER_SUPERVISOR
    # nominal run 0-1-3-4-5-7-8-10-11
    run, state = [0], 0
    for e in (1, 3, 5, 19, 7, 21, 9, 11):
        state = sup.next_state(state, e)
        run.append(state)
    assert run == [0, 1, 3, 4, 5, 7, 8, 10, 11]
    assert des.is_nonblocking(sup) and des.is_controllable(plant, sup)
    # plant state behind each supervisor state: (M1, M2, M3) of the table
    meaning = [tuple(int(x) for x in comp[g]) for g in pstates]
    assert meaning == [(0, 0, 0), (1, 0, 0), (3, 0, 0), (2, 0, 0), (0, 0, 0), (0, 1, 0),
                       (0, 2, 0), (0, 0, 0), (0, 0, 2), (0, 0, 3), (0, 0, 1), (0, 0, 4)]
    cd = des.condat(plant, sup)
    assert cd[4] == (1, 21) and cd[7] == (1, 19)
    assert des.isomorph(des.minstate(sup), sup)
    assert rows(des.supcon(plant, spec, numbering="tct")) == rows(sup)  # as TCT numbers it


# --------------------------------------------------------------------- references
@pytest.mark.parametrize("n", [3, 4, 5])
def test_transfer_line_agrees_with_libfaudes_and_tct(n, tmp_path, monkeypatch):
    faudes = pytest.importorskip("faudes")
    pitct = pytest.importorskip("pitct")
    plant, spec = transfer_line_problem(n)
    assert plant.n_states == 3 ** n
    sup = des.supcon(plant, spec)
    result = faudes.Generator()
    faudes.SupCon(to_faudes(plant), to_faudes(spec, system=False), result)
    assert (sup.n_states, sup.n_transitions) == (result.Size(), result.TransRelSize())
    # the same language, not only the same sizes (both are trim: L_m fixes L too)
    assert faudes.LanguageEquality(to_faudes(sup), result) and faudes.IsTrim(result)
    assert sup.n_states == 3 * 4 ** (n - 1)
    monkeypatch.chdir(tmp_path)
    pitct.init(str(tmp_path / "tct"), overwrite=True)
    for nm, a in (("PLANT", plant), ("SPEC", spec)):
        pitct.create(nm, a.n_states, [tuple(r) for r in a.transitions.tolist()],
                     a.marked.tolist())
    pitct.supcon("SUP", "PLANT", "SPEC")
    tct = des.Automaton(pitct.statenum("SUP"), [t[:3] for t in pitct.trans("SUP")],
                        pitct.marker("SUP"))
    assert des.isomorph(sup, tct)
    # numbering="tct" reproduces TCT's own numbering, not only its structure
    exact = des.supcon(plant, spec, numbering="tct")
    assert rows(exact) == rows(tct) and exact.marked.tolist() == tct.marked.tolist()


def test_transfer_line_components():
    machines, buffers = transfer_line(3)
    assert len(machines) == 3 and len(buffers) == 2
    assert rows(machines[0]) == [(0, 11, 1), (1, 12, 0), (1, 14, 2), (2, 13, 0)]
    assert machines[0].controllable == (11, 13)
    assert rows(buffers[0]) == [(0, 12, 1), (1, 21, 0)]


# --------------------------------------------------------------------- naive reference
def naive_supcon(G: des.Automaton, E: des.Automaton, numbering="bfs"):
    """Textbook SUPCON with dicts and sets (slow, obviously correct).

    numbering "bfs": BFS of the result; "tct": order in the full product."""
    events = sorted(set(G.alphabet) & set(E.alphabet))
    unc = [e for e in G.alphabet if e not in G.controllable]
    start = (G.initial, E.initial)
    seen, queue, edges = {start}, [start], {}
    product_order = queue[:]
    while queue:
        x = queue.pop(0)
        edges[x] = []
        for ev in events:
            g, e = G.next_state(x[0], ev), E.next_state(x[1], ev)
            if g is not None and e is not None:
                edges[x].append((ev, (g, e)))
                if (g, e) not in seen:
                    seen.add((g, e))
                    queue.append((g, e))
                    product_order.append((g, e))
    good = {x for x in seen
            if not any(G.next_state(x[0], u) is not None
                       and (u not in E.alphabet or E.next_state(x[1], u) is None) for u in unc)}
    while True:
        before = set(good)
        changed = True
        while changed:
            changed = False
            for x in list(good):
                if any(ev in unc and y not in good for ev, y in edges[x]):
                    good.discard(x)
                    changed = True
        co = {x for x in good if G.is_marked(x[0]) and E.is_marked(x[1])}
        changed = True
        while changed:
            changed = False
            for x in good - co:
                if any(y in co for _, y in edges[x]):
                    co.add(x)
                    changed = True
        good &= co
        if good == before:
            break
    if start not in good:
        return des.Automaton(0)
    number, order = {start: 0}, [start]
    for x in order:
        for _, y in edges[x]:
            if y in good and y not in number:
                number[y] = len(order)
                order.append(y)
    if numbering == "tct":
        order = [x for x in product_order if x in number]
        number = {x: i for i, x in enumerate(order)}
    tr = [(number[x], ev, number[y]) for x in order for ev, y in edges[x] if y in good]
    marked = [number[x] for x in order if G.is_marked(x[0]) and E.is_marked(x[1])]
    return des.Automaton(len(order), tr, marked)


def naive_sync(a: des.Automaton, b: des.Automaton):
    events = sorted(set(a.alphabet) | set(b.alphabet))
    start = (a.initial, b.initial)
    number, order, tr = {start: 0}, [start], []
    for x in order:
        for ev in events:
            y = []
            for comp, s in zip((a, b), x):
                y.append(comp.next_state(s, ev) if ev in comp.alphabet else s)
            if None in y:
                continue
            y = tuple(y)
            if y not in number:
                number[y] = len(order)
                order.append(y)
            tr.append((number[x], ev, number[y]))
    marked = [number[x] for x in order if a.is_marked(x[0]) and b.is_marked(x[1])]
    return des.Automaton(len(order), tr, marked)


from hypothesis import given, settings, strategies as st  # noqa: E402


@st.composite
def automata(draw, events=(0, 1, 2, 3, 5), max_states=5):
    n = draw(st.integers(1, max_states))
    alphabet = draw(st.lists(st.sampled_from(events), min_size=1, unique=True))
    tr = []
    for s in range(n):
        for e in alphabet:
            d = draw(st.one_of(st.none(), st.integers(0, n - 1)))
            if d is not None:
                tr.append((s, e, d))
    marked = draw(st.lists(st.integers(0, n - 1), unique=True))
    return des.Automaton(n, tr, marked, alphabet=alphabet)


@settings(max_examples=150, deadline=None)
@given(automata(), automata())
def test_supcon_and_sync_match_a_naive_reference(g, e):
    sup = des.supcon(g, e)
    ref = naive_supcon(g, e)
    assert (sup.n_states, rows(sup), sup.marked.tolist()) == \
        (ref.n_states, rows(ref), ref.marked.tolist())
    if sup.n_states:
        assert des.is_controllable(g, sup) and des.is_nonblocking(sup)
    tct, ref_tct = des.supcon(g, e, numbering="tct"), naive_supcon(g, e, "tct")
    assert (rows(tct), tct.marked.tolist()) == (rows(ref_tct), ref_tct.marked.tolist())
    s = des.sync(g, e)
    r = naive_sync(g, e)
    assert (rows(s), s.marked.tolist()) == (rows(r), r.marked.tolist())


@settings(max_examples=100, deadline=None)
@given(automata(max_states=6))
def test_minstate_preserves_languages_and_is_minimal(a):
    m = des.minstate(a)
    # same languages: the product of a and m in lockstep never disagrees
    pairs, queue = {(a.initial, m.initial)}, [(a.initial, m.initial)]
    while queue:
        x, y = queue.pop()
        assert a.is_marked(x) == m.is_marked(y)
        assert a.enabled(x) == m.enabled(y)
        for ev in a.enabled(x):
            nxt = (a.next_state(x, ev), m.next_state(y, ev))
            if nxt not in pairs:
                pairs.add(nxt)
                queue.append(nxt)
    # minimal: minimising again changes nothing, and no two states are equivalent
    assert des.isomorph(des.minstate(m), m)
    assert len(set(des.minimize.equivalence_classes(m).tolist())) == m.n_states
    # Moore and Hopcroft find the same partition
    mo = des.minimize.equivalence_classes(a, "moore").tolist()
    ho = des.minimize.equivalence_classes(a, "hopcroft").tolist()
    assert len(set(zip(mo, ho))) == len(set(mo)) == len(set(ho))


def test_numbering_matches_tct_exactly(tmp_path, monkeypatch):
    """SYNC and MEET number like TCT by default; TRIM, MINSTATE and SUPCON do with
    numbering="tct" (and are isomorphic to TCT's result by default)."""
    import random
    pitct = pytest.importorskip("pitct")
    monkeypatch.chdir(tmp_path)
    pitct.init(str(tmp_path / "tct"), overwrite=True)

    def put(name, a):
        pitct.create(name, a.n_states, [tuple(r) for r in a.transitions.tolist()],
                     a.marked.tolist())

    def get(name):
        return des.Automaton(pitct.statenum(name), [t[:3] for t in pitct.trans(name)],
                             pitct.marker(name))

    def same(x, y):
        return (x.n_states, x.transition_list(), x.marked.tolist()) == \
            (y.n_states, y.transition_list(), y.marked.tolist())

    rng = random.Random(7)
    for _ in range(40):
        # alphabets = events on transitions, as TCT has no other notion of alphabet
        a, b = (des.Automaton(n, [(s, e, rng.randrange(n)) for s in range(n) for e in evs
                                  if rng.random() < 0.5],
                              [s for s in range(n) if rng.random() < 0.4])
                for n, evs in ((rng.randint(1, 6), [0, 1, 2, 3]),
                               (rng.randint(1, 5), rng.sample([0, 1, 2, 3, 5], 3))))
        put("A", a)
        put("B", b)
        pitct.sync("S", "A", "B")
        assert same(get("S"), des.sync(a, b))
        pitct.meet("M", "A", "B")
        assert same(get("M"), des.meet(a, b))
        pitct.trim("T", "A")
        assert same(get("T"), des.trim(a, numbering="tct"))
        assert des.isomorph(get("T"), des.trim(a))
        pitct.minstate("N", "A")
        assert same(get("N"), des.minstate(a, numbering="tct"))
        pitct.supcon("C", "A", "B")
        assert same(get("C"), des.supcon(a, b, numbering="tct"))
        assert des.isomorph(get("C"), des.supcon(a, b))
        assert pitct.nonconflict("A", "B") == des.nonconflict(a, b)

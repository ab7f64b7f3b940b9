"""Explanations: why an event is disabled, why a supervisor is empty, where a spec blocks."""

from __future__ import annotations

import pytest
from hypothesis import given, settings, strategies as st

import des
from des.explain import Explainer, blocking_string
from des.model import load_cell


def aut(n, rows, marked=(0,), alphabet=None, names=None):
    return des.Automaton(n, rows, marked=list(marked), alphabet=alphabet, event_names=names)


# plant: from 0, start 1 (controllable) then an uncontrollable 2; or the safe route 5, 7
PLANT = aut(4, [(0, 1, 1), (1, 2, 2), (2, 3, 0), (0, 5, 3), (3, 7, 0)],
            names={1: "start", 2: "jam", 3: "clear", 5: "safe", 7: "back"})


def test_violation_one_uncontrollable_step():
    spec = aut(1, [(0, e, 0) for e in (1, 3, 5, 7)], alphabet=[1, 2, 3, 5, 7])  # never 2
    sup = des.supcon(PLANT, spec)
    assert sup.n_states == 2
    ex = Explainer(PLANT, spec, specs={"nojam": spec}, supervisor=sup)
    assert ex.control_data() == {0: [1]} == {x: list(v) for x, v in des.condat(PLANT, sup).items() if v}
    why = ex.why(0, 1)
    assert why.kind == "violation"
    assert [s.code for s in why.string] == [2] and why.string[-1].name == "jam"
    assert why.specs == ("nojam",)
    assert why.codes == [1, 2]
    text = str(why)
    assert "1 (start) is disabled" in text and "uncontrollable event 2 (jam)" in text
    assert "nojam forbids" in text


def test_violation_after_an_uncontrollable_string():
    plant = aut(4, [(0, 1, 1), (1, 2, 2), (2, 4, 3), (3, 3, 0), (0, 5, 0)])
    spec = aut(1, [(0, e, 0) for e in (1, 2, 3, 5)], alphabet=[1, 2, 3, 4, 5])  # never 4
    sup = des.supcon(plant, spec)
    why = Explainer(plant, spec, supervisor=sup).why(0, 1)
    assert why.kind == "violation" and why.codes == [1, 2, 4]
    assert why.brief() == "then uncontrollable 2, uncontrollable 4 could follow, which the specification forbids"


def test_spec_forbids_directly_and_names_the_component():
    spec_a = aut(2, [(0, 5, 1), (1, 7, 0), (0, 1, 0), (0, 2, 0), (0, 3, 0),
                     (1, 1, 1), (1, 2, 1), (1, 3, 1)])
    spec_b = aut(1, [(0, e, 0) for e in (1, 2, 3, 5, 7)])
    spec = des.meet(spec_a, spec_b)
    plant = aut(2, [(0, 5, 1), (1, 7, 0), (0, 1, 0), (1, 1, 1)])
    sup = des.supcon(plant, spec)
    ex = Explainer(plant, spec, specs={"a": spec_a, "b": spec_b}, supervisor=sup)
    assert ex.control_data() == {}  # a and b allow all the plant does: nothing is disabled
    # a spec that forbids 1 after 5
    spec_c = aut(2, [(0, 5, 1), (1, 7, 0), (0, 1, 0)])
    sup = des.supcon(plant, spec_c)
    ex = Explainer(plant, spec_c, specs={"c": spec_c}, supervisor=sup)
    assert ex.control_data() == {1: [1]}
    why = ex.why(1, 1)
    assert why.kind == "spec" and why.specs == ("c",)
    assert [s.code for s in why.prefix] == [5]
    assert "c forbids it after this string" in str(why)


def test_blocking_absolute_and_relative():
    # 1 then uncontrollable 2 into a dead end: nothing can complete the task there
    plant = aut(3, [(0, 1, 1), (1, 2, 2), (1, 3, 0), (0, 5, 0)])
    spec = aut(1, [(0, e, 0) for e in (1, 2, 3, 5)])
    sup = des.supcon(plant, spec)
    why = Explainer(plant, spec, supervisor=sup).why(0, 1)
    assert why.kind == "blocking" and why.codes == [1, 2] and why.absolute
    assert "no marked state can be reached at all" in str(why)
    # 1 leads to a state whose only way home passes state 2, where the uncontrollable 4
    # (forbidden) can happen: blocking relative to the excluded state 2
    plant = aut(3, [(0, 1, 1), (1, 3, 2), (2, 5, 0), (2, 4, 0), (0, 7, 0)])
    spec = aut(1, [(0, e, 0) for e in (1, 3, 5, 7)], alphabet=[1, 3, 4, 5, 7])
    sup = des.supcon(plant, spec)
    why = Explainer(plant, spec, supervisor=sup).why(0, 1)
    assert why.kind == "blocking" and why.codes == [1] and not why.absolute
    assert "passes a forbidden step" in str(why)


def test_empty_supervisor_counterexample():
    plant = aut(3, [(0, 2, 1), (1, 4, 2), (2, 1, 0)],
                names={2: "arrive", 4: "overflow"})
    spec = aut(2, [(0, 2, 1), (1, 1, 0)], alphabet=[1, 2, 4])  # 4 never allowed
    assert des.supcon(plant, spec).n_states == 0
    ex = Explainer(plant, spec, specs={"noover": spec})
    cex = ex.empty()
    assert cex.kind == "violation" and [s.code for s in cex.string] == [2, 4]
    assert cex.specs == ("noover",)
    assert "The supervisor is empty" in str(cex) and "4 (overflow)" in str(cex)
    # nonempty -> None
    assert Explainer(PLANT, aut(1, [(0, e, 0) for e in (1, 2, 3, 5, 7)])).empty() is None


def test_blocking_strings():
    a = aut(3, [(0, 1, 1), (1, 3, 2), (1, 5, 0)], names={3: "wedge"})
    path = blocking_string(a)
    assert [s.code for s in path] == [1, 3] and path[1].name == "wedge"
    assert blocking_string(aut(2, [(0, 1, 1), (1, 3, 0)])) is None
    # G x E blocks where the spec lets the plant run into a dead end
    plant = aut(3, [(0, 1, 1), (1, 3, 2), (1, 5, 0)])
    spec = aut(1, [(0, e, 0) for e in (1, 3, 5)])
    assert [s.code for s in Explainer(plant, spec).blocking()] == [1, 3]


def test_paper_every_disabled_event_is_forbidden_by_a_named_spec():
    cell = load_cell("paper")
    ex = Explainer(cell.plant(), cell.spec(), specs=cell.specs, supervisor=cell.supervisor())
    data = ex.control_data()
    assert data == {x: list(v) for x, v in des.condat(cell.plant(), cell.supervisor()).items() if v}
    for x, evs in data.items():
        for e in evs:
            why = ex.why(x, e)
            assert why.kind == "spec" and why.specs
    # state 4 (docked): 1 and 21 wait for the box; spec1 wants 19 right after 5
    assert ex.why(4, 1).specs == ("spec1",)
    assert [s.code for s in ex.why(4, 1).prefix] == [1, 3, 5]
    with pytest.raises(ValueError):
        ex.why(4, 19)  # enabled, nothing to explain
    with pytest.raises(ValueError):
        ex.why(0, 3)  # the plant cannot do it


# -------------------------------------------------- property: witnesses are real
@st.composite
def automata(draw, events, max_states=5, density=2):
    n = draw(st.integers(1, max_states))
    rows = [(s, e, draw(st.integers(0, n - 1))) for s in range(n) for e in events
            if draw(st.integers(0, density)) == 0]
    marked = draw(st.lists(st.integers(0, n - 1), max_size=n, unique=True))
    return des.Automaton(n, rows, marked=marked, alphabet=events)


def run(a, string):
    q = a.initial
    for e in string:
        q = a.next_state(q, e)
        if q is None:
            return None
    return q


@settings(max_examples=150, deadline=None)
@given(automata((0, 1, 2, 3, 5)), automata((0, 1, 2, 3, 5), density=1))
def test_explanations_are_valid_witnesses(plant, spec):
    sup = des.supcon(plant, spec)
    ex = Explainer(plant, spec, supervisor=sup if sup.n_states else None)
    assert bool(ex.good) == bool(sup.n_states)
    if not sup.n_states:
        cex = ex.empty()
        string = [s.code for s in cex.string]
        assert all(e % 2 == 0 for e in string)  # uncontrollable only: unpreventable
        if cex.kind == "violation":
            assert run(plant, string) is not None and run(spec, string) is None
        return
    assert ex.control_data() == {x: list(v) for x, v in des.condat(plant, sup).items() if v}
    for x, evs in ex.control_data().items():
        for e in evs:
            why = ex.why(x, e)
            assert why.kind in ("spec", "violation", "blocking")
            prefix = [s.code for s in why.prefix]
            assert run(sup, prefix) == x
            after = [s.code for s in why.string]
            assert all(u % 2 == 0 for u in after)
            full = prefix + [e] + after
            assert run(plant, full) is not None  # the plant can really do all of it
            if why.kind == "spec":
                assert run(spec, prefix + [e]) is None and not after
            elif why.kind == "violation":
                assert run(spec, full[:-1]) is not None and run(spec, full) is None
            else:
                # blocking: where it ends no supervisor can complete the task any more
                g, q = run(plant, full), run(spec, full)
                assert q is not None
                rest = des.supcon(plant.with_(initial=g), spec.with_(initial=q))
                assert rest.n_states == 0
                reach = des.trim(des.meet(plant.with_(initial=g), spec.with_(initial=q)))
                assert why.absolute == (reach.n_states == 0)

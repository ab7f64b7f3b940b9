"""MINSTATE (des.minimize) against a reference: the dense Moore refinement it replaced.

The reference (`reference_minstate`, the implementation before the incremental
rewrite, kept here verbatim in substance) is slow but simple: full Moore rounds over
the dense successor table, each a lexsort of every state's (class, successor
classes) row. The results must be EQUAL (same numbering, transitions, marking), for
both numberings, on random automata of a few hundred states, on "unfolded"
automata (every state copied several times: many merges) and on transfer-line
supervisors; and isomorphic to libFAUDES's StateMin where it is installed. The
hash-based grouping is also run with a degenerate hash, so that its exact checks and
fallbacks have to do the work.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import des
from des import minimize
from des._engine import sorted_unique
from des.examples import transfer_line_problem
from des.reach import reachable, subautomaton


# ------------------------------------------------------------------ reference
def reference_classes(a: des.Automaton) -> np.ndarray:
    """Language-equivalence classes by full Moore rounds on the dense table."""
    n, tab = a.n_states, a.table
    cls = a.marked_mask.astype(np.int64)
    n_cls = int(sorted_unique(cls).size)
    while True:
        sig = np.empty((n, tab.shape[1] + 1), dtype=np.int64)
        sig[:, 0] = cls
        sig[:, 1:] = np.where(tab >= 0, cls[np.maximum(tab, 0)], -1)
        order = np.lexsort(sig.T[::-1])
        ordered = sig[order]
        step = np.any(ordered[1:] != ordered[:-1], axis=1)
        key = np.empty(n, dtype=np.int64)
        key[order] = np.concatenate(([0], np.cumsum(step)))
        new_n = int(key[order[-1]]) + 1
        cls = key
        if new_n == n_cls:
            return cls
        n_cls = new_n


def reference_minstate(a: des.Automaton, numbering: str = "bfs") -> des.Automaton:
    if a.n_states == 0:
        return subautomaton(a, np.zeros(0, dtype=bool))
    r = subautomaton(a, reachable(a), numbering="tct")
    cls = reference_classes(r)
    _, first, cls = np.unique(cls, return_index=True, return_inverse=True)
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    cls = rank[cls.ravel()]
    n_cls = first.size
    rep = np.full(n_cls, r.n_states, dtype=np.int64)
    np.minimum.at(rep, cls, np.arange(r.n_states))
    is_rep = np.zeros(r.n_states, dtype=bool)
    is_rep[rep] = True
    rows = r.transitions[is_rep[r.transitions[:, 0]]]
    trans = np.stack((cls[rows[:, 0]], rows[:, 1], cls[rows[:, 2]]), axis=1)
    q = des.Automaton(n_cls, trans, sorted_unique(cls[r.marked]), int(cls[r.initial]),
                      alphabet=r.alphabet, controllable=r.controllable, name=a.name)
    return q if numbering == "tct" else subautomaton(q, np.ones(n_cls, dtype=bool))


def assert_same_as_reference(a: des.Automaton) -> None:
    for numbering in ("bfs", "tct"):
        ours, ref = des.minstate(a, numbering=numbering), reference_minstate(a, numbering)
        assert ours == ref, (numbering, ours, ref)
        assert ours.name == a.name and ours.event_names == a.event_names
    # the partition itself, numbered by smallest member, for every method
    ref = reference_classes(a)
    for method in ("auto", "moore", "hopcroft"):
        cls = minimize.equivalence_classes(a, method)
        assert len(set(zip(cls.tolist(), ref.tolist()))) == len(set(cls.tolist())) \
            == len(set(ref.tolist())), method
        _, first = np.unique(cls, return_index=True)
        assert np.all(np.diff(first) > 0) and cls[0] == 0, "not numbered by smallest member"


def assert_moore_alone_is_exact(a: des.Automaton) -> None:
    """The incremental rounds converge to the partition by themselves (the final
    check and Hopcroft are only a safety net for hash collisions)."""
    if a.n_states == 0:
        return
    cls, done = minimize._moore(a, None)
    cls = minimize._canonical(cls)
    assert done and minimize._is_stable(a, cls)
    assert np.array_equal(cls, minimize.equivalence_classes(a, "hopcroft"))


# --------------------------------------------------------------------- inputs
def random_automaton(seed: int, n: int, n_events: int, density: float,
                     p_marked: float) -> des.Automaton:
    rng = np.random.default_rng(seed)
    events = np.sort(rng.choice(40, size=n_events, replace=False))
    defined = rng.random((n, n_events)) < density
    src, col = np.nonzero(defined)
    # targets: mostly near the source (long paths), some anywhere
    near = (src + rng.integers(-3, 4, src.size)) % n
    dst = np.where(rng.random(src.size) < 0.7, near, rng.integers(0, n, src.size))
    marked = np.flatnonzero(rng.random(n) < p_marked)
    return des.Automaton(n, np.stack((src, events[col], dst), axis=1), marked,
                         initial=int(rng.integers(0, n)), alphabet=events.tolist())


def unfolded(a: des.Automaton, copies: int, seed: int) -> des.Automaton:
    """Every state of `a` copied `copies` times, each edge to a random copy of its
    target, copies shuffled: the same languages, many equivalent states."""
    rng = np.random.default_rng(seed)
    n, k = a.n_states, copies
    perm = rng.permutation(n * k)                 # new id of copy c of state s: perm[s*k+c]
    tr = a.transitions
    src = np.repeat(np.arange(n * k), np.diff(a.indptr)[np.arange(n * k) // k])
    rows = tr[np.concatenate([np.arange(a.indptr[s // k], a.indptr[s // k + 1])
                              for s in range(n * k)]).astype(np.int64)] \
        if tr.size else np.zeros((0, 3), dtype=np.int64)
    dst_copy = rows[:, 2] * k + rng.integers(0, k, rows.shape[0])
    trans = np.stack((perm[src], rows[:, 1], perm[dst_copy]), axis=1)
    marked = perm[(a.marked[:, None] * k + np.arange(k)).ravel()]
    return des.Automaton(n * k, trans, marked, initial=int(perm[a.initial * k]),
                         alphabet=a.alphabet, controllable=a.controllable, name=a.name)


params = st.tuples(st.integers(0, 2**31), st.integers(1, 300), st.integers(1, 6),
                   st.sampled_from([0.2, 0.5, 0.9, 1.0]), st.sampled_from([0.0, 0.05, 0.3, 0.8]))


# ---------------------------------------------------------------------- tests
@settings(max_examples=150, deadline=None)
@given(params)
def test_minstate_equals_the_reference_on_random_automata(p):
    a = random_automaton(*p)
    assert_same_as_reference(a)
    assert_moore_alone_is_exact(a)


@settings(max_examples=60, deadline=None)
@given(params, st.integers(2, 5))
def test_minstate_merges_unfolded_copies(p, copies):
    seed, n = p[0], max(1, p[1] // 5)
    a = random_automaton(seed, n, *p[2:])
    u = unfolded(a, copies, seed)
    assert_same_as_reference(u)
    assert_moore_alone_is_exact(u)
    assert des.isomorph(des.minstate(u), des.minstate(a))


def test_minstate_of_transfer_line_supervisors():
    for n in (3, 5):
        sup = des.supcon(*transfer_line_problem(n))
        assert_same_as_reference(sup)
        assert_moore_alone_is_exact(sup)
        assert des.minstate(sup) == sup.with_(name=sup.name)      # minimal, BFS-numbered
        u = unfolded(sup, 3, n)
        m = des.minstate(u)
        assert des.isomorph(m, sup) and m.n_states == sup.n_states


def test_degenerate_hash_still_gives_the_exact_result(monkeypatch):
    """All hash weights 1: a state's hash is its out-degree, so the rounds merge
    inequivalent states; the final stability check must catch it and Hopcroft
    finish from there."""
    calls = []
    real_hopcroft = minimize._hopcroft

    def spy(tab, cls):
        calls.append(len(set(cls.tolist())))
        return real_hopcroft(tab, cls)

    monkeypatch.setattr(minimize, "_random_odd",
                        lambda rng, size: np.ones(size, dtype=np.uint64))
    monkeypatch.setattr(minimize, "_hopcroft", spy)
    for seed in range(20):
        a = random_automaton(seed, 80, 3, 0.6, 0.3)
        assert_same_as_reference(a)
    assert calls, "the degenerate hash never made the stability check fail"


def test_group_separates_classes_whose_keys_collide():
    # class weights chosen so that both items get the same key
    order, starts = minimize._group(np.array([0, 1, 1]), np.zeros(3, dtype=np.uint64),
                                    np.full(2, 5, dtype=np.uint64))
    assert starts.tolist() == [True, True, False] and sorted(order.tolist()) == [0, 1, 2]
    assert order[0] == 0


def test_minstate_of_deep_automata_with_and_without_hopcroft(monkeypatch):
    # a 3000-chain needs 3000 Moore rounds: "auto" switches to Hopcroft
    n = 3000
    chain = des.Automaton(n, [(i, 2, i + 1) for i in range(n - 1)], marked=[n - 1])
    assert des.minstate(chain) == chain
    assert len(set(minimize.equivalence_classes(chain, "moore").tolist())) == n
    monkeypatch.setattr(minimize, "MOORE_ROUNDS_PER_LOG2", 10**6)
    assert des.minstate(chain) == chain


def test_faudes_statemin_agrees_on_larger_automata():
    faudes = pytest.importorskip("faudes")
    from des.oracles import to_faudes
    rng = np.random.default_rng(7)
    for seed in range(12):
        base = random_automaton(seed, int(rng.integers(5, 40)), 3, 0.8, 0.3)
        a = unfolded(subautomaton(base, reachable(base)), 4, seed)
        ours = des.minstate(a)
        out = faudes.Generator()
        faudes.StateMin(to_faudes(a), out)
        assert ours.n_states == int(out.Size())
        assert ours.n_transitions == int(out.TransRelSize())
        # minimal automata are unique up to numbering: the same automaton, not only its sizes
        lists = out.ToLists()
        states, delta, init, marked = lists[0], lists[-3], lists[-2], lists[-1]
        num = {q: i for i, q in enumerate([init[0]] + [q for q in states if q != init[0]])}
        theirs = des.Automaton(len(num), [(num[s], int(e[1:]), num[d]) for s, e, d in delta],
                               marked=[num[q] for q in marked])
        bare = des.Automaton(ours.n_states, ours.transitions, ours.marked, ours.initial)
        assert des.isomorph(bare, theirs)


def test_edge_cases_and_large_event_codes():
    # no transitions at all; one state; events above the lookup-table range
    for a in (des.Automaton(5, [], marked=[1, 3]), des.Automaton(1, [], marked=[]),
              des.Automaton(1, [(0, 7, 0)], marked=[0])):
        assert_same_as_reference(a)
    assert des.minstate(des.Automaton.empty(alphabet=(1, 2))) == \
        reference_minstate(des.Automaton.empty(alphabet=(1, 2)))
    base = random_automaton(3, 120, 4, 0.7, 0.3)
    big = des.Automaton(base.n_states, [(s, e * 100_003 + 70_000, d)
                                        for s, e, d in base.transition_list()],
                        base.marked, base.initial)
    assert_same_as_reference(big)
    assert des.minstate(big).n_states == des.minstate(base).n_states

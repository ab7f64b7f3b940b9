"""The deterministic finite automaton every `des` operation works on.

Conventions (TCT's): events are non-negative integers, odd codes controllable and
even codes uncontrollable unless `controllable` says otherwise; one initial state;
a set of marked states. ``n_states == 0`` is the EMPTY automaton (TCT's result for
an empty supervisor); its `initial` is 0 by convention and means nothing.

Storage is array based so that the synthesis algorithms can work on whole
vectors: `transitions` is an ``(m, 3)`` int64 array of ``(src, event, dst)`` rows
sorted by ``(src, event)``; `marked` a sorted int64 array. `alphabet` and
`controllable` are sorted tuples of ints (``e in a.controllable`` works; the
order is deterministic for printing). Automata are treated as immutable.
"""
from __future__ import annotations

from functools import cached_property
from typing import Iterable, Mapping, Sequence

import numpy as np

from des._engine import sorted_unique

__all__ = ["Automaton"]


def _as_transition_array(transitions) -> np.ndarray:
    if transitions is None:
        return np.zeros((0, 3), dtype=np.int64)
    if isinstance(transitions, np.ndarray):
        arr = transitions
    else:
        rows = list(transitions)
        if not rows:
            return np.zeros((0, 3), dtype=np.int64)
        for row in rows:
            if len(row) != 3:
                raise ValueError(f"transition {row!r} is not a (src, event, dst) triple")
        arr = np.asarray(rows)
    if arr.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"transitions must be (src, event, dst) rows, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        as_int = arr.astype(np.int64)
        if not np.array_equal(as_int, arr):
            raise ValueError("transitions must contain integers only")
        arr = as_int
    return arr.astype(np.int64, copy=False)


class Automaton:
    """A deterministic automaton ``(Q, Sigma, delta, q0, Qm)`` with TCT's conventions.

    Parameters mirror the public API of issue 3::

        Automaton(n_states, transitions=[(src, event, dst), ...], marked=[...],
                  initial=0, alphabet=None, controllable=None, name="M1",
                  event_names=None, state_names=None)

    `alphabet` defaults to the events that occur on transitions; `controllable`
    defaults to the odd events of the alphabet. Bad input raises `ValueError`
    saying which state/event is wrong.
    """

    def __init__(self, n_states: int, transitions=None, marked: Iterable[int] = (),
                 initial: int = 0, alphabet: Iterable[int] | None = None,
                 controllable: Iterable[int] | None = None, name: str = "M1",
                 event_names: Mapping[int, str] | None = None,
                 state_names: Sequence[str] | None = None, *, _trusted: bool = False):
        n_states = int(n_states)
        if n_states < 0:
            raise ValueError(f"{name}: n_states must be >= 0, got {n_states}")
        arr = _as_transition_array(transitions)
        if not _trusted:
            arr = self._validated(name, n_states, arr)
        marked_in = np.asarray(list(marked) if not isinstance(marked, np.ndarray) else marked)
        if marked_in.dtype == bool:
            if marked_in.shape != (n_states,):
                raise ValueError(f"{name}: a boolean `marked` mask needs {n_states} entries, "
                                 f"got shape {marked_in.shape}")
            marked_in = np.flatnonzero(marked_in)
        marked_arr = sorted_unique(marked_in.astype(np.int64))
        if marked_arr.size and (marked_arr[0] < 0 or marked_arr[-1] >= n_states):
            bad = int(marked_arr[0] if marked_arr[0] < 0 else marked_arr[-1])
            raise ValueError(f"{name}: marked state {bad} out of range 0..{n_states - 1}")
        initial = int(initial) if initial is not None else 0
        if n_states == 0:
            if initial != 0:
                raise ValueError(f"{name}: the empty automaton (0 states) has no initial "
                                 f"state {initial}")
        elif not 0 <= initial < n_states:
            raise ValueError(f"{name}: initial state {initial} out of range 0..{n_states - 1}")

        if _trusted and alphabet is not None:
            used = np.zeros(0, dtype=np.int64)  # caller guarantees events ⊆ alphabet
        elif len(arr):
            used = sorted_unique(arr[:, 1])
        else:
            used = np.zeros(0, dtype=np.int64)
        if alphabet is None:
            alpha = tuple(int(e) for e in used)
        else:
            alpha = tuple(sorted({int(e) for e in alphabet}))
            if alpha and alpha[0] < 0:
                raise ValueError(f"{name}: event codes must be >= 0, got {alpha[0]}")
            missing = sorted(set(int(e) for e in used) - set(alpha))
            if missing:
                raise ValueError(f"{name}: events {missing} occur on transitions but are "
                                 f"not in the given alphabet")
        if controllable is None:
            ctrl = tuple(e for e in alpha if e % 2 == 1)
        else:
            ctrl = tuple(sorted({int(e) for e in controllable}))
            outside = sorted(set(ctrl) - set(alpha))
            if outside:
                raise ValueError(f"{name}: controllable events {outside} are not in the "
                                 f"alphabet {list(alpha)}")
        if state_names is not None:
            state_names = [str(s) for s in state_names]
            if len(state_names) != n_states:
                raise ValueError(f"{name}: {len(state_names)} state names for "
                                 f"{n_states} states")
        arr.flags.writeable = False
        marked_arr.flags.writeable = False
        self.n_states = n_states
        self.transitions = arr
        self.marked = marked_arr
        self.initial = initial
        self.alphabet = alpha
        self.controllable = ctrl
        self.name = str(name)
        self.event_names = {int(k): str(v) for k, v in (event_names or {}).items()}
        self.state_names = state_names

    @staticmethod
    def _validated(name: str, n_states: int, arr: np.ndarray) -> np.ndarray:
        if len(arr) == 0:
            return arr
        src, ev, dst = arr[:, 0], arr[:, 1], arr[:, 2]
        for what, col in (("source", src), ("target", dst)):
            bad = np.flatnonzero((col < 0) | (col >= n_states))
            if bad.size:
                s, e, d = (int(x) for x in arr[bad[0]])
                raise ValueError(f"{name}: transition ({s}, {e}, {d}) has {what} state "
                                 f"{int(col[bad[0]])} out of range 0..{n_states - 1}")
        if ev.min() < 0:
            i = int(np.argmin(ev))
            raise ValueError(f"{name}: transition {tuple(int(x) for x in arr[i])} has a "
                             f"negative event code")
        order = np.lexsort((dst, ev, src))
        arr = arr[order]
        src, ev, dst = arr[:, 0], arr[:, 1], arr[:, 2]
        same_key = (src[1:] == src[:-1]) & (ev[1:] == ev[:-1])
        if same_key.any():
            differ = np.flatnonzero(same_key & (dst[1:] != dst[:-1]))
            if differ.size:
                i = int(differ[0])
                raise ValueError(
                    f"{name}: nondeterministic: state {int(src[i])} has event {int(ev[i])} "
                    f"to both {int(dst[i])} and {int(dst[i + 1])}")
            keep = np.concatenate(([True], ~same_key))
            arr = arr[keep]
        return np.ascontiguousarray(arr)

    # ------------------------------------------------------------------ sizes
    @property
    def n_transitions(self) -> int:
        return int(len(self.transitions))

    @property
    def is_empty(self) -> bool:
        return self.n_states == 0

    @property
    def uncontrollable(self) -> tuple[int, ...]:
        ctrl = set(self.controllable)
        return tuple(e for e in self.alphabet if e not in ctrl)

    # ------------------------------------------------------- array views
    @cached_property
    def indptr(self) -> np.ndarray:
        """CSR row pointer: the transitions of state s are rows indptr[s]:indptr[s+1]."""
        counts = np.bincount(self.transitions[:, 0], minlength=self.n_states) \
            if self.n_transitions else np.zeros(self.n_states, dtype=np.int64)
        ptr = np.zeros(self.n_states + 1, dtype=np.int64)
        np.cumsum(counts, out=ptr[1:])
        ptr.flags.writeable = False
        return ptr

    @cached_property
    def event_index(self) -> dict[int, int]:
        """Column of each alphabet event in `table`."""
        return {e: i for i, e in enumerate(self.alphabet)}

    @cached_property
    def table(self) -> np.ndarray:
        """Dense successor table, shape (n_states, len(alphabet)), -1 where undefined.

        Column j belongs to event ``alphabet[j]``. int32 (int64 beyond 2**31 states).
        """
        dtype = np.int32 if self.n_states < 1 << 31 else np.int64
        tab = np.full((self.n_states, len(self.alphabet)), -1, dtype=dtype)
        if self.n_transitions:
            cols = np.searchsorted(np.asarray(self.alphabet, dtype=np.int64),
                                   self.transitions[:, 1])
            tab[self.transitions[:, 0], cols] = self.transitions[:, 2]
        tab.flags.writeable = False
        return tab

    def successors(self, event: int) -> np.ndarray:
        """Successor of every state under `event` (length n_states, -1 where undefined)."""
        j = self.event_index.get(int(event))
        if j is None:
            return np.full(self.n_states, -1, dtype=self.table.dtype)
        return self.table[:, j]

    @cached_property
    def marked_mask(self) -> np.ndarray:
        mask = np.zeros(self.n_states, dtype=bool)
        mask[self.marked] = True
        mask.flags.writeable = False
        return mask

    # ------------------------------------------------------ per-state queries
    def next_state(self, state: int, event: int) -> int | None:
        """delta(state, event), or None when undefined."""
        self._check_state(state)
        lo, hi = self.indptr[state], self.indptr[state + 1]
        evs = self.transitions[lo:hi, 1]
        k = int(np.searchsorted(evs, event))
        if k < len(evs) and evs[k] == event:
            return int(self.transitions[lo + k, 2])
        return None

    def enabled(self, state: int) -> list[int]:
        """Events defined at `state`, increasing."""
        self._check_state(state)
        lo, hi = self.indptr[state], self.indptr[state + 1]
        return [int(e) for e in self.transitions[lo:hi, 1]]

    def is_marked(self, state: int) -> bool:
        self._check_state(state)
        return bool(self.marked_mask[state])

    def is_controllable_event(self, event: int) -> bool:
        return int(event) in set(self.controllable)

    def event_label(self, event: int) -> str:
        """Name of an event if known, else its code."""
        return self.event_names.get(int(event), str(int(event)))

    def _check_state(self, state: int) -> None:
        if not 0 <= state < self.n_states:
            raise ValueError(f"{self.name}: state {state} out of range 0..{self.n_states - 1}")

    # ---------------------------------------------------------------- misc
    def transition_list(self) -> list[tuple[int, int, int]]:
        return [tuple(int(x) for x in row) for row in self.transitions]

    def renamed(self, name: str) -> "Automaton":
        return self.with_(name=name)

    def with_(self, **changes) -> "Automaton":
        """A copy with some constructor arguments replaced."""
        args = dict(n_states=self.n_states, transitions=self.transitions, marked=self.marked,
                    initial=self.initial, alphabet=self.alphabet,
                    controllable=self.controllable, name=self.name,
                    event_names=self.event_names, state_names=self.state_names)
        args.update(changes)
        trusted = set(changes) <= {"name", "event_names", "state_names", "marked",
                                   "controllable"}
        return Automaton(**args, _trusted=trusted)

    def __repr__(self) -> str:
        return (f"Automaton({self.name!r}: {self.n_states} states, {self.n_transitions} "
                f"transitions, {len(self.marked)} marked, {len(self.alphabet)} events)")

    def __eq__(self, other) -> bool:
        """Structural equality: same numbering, transitions, marking, initial, events."""
        if not isinstance(other, Automaton):
            return NotImplemented
        return (self.n_states == other.n_states and self.initial == other.initial
                and self.alphabet == other.alphabet
                and self.controllable == other.controllable
                and np.array_equal(self.marked, other.marked)
                and np.array_equal(self.transitions, other.transitions))

    __hash__ = None  # mutable-looking arrays; compare with ==, not as dict keys

    @classmethod
    def empty(cls, alphabet=(), controllable=None, name="EMPTY", event_names=None):
        """TCT's empty DES (0 states), e.g. the result of an unsolvable SUPCON."""
        return cls(0, [], [], 0, alphabet=alphabet, controllable=controllable, name=name,
                   event_names=event_names)

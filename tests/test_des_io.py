"""Readers and writers of automata: JSON, TCT's .ADS, libtct's .DES (with TCT itself), DOT."""

from __future__ import annotations

import json
import re

import pytest
from hypothesis import given, settings, strategies as st

import des
from des.io_ads import format_ads, parse_ads, read_ads, write_ads
from des.io_dot import dot_available, render, to_dot
from des.io_errors import ReadError
from des.io_json import dumps, loads, read_json, to_dict, write_json
from des.io_libtct import read_libtct, write_libtct


@st.composite
def automata(draw, max_states=6, events=(0, 1, 2, 3, 4, 5, 8, 11), names=True):
    n = draw(st.integers(1, max_states))
    rows = []
    for s in range(n):
        for e in events:
            if draw(st.integers(0, 3)) == 0:
                rows.append((s, e, draw(st.integers(0, n - 1))))
    marked = draw(st.lists(st.integers(0, n - 1), max_size=n, unique=True))
    initial = draw(st.integers(0, n - 1))
    used = sorted({e for _, e, _ in rows})
    extra = draw(st.lists(st.sampled_from([6, 7, 40]), unique=True, max_size=2))
    alphabet = sorted(set(used) | set(extra))
    # controllability that is not always the parity rule
    ctrl = [e for e in alphabet if (e % 2 == 1) != (draw(st.integers(0, 4)) == 0)]
    ev_names = {e: f"ev {e} \"q\"" for e in alphabet if draw(st.booleans())} if names else {}
    st_names = [f"s{i} é" for i in range(n)] if names and draw(st.booleans()) else None
    return des.Automaton(n, rows, marked=marked, initial=initial, alphabet=alphabet,
                         controllable=ctrl, name=draw(st.sampled_from(["A", "SUP", "G1"])),
                         event_names=ev_names, state_names=st_names)


def same_everything(a, b):
    assert a == b  # numbering, transitions, marking, initial, alphabet, controllable
    assert a.name == b.name
    assert a.event_names == b.event_names
    assert a.state_names == b.state_names


# ------------------------------------------------------------------------ JSON
@settings(max_examples=60, deadline=None)
@given(automata())
def test_json_round_trip_keeps_every_attribute(a):
    same_everything(loads(dumps(a)), a)
    same_everything(loads(dumps(a, indent=None)), a)


def test_json_file_and_empty_automaton(tmp_path):
    e = des.Automaton.empty(alphabet=[1, 2], name="EMPTY", event_names={1: "go"})
    path = write_json(e, tmp_path / "e.json")
    back = read_json(path)
    same_everything(back, e)
    assert back.n_states == 0 and back.alphabet == (1, 2)


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d.update(n_states="3"), "'n_states' must be an integer"),
    (lambda d: d.update(transitions=[[0, 1]]), "transitions[0] must be a [src, event, dst]"),
    (lambda d: d.update(colour="red"), "unknown key(s) ['colour']"),
    (lambda d: d.update(transitions=[[0, 1, 1], [0, 1, 0]]), "nondeterministic"),
    (lambda d: d.update(marked=[7]), "marked state 7 out of range"),
    (lambda d: d.pop("n_states"), "missing key 'n_states'"),
    (lambda d: d.update(format="other"), "'format' is 'other'"),
    (lambda d: d.update(event_names={"x": "a"}), "event_names key 'x'"),
])
def test_json_errors_name_the_field(mutate, words, tmp_path):
    a = des.Automaton(2, [(0, 1, 1), (1, 2, 0)], marked=[0])
    doc = to_dict(a)
    mutate(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ReadError) as info:
        read_json(path)
    assert words in str(info.value)
    assert str(path) in str(info.value)


def test_json_syntax_error_has_line(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{\n "n_states": 2,\n "transitions": [\n')
    with pytest.raises(ReadError) as info:
        read_json(path)
    # the text ends inside the list opened on line 3: JSON expects a value on line 4
    assert info.value.line == 4 and "line 4: not valid JSON" in str(info.value), str(info.value)


# ------------------------------------------------------------------------- ADS
TCT_TEMPLATE = """# CTCT ADS auto-generated

MACH

State size (State set will be (0,1....,size-1)):
# <-- Enter state size, in range 0 to 2000000, on line below.
3

Marker states:
# <-- Enter marker states, one per line.
# To mark all states, enter *.
# If no marker states, leave line blank.
# End marker list with blank line.
0

Vocal states:
# <-- Enter vocal output states, one per line.
# Format: State  Vocal_Output.  Vocal_Output in range 10 to 99.
# Example: 0 10
# If no vocal states, leave line blank.
# End vocal list with blank line.
2 10

Transitions:
# <-- Enter transition triple, one per line.
# Format: Exit_(Source)_State  Transition_Label  Entrance_(Target)_State.
# Transition_Label in range 0 to 999.
# Example: 2 0 1 (for transition labeled 0 from state 2 to state 1).

0 11 1
1 10 0
1 12 2
2 13 0
"""


def test_ads_reads_a_tct_template():
    a = parse_ads(TCT_TEMPLATE)
    assert a.name == "MACH"
    assert (a.n_states, a.initial, list(a.marked)) == (3, 0, [0])
    assert a.transition_list() == [(0, 11, 1), (1, 10, 0), (1, 12, 2), (2, 13, 0)]
    assert a.controllable == (11, 13)  # TCT: odd codes


def test_ads_file_round_trip(tmp_path):
    a = des.Automaton(3, [(0, 1, 1), (1, 2, 2), (2, 3, 0)], marked=[0], name="M1",
                      event_names={1: "go"}, state_names=["idle", "busy", "down"])
    b = read_ads(write_ads(a, tmp_path / "M1.ADS"))
    assert b == a and b.name == "M1" and b.event_names == {1: "go"}
    assert b.state_names == ["idle", "busy", "down"]


def test_ads_star_marks_all_states():
    a = parse_ads(TCT_TEMPLATE.replace("\n0\n\nVocal", "\n*\n\nVocal"))
    assert list(a.marked) == [0, 1, 2]


@settings(max_examples=60, deadline=None)
@given(automata())
def test_ads_round_trip(a):
    text = format_ads(a)
    b = parse_ads(text)
    # TCT's initial state is 0: the writer swaps it with 0, nothing else changes
    assert b.initial == 0
    assert des.isomorph(a, b)
    perm = list(range(a.n_states))
    perm[0], perm[a.initial] = a.initial, 0
    assert sorted((perm[s], e, perm[d]) for s, e, d in a.transition_list()) == b.transition_list()
    assert b.alphabet == a.alphabet and b.controllable == a.controllable
    assert b.event_names == {k: " ".join(v.split()) for k, v in a.event_names.items()}
    if a.state_names is not None:
        assert [b.state_names[perm[s]] for s in range(a.n_states)] == a.state_names
    # every non-comment line is plain TCT: headers, integers
    for line in text.splitlines():
        if line and not line.startswith("#"):
            assert re.fullmatch(r"[\d ]+|.*:|" + re.escape(a.name), line), line


@pytest.mark.parametrize("edit, words, line", [
    (("3\n\nMarker", "x\n\nMarker"), "state size must be an integer", 7),
    (("\n0\n\nVocal", "\n5\n\nVocal"), "marker state 5 out of range", 14),
    (("2 13 0", "2 13 7"), "target state 7 out of range", 33),
    (("2 13 0", "2 13 0\n1 12 0"), "nondeterministic: state 1 has event 12", 34),
    (("0 11 1", "0 11"), "transition must be 'source event target'", 30),
    (("State size (State set will be (0,1....,size-1)):", "Size:"), "unexpected text", 5),
])
def test_ads_errors_have_line_numbers(edit, words, line, tmp_path):
    path = tmp_path / "BAD.ADS"
    path.write_text(TCT_TEMPLATE.replace(*edit))
    with pytest.raises(ReadError) as info:
        read_ads(path)
    assert words in str(info.value)
    assert info.value.line == line, str(info.value)
    assert str(path) in str(info.value)


# ---------------------------------------------------- TCT (pitct/libtct) compatibility
pitct = pytest.importorskip("pitct")
# pitct warns when states without transitions make `size` exceed the largest state used
no_size_warning = pytest.mark.filterwarnings("ignore:Too many number of state")


@pytest.fixture(scope="module")
def tct(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tct")
    pitct.init(str(folder), overwrite=True)
    return folder


def tct_automaton(name):
    """An automaton read back through pitct's own reader (not ours)."""
    size = pitct.statenum(name)
    return des.Automaton(size, pitct.trans(name, convert=False),
                         marked=pitct.marker(name, convert=False) if size else [])


@settings(max_examples=40, deadline=None)
@given(automata(names=False))
def test_tct_reads_what_we_write(tct, a):
    write_libtct(a, tct / "OURS.DES")
    b = tct_automaton("OURS")
    assert des.isomorph(a, b)
    assert (pitct.statenum("OURS"), pitct.transnum("OURS")) == (a.n_states, a.n_transitions)


@no_size_warning
@settings(max_examples=40, deadline=None)
@given(automata(names=False), automata(names=False))
def test_we_read_what_tct_writes(tct, a, b):
    """TCT computes SYNC and SUPCON; our reader gives exactly what pitct reports."""
    for name, x in (("A", a), ("B", b)):
        pitct.create(name, x.n_states,
                     [tuple(r) for r in _from_initial_zero(x).transition_list()],
                     [int(m) for m in _from_initial_zero(x).marked])
    pitct.sync("AB", "A", "B")
    pitct.supcon("S", "A", "B")
    for name in ("A", "AB", "S"):
        ours = read_libtct(tct / f"{name}.DES")
        assert ours == tct_automaton(name).with_(name=ours.name)


@settings(max_examples=30, deadline=None)
@given(automata(names=False))
def test_ads_text_through_tct_is_unchanged(tct, a):
    """ADS -> TCT -> ADS: the transition lines TCT holds are the lines we wrote."""
    text = format_ads(a)
    write_libtct(parse_ads(text), tct / "ADS.DES")
    pitct.trim("ADST", "ADS")  # let TCT work on it
    rows = [tuple(map(int, l.split())) for l in text.split("Transitions:")[1].splitlines()
            if l.strip() and not l.startswith("#")]
    assert sorted(pitct.trans("ADS", convert=False)) == sorted(rows)
    back = parse_ads(format_ads(read_libtct(tct / "ADST.DES")))
    assert des.isomorph(back, des.trim(parse_ads(text)))


def _from_initial_zero(a):
    perm = list(range(a.n_states))
    perm[0], perm[a.initial] = a.initial, 0
    return des.Automaton(a.n_states, [(perm[s], e, perm[d]) for s, e, d in a.transition_list()],
                         marked=[perm[int(m)] for m in a.marked])


# ------------------------------------------------------------------------- DOT
def test_dot_conventions():
    a = des.Automaton(3, [(0, 1, 1), (1, 2, 2), (2, 3, 0)], marked=[0, 2], initial=1,
                      event_names={1: 'start "A"', 2: "fail"}, state_names=["idle", "busy", "down"])
    text = to_dot(a)
    assert '__start -> 1;' in text
    assert '0 [label="0\\nidle", shape=doublecircle];' in text
    assert '1 [label="1\\nbusy", shape=circle];' in text
    assert '0 -> 1 [label="1 start \\"A\\"", style=solid];' in text
    assert '1 -> 2 [label="2 fail", style=dashed];' in text
    assert '2 -> 0 [label="3", style=solid];' in text


@pytest.mark.skipif(not dot_available(), reason="Graphviz dot not installed")
@settings(max_examples=10, deadline=None)
@given(automata())
def test_dot_renders_every_state_and_edge(a):
    import graphviz

    plain = graphviz.Source(to_dot(a)).pipe(format="plain").decode()
    edges = [l for l in plain.splitlines() if l.startswith("edge ")]
    nodes = [l for l in plain.splitlines() if l.startswith("node ")]
    assert len(edges) == a.n_transitions + 1  # + the entry arrow
    assert len(nodes) == a.n_states + 1
    # each edge joins the right states ("edge TAIL HEAD ..."), not only the right number of them
    ends = sorted(tuple(l.split()[1:3]) for l in edges)
    assert ends == sorted([("__start", str(a.initial))] +
                          [(str(s), str(d)) for s, _, d in a.transition_list()])
    dashed = [l for l in edges if " dashed " in l]
    assert len(dashed) == sum(1 for _, e, _ in a.transition_list() if e not in a.controllable)


@pytest.mark.skipif(not dot_available(), reason="Graphviz dot not installed")
def test_render_svg_and_png(tmp_path):
    a = des.Automaton(2, [(0, 1, 1), (1, 2, 0)], marked=[0], event_names={1: "go"})
    svg = render(a, tmp_path / "a.svg")
    assert b"<svg" in svg.read_bytes() and b"1 go" in svg.read_bytes()
    png = render(a, tmp_path / "a.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.skipif(not dot_available(), reason="Graphviz dot not installed")
def test_render_big_automaton_uses_sfdp(tmp_path):
    from des.io_dot import layout_engine

    n = 120
    rows = [(s, e, (s * 7 + e) % n) for s in range(n) for e in (1, 2, 3)]
    a = des.Automaton(n, rows, marked=[0])
    assert layout_engine(a) == "sfdp"
    svg = render(a, tmp_path / "big.svg").read_text()
    assert svg.count("class=\"edge\"") == a.n_transitions + 1

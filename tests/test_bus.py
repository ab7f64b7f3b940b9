"""The bus layer: wire format errors are precise, sessions talk through a real router."""

from __future__ import annotations

import threading
import time

import msgpack
import pytest

from services.common import keys
from services.common.wire import MAX_PAYLOAD, Message, WireError


class Ping(Message):
    n: int
    note: str = ""


def test_roundtrip():
    assert Ping.decode(Ping(n=3, note="x").encode()) == Ping(n=3, note="x")


@pytest.mark.parametrize("payload, reason", [
    (b"", "empty payload"),
    (b"\xc1", "not msgpack"),
    (msgpack.packb([1, 2]), "expected a msgpack map"),
    (msgpack.packb({"n": "three"}), "n: Input should be a valid integer"),
    (msgpack.packb({"n": 1, "extra": 2}), "extra: Extra inputs are not permitted"),
    (msgpack.packb({"v": 9, "n": 1}), "unsupported protocol version 9"),
    (b"\x00" * (MAX_PAYLOAD + 1), "payload too large"),
])
def test_bad_payloads_have_precise_reasons(payload, reason):
    with pytest.raises(WireError) as exc:
        Ping.decode(payload)
    assert reason in str(exc.value)


def test_keys_refuse_wildcards_and_slashes():
    assert keys.supervisor_event("paper", "first_task") == "overseer/paper/supervisor/event/first_task"
    for bad in ("a/b", "*", "**", "", "x y"):
        with pytest.raises(ValueError):
            keys.body_cmd("paper", bad)


def test_pub_sub_and_query_through_router(router):
    got: list[Ping] = []
    arrived = threading.Event()
    with router.session() as a, router.session() as b:
        def on_sample(sample):
            got.append(Ping.decode(sample.payload))
            arrived.set()

        def on_query(query):
            ping = Ping.decode(query.payload)
            query.reply(query.key_expr, Ping(n=ping.n + 1).encode())

        sub = a.declare_subscriber("overseer/test/ping", on_sample)
        qbl = a.declare_queryable("overseer/test/q", on_query)
        time.sleep(0.3)  # let declarations propagate through the router
        b.put("overseer/test/ping", Ping(n=7).encode())
        assert arrived.wait(5)
        replies = list(b.get("overseer/test/q", payload=Ping(n=41).encode(), timeout=5))
        assert [Ping.decode(r.ok.payload).n for r in replies] == [42]
        sub.undeclare()
        qbl.undeclare()
    assert got == [Ping(n=7)]

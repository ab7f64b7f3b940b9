"""docs/protocol.md is exactly what scripts/gen_protocol_docs.py generates from the code."""

from __future__ import annotations

import importlib.util
import inspect

from conftest import REPO


def _generator():
    spec = importlib.util.spec_from_file_location("gen_protocol_docs", REPO / "scripts/gen_protocol_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_protocol_doc_is_up_to_date():
    gen = _generator()
    expected = gen.render()
    current = (REPO / "docs/protocol.md").read_text(encoding="utf-8")
    assert current == expected, ("docs/protocol.md is out of date with services/common/protocol/: "
                                 "run .venv/bin/python scripts/gen_protocol_docs.py and commit the result")


def test_every_protocol_module_and_supervisor_message_is_documented():
    gen = _generator()
    text = gen.render()
    import services.common.protocol.supervisor as sup
    from services.common.wire import Message
    for mod in gen.protocol_modules():
        assert f"## Domain `{mod.__name__.rsplit('.', 1)[-1]}`" in text
    for name, cls in inspect.getmembers(sup, inspect.isclass):
        if issubclass(cls, Message) and cls is not Message:
            assert cls.KEY.startswith("overseer/{cell}/supervisor/"), name
            assert f"### `{name}`" in text and f"Key: `{cls.KEY}`" in text
    for code in sup.DECISION_CODES:
        assert f"| `{code}` |" in text


def test_log_entry_fast_encoding_matches_the_model():
    from des.model import load_cell
    from services.common.protocol.supervisor import LogEntry
    from services.supervisor.engine import CompiledModel, Engine
    from services.supervisor.service import log_entry_dict
    model = CompiledModel(load_cell("paper"))
    eng = Engine(model)
    recs = [eng.decide("first_task", 1, 1, "request", {"t": 1.5}).record,
            eng.decide("conveyor", 1, 2, "report").record,  # impossible: a halt
            eng.reset("op", "fixed")]
    for r in recs:
        d = log_entry_dict(model, r)
        assert LogEntry.model_validate(d).model_dump(mode="json") == d

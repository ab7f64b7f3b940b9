"""The messages of the bus, one module per domain; see docs/protocol.md (generated from them)."""

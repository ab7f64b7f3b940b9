"""What every service shares: wire protocol (pydantic + msgpack), key expressions, Zenoh sessions."""

"""The central supervisor: enforces the synthesized SUPCON table over Zenoh, with a durable journal."""

"""Legged-robot machine services (First-Task and Second-Task Robot of the paper)."""

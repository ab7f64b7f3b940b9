"""des: discrete-event systems and supervisory control (Ramadge-Wonham, TCT-compatible)."""

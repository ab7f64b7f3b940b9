"""Silence the nanobind reference-leak report the OMPL bindings print at interpreter exit.

Why: OMPL 2.x's nanobind bindings list "leaked" types and functions on stderr when the
interpreter shuts down (harmless: the process is ending), which buries a command's real
output.  nanobind has no switch for it that Python can reach, so an atexit handler points
stderr's file descriptor at /dev/null: the report is written during interpreter
finalisation, after all atexit handlers have run.  Register it early (atexit runs
handlers last-in first-out, so the earliest runs last, after any that still print).
Set OVERSEER_SHOW_NANOBIND_LEAKS=1 to see the report.
"""

from __future__ import annotations

import atexit
import os
import sys

_installed = False


def silence_leak_report() -> None:
    """Install once: at exit, flush and drop fd 2 so the leak report is not shown."""
    global _installed
    if _installed or os.environ.get("OVERSEER_SHOW_NANOBIND_LEAKS"):
        return
    _installed = True

    def _drop_stderr() -> None:
        try:
            sys.stderr.flush()
        except Exception:
            pass
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 2)
            os.close(devnull)
        except OSError:
            pass

    atexit.register(_drop_stderr)

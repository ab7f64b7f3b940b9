"""Stopping a child process the way every service expects to be stopped.

SIGTERM first: a service then stops its work and closes its Zenoh session (a session left
open can hang the interpreter at exit).  SIGKILL only if it has not exited after `timeout`.
"""

from __future__ import annotations

import subprocess


def stop_child(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGTERM `proc`, SIGKILL it after `timeout` s if it still runs; returns its exit status."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode

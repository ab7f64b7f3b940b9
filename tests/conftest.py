"""Shared fixtures: a real Zenoh router on an ephemeral loopback port, and client sessions."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from services.common.session import BusOptions, free_port, open_session, wait_for_port

REPO = Path(__file__).resolve().parent.parent


class Router:
    """A `overseer router` process listening on 127.0.0.1:<ephemeral port>."""

    def __init__(self, config: str | None = None):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        cmd = [sys.executable, "-m", "services.cli", "router", "--listen", self.endpoint]
        if config:
            cmd += ["--config", config]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            wait_for_port("127.0.0.1", self.port, timeout=20)
        except TimeoutError:
            self.stop()
            raise

    def options(self, **kw) -> BusOptions:
        return BusOptions(connect=[self.endpoint], **kw)

    def session(self, **kw):
        return open_session(self.options(**kw))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout:
            self.proc.stdout.close()


@pytest.fixture
def router():
    r = Router()
    yield r
    r.stop()


@pytest.fixture(scope="module")
def module_router():
    r = Router()
    yield r
    r.stop()

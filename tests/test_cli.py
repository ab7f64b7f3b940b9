"""The `overseer` command line: every subcommand is listed and has its own --help."""

import subprocess
import sys

import pytest

from services.cli import COMMANDS, main

REQUIRED = ["synth", "router", "supervisor", "robot", "conveyor", "planner", "physics",
            "up", "state", "chaos", "bench"]


def overseer(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args],
                          capture_output=True, text=True, timeout=120)


def test_help_lists_every_subcommand():
    out = overseer("--help")
    assert out.returncode == 0, out.stderr
    for name in REQUIRED:
        assert name in COMMANDS
        assert f"    {name}" in out.stdout, name


@pytest.mark.parametrize("name", REQUIRED)
def test_each_subcommand_has_help(name):
    out = overseer(name, "--help")
    assert out.returncode == 0, out.stderr
    assert f"overseer {name}" in out.stdout


def test_unknown_command_fails_with_usage(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_packages_import():
    import des  # noqa: F401
    import services.common  # noqa: F401
    for sub in ("supervisor", "robot", "conveyor", "planner", "physics"):
        __import__(f"services.{sub}")


def test_a_managed_service_stops_when_its_parent_is_killed(tmp_path):
    """A service started with OVERSEER_PARENT_PID exits once that parent dies (no orphans)."""
    import os
    import signal
    import textwrap
    import time

    from services.common.session import free_port

    port = free_port()
    pidfile = tmp_path / "child.pid"
    parent = textwrap.dedent(f"""
        import os, subprocess, sys, time
        env = {{**os.environ, "OVERSEER_PARENT_PID": str(os.getpid())}}
        child = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                                  "tcp/127.0.0.1:{port}"], env=env, start_new_session=True)
        open({str(pidfile)!r}, "w").write(str(child.pid))
        time.sleep(120)
    """)
    proc = subprocess.Popen([sys.executable, "-c", parent])
    deadline = time.monotonic() + 30
    while not pidfile.exists() or not pidfile.read_text():
        assert time.monotonic() < deadline, "the parent did not start its child"
        time.sleep(0.1)
    child = int(pidfile.read_text())
    time.sleep(1.0)
    os.kill(child, 0)  # the child runs while its parent lives
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 20
    while True:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        # reap it if it became our child's orphan under a subreaper; otherwise init reaps it
        assert time.monotonic() < deadline, "the orphaned service kept running"
        time.sleep(0.2)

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

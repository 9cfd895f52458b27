"""``headmotion dashboard``: the errors a user can make, one line each (no server starts)."""

from __future__ import annotations

import pytest

from tests.cli.test_paper import assert_user_error


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["dashboard", "--address", "0.0.0.0"], "loopback only"),
        (["dashboard", "--address", "bench-pc"], "loopback only"),
        (["dashboard", "--port", "70000"], "from 0 to 65535"),
        (["dashboard", "--attach", "udp://127.0.0.1:9871"], "expected tcp://HOST:PORT"),
        (["dashboard", "--attach", "tcp://192.168.0.9:9871"], "loopback only"),
        (["dashboard", "--commands", "tcp://10.0.0.2:9872"], "loopback only"),
        (["dashboard", "--results", "/nonexistent/folder"], "not a folder"),
        (["dashboard", "--config", "/nonexistent.toml"], "cannot read it"),
    ],
)
def test_bad_options_are_one_line(argv: list[str], fragment: str, capsys) -> None:
    assert_user_error([*argv, "--no-show"], capsys, fragment)


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["--telemetry", "tcp://0.0.0.0:9871"], "loopback only"),
        (["--commands", "tcp://192.168.0.9:9872"], "loopback only"),
        (["--telemetry", "tcp://127.0.0.1:0", "--no-telemetry"], "not both"),
        (["--commands", "ipc:///tmp/x"], "expected tcp://HOST:PORT"),
    ],
)
def test_run_refuses_channels_off_loopback(argv: list[str], fragment: str, capsys) -> None:
    assert_user_error(
        ["run", "--device", "udp://127.0.0.1:9", "--procedure", *argv], capsys, fragment
    )

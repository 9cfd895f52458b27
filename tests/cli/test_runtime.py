"""``headmotion run``, ``device-sim`` and ``log``: the errors a user can make, one line each."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from tests.cli.test_paper import assert_user_error


def free_port() -> int:
    """A loopback UDP port nothing listens on (bound, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def test_device_that_never_answers(capsys) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))  # takes the HELLO, never answers
        port = silent.getsockname()[1]
        assert_user_error(
            ["run", "--device", f"udp://127.0.0.1:{port}", "--procedure"],
            capsys,
            "did not answer within 2 s",
        )
        assert silent.recv(256)[:2] == b"HM"  # it was asked


def test_port_unreachable(capsys) -> None:
    port = free_port()
    assert_user_error(
        ["run", "--device", f"udp://127.0.0.1:{port}", "--procedure"],
        capsys,
        "port unreachable",
    )


def test_log_folder_that_cannot_be_written(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    assert_user_error(
        ["run", "--device", "udp://127.0.0.1:9", "--procedure", "--log", str(blocker / "run")],
        capsys,
        "cannot write there",
    )


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["run", "--device", "tcp://127.0.0.1:9", "--procedure"], "expected udp://HOST:PORT"),
        (["run", "--device", "udp://127.0.0.1:99999", "--procedure"], "from 1 to 65535"),
        (["run", "--device", "udp://127.0.0.1:9"], "exactly one of --procedure"),
        (["run", "--device", "udp://127.0.0.1:9", "--hold-force"], "needs --duration"),
        (
            ["run", "--device", "udp://127.0.0.1:9", "--procedure", "--duration", "-1"],
            "--duration",
        ),
        (
            ["run", "--device", "udp://127.0.0.1:9", "--procedure", "--bind", "0.0.0.0"],
            "give --key-file",
        ),
        (["device-sim", "--port", "http"], "--port"),
        (["device-sim", "--port", "9999", "--bind", "0.0.0.0"], "give --key-file"),
        (["device-sim", "--port", "9999", "--fault", "wobble@1"], "wobble"),
    ],
)
def test_bad_arguments(argv: list[str], fragment: str, capsys) -> None:
    assert_user_error(argv, capsys, fragment)


def test_short_key_file(tmp_path: Path, capsys) -> None:
    key = tmp_path / "key"
    key.write_bytes(b"short")
    assert_user_error(
        ["run", "--device", "udp://127.0.0.1:9", "--procedure", "--key-file", str(key)],
        capsys,
        "at least 16 are needed",
    )


@pytest.mark.parametrize("command", ["summary", "export", "recover"])
def test_log_commands_on_a_folder_that_is_not_a_log(command: str, tmp_path: Path, capsys) -> None:
    argv = ["log", command, str(tmp_path)]
    if command == "export":
        argv += ["--out", str(tmp_path / "out.csv")]
    assert_user_error(argv, capsys, str(tmp_path))


def test_log_recover_on_a_file_that_is_not_mcap(tmp_path: Path, capsys) -> None:
    bogus = tmp_path / "timeseries.mcap"
    bogus.write_bytes(b"definitely not mcap" * 10)
    assert_user_error(["log", "recover", str(bogus)], capsys, "not an MCAP file")

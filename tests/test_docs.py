"""The documents stay true: every ``headmotion ...`` command of README.md, docs/*.md and
examples/README.md runs as written, at small sizes, and exits 0, or 2 where the document shows
an error (with the message it shows).

Each document is read as a newcomer reads it. Its shell blocks run in order, in a folder of
its own that holds what the repository's root would (a copy of ``examples/`` and an empty
``docs/img/``; the repository is never written), so the files a command needs are those the
earlier commands and blocks of the same document wrote. A ``toml`` block whose first line is
``# NAME.toml`` is written as that file, and so is a file the reader gets from elsewhere and
the document shows (:data:`SHOWN_FILES`: the dashboard's Export). ``$ headmotion ...`` lines
in output blocks are run too: when the output shown is an error, the command must exit 2 with
that one line (``...`` in the document stands for any text), and the file it complains about
is written for that command alone from :data:`ERROR_FILES` (the document shows only the
message). Output redirected to a ``.toml`` file must be a config ``--config`` takes. A usage
line (``[--opt VALUE]``, ``a|b``, ``FILE``) is not run: its options must exist and a number
shown in brackets must be the default (:func:`check_synopsis`). Commands that cannot run here
(a cluster, another host, a real-time kernel, the test command itself) are skipped, each with
its reason, and every step is listed in the test's output.

**Small sizes** (:meth:`Reader.shrink`; ``HEADMOTION_DOCS_FULL=1`` runs everything as written):
``--runs`` at most :data:`RUNS`, ``simulate`` for at most :data:`SIM_S` s, ``run --duration``
at most :data:`RUN_S` s, a membrane excitation of :data:`EXCITE_S` s, the config overlay
:data:`SMALL_CONFIG` (shorter runs, a coarser design grid) merged into the ``--config`` of the
commands of :data:`OVERLAID`, ``compare`` on one case (:data:`COMPARE_CASE`) unless the
document names cases, and every sweep spec cut to a few scenarios (:func:`shrink_spec`).

**Commands in-process.** ``headmotion`` commands run through :func:`headmotion.cli.main` in
this process, so the imports and the compiled kernels are shared (numba loads them once), and
their figures are built but not drawn (:func:`_figures_built_not_drawn`). Only the servers
(``device-sim`` and ``dashboard``, started in the background on 127.0.0.1 and stopped, bounded
in time) and shell lines (``cat <<EOF``, ``python -c``, ``cp``, ``sqlite3``) run as
subprocesses. Every documented port is replaced by a free loopback port.

**The runtime in lock-step.** ``device-sim`` and ``run`` get ``--lockstep``
(:data:`RUNTIME_COMMANDS`), so that no command depends on the host keeping 1 ms deadlines.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import tomlkit
import typer

from headmotion.cli import app, main

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [
    ROOT / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
    ROOT / "examples" / "README.md",
]
FULL = os.environ.get("HEADMOTION_DOCS_FULL") == "1"

RUNS = 4
"""``--runs`` (faults, success-rate) at most."""
SIM_S = 6.0
"""``simulate --duration`` at most (s)."""
RUN_S = 4.0
"""``run --duration`` at most (s of device time, in lock-step)."""
EXCITE_S = 20.0
"""A membrane excitation (``excite`` without ``--target stage``) lasts this long (s)."""
COMPARE_CASE = "sine:0.2:1"
"""The one case of a ``compare`` the document runs on every case."""
SMALL_CONFIG: dict[str, dict[str, Any]] = {
    "experiment": {"duration_s": 6.0, "window_start_s": 2.0},
    "design": {
        "frequency_points": 60,
        "stiffness_points": 3,
        "damping_points": 2,
        "cross_check_points": [[1.0, 1.0]],
    },
}
"""Merged into the ``--config`` of the commands of :data:`OVERLAID` (or given as one)."""
OVERLAID = {"reproduce", "simulate", "design", "compare", "dashboard"}
SPEC_SIMULATION_S = 6.0
"""A simulation sweep's ``experiment.duration_s`` at most."""
RUNTIME_COMMANDS = {"device-sim", "run"}
"""Run in lock-step (``--lockstep``), never against the wall clock."""
SERVERS = {"device-sim", "dashboard"}
"""Started in the background, stopped at the next of their kind or at the document's end."""
DOCUMENTED_PORTS = ("9870", "9871", "9872", "5006")
START_TIMEOUT_S = 300.0
"""A server's start (it may compile the rig or the simulator with a cold cache)."""
STOP_TIMEOUT_S = 15.0
SHELL_TIMEOUT_S = 120.0
DOCUMENT_TIMEOUT_S = 1200
"""pytest-timeout's limit for one document: with a cold numba cache the first document a
worker reads compiles most kernels (README.md took 497 s so on a 2-core VM at load 6-7)."""

SHELL_COMMANDS = {"cat", "printf", "python", "cp", "sqlite3", "echo", "mkdir"}
SKIPPED_COMMANDS = {
    "pip": "installs the package: the test runs the installed one",
    "dask": "starts a Dask cluster (tests/sweep run the sweeps on one)",
    "helm": "installs on a Kubernetes cluster",
    "kubectl": "needs a Kubernetes cluster",
    "sudo": "changes the host (real-time privileges)",
}
SKIPPED_LINES = (
    ("python -m pytest", "the test command: this suite itself"),
    ("python benchmarks/", "benchmarks are not run by the tests"),
    ("--scheduler tcp://", "needs a Dask cluster (tests/sweep test --scheduler on a local one)"),
    ("--bind 192.168.", "needs a second host on a network"),
    ("runs/killed", "needs a run killed with kill -9 (tests/runtime/test_crash.py kills one)"),
)
"""A command containing the text is skipped, with the reason."""


def _drop_column(source: str, column: str) -> Callable[[Path], str]:
    def write(folder: Path) -> str:
        lines = (folder / source).read_text().splitlines()
        index = lines[0].split(",").index(column)
        return "".join(
            ",".join(c for i, c in enumerate(line.split(",")) if i != index) + "\n"
            for line in lines
        )

    return write


def _first_rows(source: str, rows: int) -> Callable[[Path], str]:
    def write(folder: Path) -> str:
        return "".join(
            line + "\n" for line in (folder / source).read_text().splitlines()[: rows + 1]
        )

    return write


ERROR_FILES: dict[tuple[str, str], str | Callable[[Path], str]] = {
    ("docs/configuration.md", "bad.toml"): "[dob]\nnatural_frequency_hz = 600.0\n",
    ("docs/configuration.md", "typo.toml"): "[stage]\npole = 500.0\n",
    ("docs/simulate.md", "bad.csv"): "time_s,displacement_mm\n"
    + "".join(f"{t},0.0\n" for t in ("0.00", "0.01", "0.02", "0.03", "0.04", "0.06", "0.05")),
    ("docs/identify.md", "log.csv"): _drop_column("log.csv", "d_mm"),
    ("docs/identify.md", "short.csv"): _first_rows("log.csv", 200),
}
"""The file an error example complains about, for that command alone: its text, or a function
of the document's folder giving it."""
SHOWN_FILES: dict[tuple[str, str], str] = {
    ("docs/dashboard.md", "tuned.toml"): "# Tuned in headmotion dashboard.",
}
"""A file the reader gets from elsewhere (the dashboard's Export) and the document shows: the
``toml`` block beginning with the text is written as it (tests/dashboard check that Export
gives such a file)."""


# -- reading the documents ------------------------------------------------------------------


@dataclass
class Step:
    """One thing a reader does: run a command, write a file, or read a usage line."""

    doc: str
    line: int
    kind: str  # headmotion | shell | file | synopsis | skip
    text: str
    expect: int = 0
    message: str | None = None
    reason: str | None = None

    def where(self) -> str:
        return f"{self.doc}:{self.line}"


FENCE = re.compile(r"^\s*```(\S*)\s*$")
HEREDOC = re.compile(r"<<-?\s*['\"]?(\w+)['\"]?")
PLACEHOLDER = re.compile(r"\b[A-Z][A-Z0-9_]*\b")
MODE_TOKEN = re.compile(r"(?<![\w+-])(none|force(?:\+[a-z0-9]+)*)(?![\w+-])")


def blocks(text: str) -> Iterator[tuple[str, int, list[str]]]:
    """The fenced blocks of a Markdown text: (language, first line number, lines)."""
    lines = text.splitlines()
    index = 0
    while index < len(lines):
        match = FENCE.match(lines[index])
        if match:
            start = index + 1
            end = start
            while end < len(lines) and not FENCE.match(lines[end]):
                end += 1
            yield match.group(1), start + 1, lines[start:end]
            index = end + 1
        else:
            index += 1


def logical_lines(lines: list[str], first: int) -> list[tuple[int, str]]:
    """A shell block as commands: continuations joined (a usage line's indented ``[...]``
    lines too), a heredoc kept with its command."""
    found: list[tuple[int, str]] = []
    index = 0
    while index < len(lines):
        number = first + index
        line = lines[index]
        if not line.strip() or line.lstrip().startswith("#"):
            index += 1
            continue
        while line.rstrip().endswith("\\") and index + 1 < len(lines):
            index += 1
            line = line.rstrip()[:-1] + " " + lines[index].strip()
        heredoc = HEREDOC.search(line)
        if heredoc:
            body = [line]
            while index + 1 < len(lines):
                index += 1
                body.append(lines[index])
                if lines[index].strip() == heredoc.group(1):
                    break
            line = "\n".join(body)
        if found and line.strip().startswith(("[", "(")):
            found[-1] = (found[-1][0], found[-1][1] + " " + line.strip())
        else:
            found.append((number, line))
        index += 1
    return found


def is_synopsis(tokens: list[str]) -> bool:
    """A usage line: optional parts, alternatives or placeholders, not a command to run."""
    for token in tokens[1:]:
        if "[" in token or token.startswith("(") or token.endswith(")"):
            return True
        if "|" in token and "://" not in token:
            return True
        if PLACEHOLDER.search(token.replace("--", "")):
            return True
    return False


def classify(doc: str, number: int, text: str) -> Step:
    """What a reader does with one command of a shell block."""
    first = text.splitlines()[0].split(" | ")[0]
    try:
        tokens = shlex.split(first, comments=True)
    except ValueError:
        tokens = first.split()
    if tokens[:1] == ["headmotion"] and is_synopsis(tokens):
        return Step(doc, number, "synopsis", text)
    for fragment, reason in SKIPPED_LINES:
        if fragment in text:
            return Step(doc, number, "skip", text, reason=reason)
    if tokens[:1] == ["pip"] and "&&" in tokens:  # pip install . && headmotion reproduce
        rest = text.split("&&", 1)[1].strip()
        return classify(doc, number, rest)
    if not tokens:
        return Step(doc, number, "skip", text, reason="a comment")
    if tokens[0] == "headmotion":
        return Step(doc, number, "headmotion", text)
    if tokens[0] in SKIPPED_COMMANDS:
        return Step(doc, number, "skip", text, reason=SKIPPED_COMMANDS[tokens[0]])
    if tokens[0] in SHELL_COMMANDS:
        return Step(doc, number, "shell", text)
    raise AssertionError(f"{doc}:{number}: a command the docs test does not know: {text!r}")


def read_steps(path: Path) -> list[Step]:
    """The steps of one document, in order."""
    doc = path.relative_to(ROOT).as_posix()
    steps: list[Step] = []
    for language, first, lines in blocks(path.read_text(encoding="utf-8")):
        prompts = any(line.startswith("$ ") for line in lines)
        if language in ("sh", "bash", "shell") and not prompts:
            steps += [classify(doc, n, text) for n, text in logical_lines(lines, first)]
        elif language == "toml" and lines and re.fullmatch(r"#\s*[\w.-]+\.toml", lines[0]):
            name = lines[0].lstrip("#").strip()
            steps.append(Step(doc, first, "file", "\n".join(lines) + "\n", message=name))
        elif language == "toml" and lines:
            for (shown_in, name), start in SHOWN_FILES.items():
                if shown_in == doc and lines[0].startswith(start):
                    steps.append(Step(doc, first, "file", "\n".join(lines) + "\n", message=name))
        elif language in ("", "console", "text", "sh", "bash", "shell"):
            for index, line in enumerate(lines):
                if not line.startswith("$ "):
                    continue
                step = classify(doc, first + index, line[2:])
                shown = lines[index + 1] if index + 1 < len(lines) else ""
                if shown.startswith("headmotion: error: ") and step.kind == "headmotion":
                    step.expect, step.message = 2, shown
                steps.append(step)
    return steps


# -- running them -----------------------------------------------------------------------------


def command_of(argv: list[str]) -> Any:
    """The click command that ``headmotion ARGV`` runs, and the words that name it."""
    command = typer.main.get_command(app)
    words: list[str] = []
    for token in argv:
        commands = getattr(command, "commands", None)
        if not commands or token not in commands:
            break
        command = commands[token]
        words.append(token)
    return command, words


def options_of(command: Any) -> dict[str, Any]:
    """Every option name of a click command, with its parameter."""
    return {
        name: p
        for p in command.params
        for name in [*getattr(p, "opts", []), *getattr(p, "secondary_opts", [])]
    }


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def invoke(argv: list[str], cwd: Path) -> tuple[int, str, str]:
    """``headmotion ARGV`` in this process, in ``cwd``: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    before = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main(argv)
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        os.chdir(before)
    return code, out.getvalue(), err.getvalue()


def head_motion_file(argv: list[str]) -> bool:
    """Whether the command's head motion is a CSV record (its length is the run's)."""
    spec = argv[argv.index("--head-motion") + 1] if "--head-motion" in argv else ""
    return spec.endswith(".csv")


def merge(base: dict[str, Any], overlay: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in overlay.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def shrink_spec(path: Path) -> None:
    """A sweep spec cut to a few scenarios, in place (cutting it again changes nothing): one
    sample, the first two values of each grid parameter, short simulations."""
    spec = tomllib.loads(path.read_text())
    sweep = spec.setdefault("sweep", {})
    sweep["samples"] = 1
    for name, values in spec.get("grid", {}).items():
        if isinstance(values, list):
            spec["grid"][name] = values[:2]
        elif isinstance(values, dict) and "num" in values:
            values["num"] = min(int(values["num"]), 2)
        elif isinstance(values, dict) and "step" in values:
            values["stop"] = values["start"] + values["step"]
    if sweep.get("kind", "simulation") == "simulation":
        fixed = spec.setdefault("fixed", {})
        duration = float(fixed.get("experiment.duration_s", SPEC_SIMULATION_S))
        fixed["experiment.duration_s"] = min(duration, SPEC_SIMULATION_S)
        start = float(fixed.get("experiment.window_start_s", 1.0))
        fixed["experiment.window_start_s"] = min(start, fixed["experiment.duration_s"] / 3)
    path.write_text(tomlkit.dumps(spec))


class Server:
    """A documented server (``device-sim``, ``dashboard``) in the background, on loopback."""

    def __init__(self, step: Step, argv: list[str], cwd: Path, env: dict[str, str]) -> None:
        self.step = step
        self.name = argv[0]
        self.process = subprocess.Popen(
            [sys.executable, "-m", "headmotion", *argv],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.events: list[dict[str, Any]] = []
        self.errors: list[str] = []
        self._readers = [
            threading.Thread(target=self._read_events, daemon=True),
            threading.Thread(target=self._read_errors, daemon=True),
        ]
        for reader in self._readers:
            reader.start()

    def _read_events(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            if line.startswith("{"):
                self.events.append(json.loads(line))

    def _read_errors(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.errors.append(line)

    def wait_listening(self) -> dict[str, Any]:
        """The ``listening`` event (bounded in time), or why there is none."""
        give_up = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < give_up and self.process.poll() is None:
            for event in self.events:
                if event.get("event") == "listening":
                    return event
            time.sleep(0.05)
        self.stop()
        raise AssertionError(
            f"{self.step.where()}: {self.name} did not start: {''.join(self.errors)[-1500:]}"
        )

    def stop(self) -> int:
        """SIGTERM, as Ctrl-C would; its exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            code = self.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            code = self.process.wait()
        for reader in self._readers:
            reader.join(timeout=2.0)
        return code


@dataclass
class Reader:
    """One document's reader: its folder, its ports, its servers, what happened."""

    doc: str
    folder: Path
    env: dict[str, str]
    ports: dict[str, str] = field(default_factory=dict)
    servers: dict[str, Server] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)

    def port(self, documented: str) -> str:
        if documented not in self.ports:
            self.ports[documented] = str(free_port())
        return self.ports[documented]

    def note(self, step: Step, status: str) -> None:
        self.lines.append(f"{status:<8} {step.where():<28} {step.text.splitlines()[0][:110]}")

    def fail(self, step: Step, what: str) -> None:
        self.failures.append(f"{step.where()}: {step.text.splitlines()[0]}\n    {what}")
        self.note(step, "FAILED")

    # -- rewriting a command to small sizes and this host --------------------------------

    def relocate(self, token: str) -> str:
        for documented in DOCUMENTED_PORTS:
            if token == documented:
                return self.port(documented)
            if token.endswith(f":{documented}"):
                return token[: -len(documented)] + self.port(documented)
        return token

    def small_config(self, given: str | None) -> str:
        base = tomllib.loads((self.folder / given).read_text()) if given else {}
        merged = merge(base, SMALL_CONFIG)
        folder = self.folder / ".docs-test"
        folder.mkdir(exist_ok=True)
        path = folder / (Path(given).name if given else "small.toml")
        path.write_text(tomlkit.dumps(merged))
        return str(path)

    def shrink(self, argv: list[str]) -> list[str]:
        """The command at small sizes, on this host's free ports, in lock-step."""
        argv = [self.relocate(token) for token in argv]
        command, words = command_of(argv)
        options = options_of(command)
        name = " ".join(words)
        if words and words[0] in RUNTIME_COMMANDS and "--lockstep" not in argv:
            argv.append("--lockstep")
        if name == "run":
            for option in ("--telemetry", "--commands"):
                if option not in argv and f"--no-{option[2:]}" not in argv:
                    argv += [option, f"tcp://127.0.0.1:{free_port()}"]
        if name == "dashboard":
            if "--port" not in argv:
                argv += ["--port", self.port("5006")]
            argv.append("--no-show")
        if FULL:
            return argv
        out: list[str] = []
        index = 0
        while index < len(argv):
            token = argv[index]
            value = argv[index + 1] if index + 1 < len(argv) else None
            if token == "--runs" and value is not None:
                out += [token, str(min(int(value), RUNS))]
                index += 2
                continue
            if token == "--duration" and value is not None and name in ("simulate", "run"):
                limit = SIM_S if name == "simulate" else RUN_S
                out += [token, f"{min(float(value), limit):g}"]
                index += 2
                continue
            if token == "--config" and value is not None and words and words[0] in OVERLAID:
                out += [token, self.small_config(value)]
                index += 2
                continue
            out.append(token)
            index += 1
        if name == "excite" and "--duration" not in out and "stage" not in out:
            out += ["--duration", f"{EXCITE_S:g}"]  # the membrane's chirp lasts 60 s
        if name == "simulate" and "--duration" not in out and not head_motion_file(out):
            out += ["--duration", f"{SIM_S:g}"]  # a physio or noise motion lasts 600 s
        if words and words[0] in OVERLAID and "--config" in options and "--config" not in out:
            out += ["--config", self.small_config(None)]
        if name == "compare" and "--case" not in out:
            out += ["--case", COMPARE_CASE]
        if name == "sweep":
            spec = next((t for t in out[1:] if t.endswith(".toml")), None)
            if spec is not None and (self.folder / spec).exists():
                shrink_spec(self.folder / spec)
        return out

    # -- the steps ---------------------------------------------------------------------------

    def run(self, step: Step) -> None:
        if step.kind == "skip":
            self.note(step, "skipped")
            self.lines.append(f"{'':8} {'':28} ({step.reason})")
            return
        if step.kind == "synopsis":
            problems = check_synopsis(step.text)
            if problems:
                self.fail(step, "; ".join(problems))
            else:
                self.note(step, "usage")
            return
        if step.kind == "file":
            assert step.message is not None
            (self.folder / step.message).write_text(step.text)
            self.note(step, f"-> {step.message}")
            return
        if step.kind == "shell":
            self.shell(step, step.text)
            return
        self.headmotion(step)

    def shell(self, step: Step, text: str, stdin: str | None = None) -> None:
        done = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", text],
            cwd=self.folder,
            env=self.env,
            input=stdin,
            capture_output=True,
            text=True,
            timeout=SHELL_TIMEOUT_S,
        )
        if done.returncode != 0:
            self.fail(step, f"exit {done.returncode}: {(done.stderr or done.stdout)[-800:]}")
        elif stdin is None:
            self.note(step, "ok")

    def headmotion(self, step: Step) -> None:
        first = step.text.splitlines()[0]
        pipe = None
        if " | " in first:
            first, pipe = first.split(" | ", 1)
            pipe = "\n".join([pipe, *step.text.splitlines()[1:]])
        tokens = shlex.split(first, comments=True)[1:]
        redirect = None
        if ">" in tokens:
            at = tokens.index(">")
            tokens, redirect = tokens[:at], tokens[at + 1]
        words = command_of(tokens)[1]
        argv = tokens if step.expect else self.shrink(tokens)
        if words and words[0] in SERVERS:
            self.serve(step, argv)
            return
        restore = self.error_file(step, tokens) if step.expect else None
        try:
            code, out, err = invoke(argv, self.folder)
        finally:
            if restore is not None:
                restore()
        if code != step.expect:
            self.fail(step, f"exit {code}, expected {step.expect}: {err.strip()[-800:]}")
            return
        if step.message is not None:
            shown = err.strip().splitlines()
            pattern = ".*".join(re.escape(part) for part in step.message.split("..."))
            if len(shown) != 1 or not re.fullmatch(pattern, shown[0]):
                self.fail(step, f"the document shows\n    {step.message}\n    it prints\n    {err}")
                return
        if "Traceback" in err:
            self.fail(step, f"a traceback: {err[-800:]}")
            return
        if redirect is not None:
            (self.folder / redirect).write_text(out)
            if redirect.endswith(".toml"):  # the documents call these config fragments
                problem = config_problem(self.folder / redirect)
                if problem:
                    self.fail(step, f"{redirect} is not a config: {problem}")
                    return
        if pipe is not None:
            self.shell(step, pipe, stdin=out)
        self.note(step, "ok" if not step.expect else "exit 2")

    def error_file(self, step: Step, tokens: list[str]) -> Callable[[], None] | None:
        """Write the file an error example complains about; a function that puts back what
        was there."""
        for (doc, name), content in ERROR_FILES.items():
            if doc != self.doc or name not in tokens:
                continue
            path = self.folder / name
            saved = path.read_bytes() if path.exists() else None
            text = content(self.folder) if callable(content) else content
            path.write_text(text)

            def restore(path: Path = path, saved: bytes | None = saved) -> None:
                if saved is None:
                    path.unlink()
                else:
                    path.write_bytes(saved)

            return restore
        return None

    def serve(self, step: Step, argv: list[str]) -> None:
        name = argv[0]
        if name in self.servers:  # a reader stops the first before starting another
            self.stop(name)
        server = Server(step, argv, self.folder, self.env)
        self.servers[name] = server
        try:
            listening = server.wait_listening()
        except AssertionError as exc:
            del self.servers[name]
            self.fail(step, str(exc))
            return
        if name == "dashboard":
            with urllib.request.urlopen(listening["url"], timeout=60) as page:
                if page.status != 200:
                    self.fail(step, f"GET {listening['url']}: HTTP {page.status}")
                    return
        self.note(step, "serving")

    def stop(self, name: str) -> None:
        server = self.servers.pop(name)
        code = server.stop()
        errors = "".join(server.errors)
        if code != 0:
            self.fail(server.step, f"{name} exited {code} on SIGTERM: {errors[-800:]}")
        elif "Traceback" in errors:
            self.fail(server.step, f"{name} printed a traceback: {errors[-800:]}")

    def stop_all(self) -> None:
        for name in list(self.servers):
            self.stop(name)


def config_problem(path: Path) -> str | None:
    """Why ``--config PATH`` would be refused, or ``None``."""
    from headmotion.config import load_config
    from headmotion.errors import UserError

    try:
        load_config(path=path)
    except UserError as exc:
        return str(exc)
    return None


def check_synopsis(text: str) -> list[str]:
    """What is wrong with a usage line: an option the command lacks, or a literal default shown
    (``[--runs 50]``) that is not the command's."""
    flat = " ".join(line.strip() for line in text.splitlines())
    for mark in "[]()":
        flat = flat.replace(mark, f" {mark} ")
    tokens = flat.split()[1:]
    words = [t for t in tokens if re.fullmatch(r"[a-z][a-z-]*", t)]
    command, named = command_of(words)
    options = options_of(command)
    problems = []
    if not named:
        return [f"no such command: {flat}"]
    for index, token in enumerate(tokens):
        if not token.startswith("--"):
            continue
        option = token.split("=")[0]
        for alternative in option.split("|"):
            if alternative not in options:
                problems.append(f"headmotion {' '.join(named)} has no option {alternative}")
                continue
            shown = tokens[index + 1] if index + 1 < len(tokens) else ""
            if tokens[index - 1] != "[" or not re.fullmatch(r"[0-9.]+", shown):
                continue
            default = options[alternative].default
            if default is not None and float(default) != float(shown):
                problems.append(f"{alternative} is shown as {shown}, the default is {default}")
    return problems


@pytest.fixture(scope="module")
def environment() -> dict[str, str]:
    """What a subprocess of the docs test sees: this interpreter first on the PATH."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("MPLBACKEND", "Agg")
    env["PYTHONUNBUFFERED"] = "1"
    return env


PNG_1X1 = bytes.fromhex(
    "89504e470d0a1a0a0000000d49484452000000010000000108060000001f15c489"
    "0000000b49444154789c6360000200000500017a5eab3f0000000049454e44ae426082"
)
"""A valid 1 x 1 PNG."""


@pytest.fixture(autouse=True)
def _figures_built_not_drawn(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every figure is built, but ``savefig`` writes a 1-pixel PNG instead of drawing it: a
    third of the commands' time. tests/cli write every figure for real."""
    if FULL:
        return
    import matplotlib.figure

    def savefig(self: Any, fname: Any, *args: Any, **kwargs: Any) -> None:
        if hasattr(fname, "write"):
            fname.write(PNG_1X1)
        else:
            Path(fname).write_bytes(PNG_1X1)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)


def prepare(folder: Path) -> None:
    """What the repository's root holds for a reader: examples/ and docs/img/."""
    shutil.copytree(ROOT / "examples", folder / "examples")
    (folder / "docs" / "img").mkdir(parents=True)


def has_steps(path: Path) -> bool:
    try:
        return bool(read_steps(path))
    except AssertionError:  # a command the test does not know: the test says which
        return True


@pytest.mark.timeout(DOCUMENT_TIMEOUT_S)
@pytest.mark.parametrize(
    "path", [p for p in DOCUMENTS if has_steps(p)], ids=lambda p: p.relative_to(ROOT).as_posix()
)
def test_every_documented_command_runs_as_written(
    path: Path, tmp_path: Path, environment: dict[str, str]
) -> None:
    steps = read_steps(path)
    reader = Reader(path.relative_to(ROOT).as_posix(), tmp_path, environment)
    prepare(tmp_path)
    try:
        for step in steps:
            reader.run(step)
    finally:
        reader.stop_all()
        print("\n".join(reader.lines))
    assert not reader.failures, "\n".join(reader.failures)


# -- the modes, as the help and the documents list them -------------------------------------

MODE_COMMANDS = {
    "simulate": ["simulate", "--head-motion", "sine:0.1:1"],
    "compare": ["compare"],
    "procedure": ["procedure"],
    "faults": ["faults", "--runs", "1"],
    "run": ["run", "--device", "udp://127.0.0.1:9", "--procedure", "--no-telemetry"],
}
"""Every command with ``--mode``, and what else it needs to get as far as reading it."""
DOCUMENTED_MODES = (
    ("README.md", "`--mode` is `none`", "simulate"),
    ("docs/simulate.md", "- `--mode`:", "simulate"),
    ("docs/procedure.md", "- `--mode`:", "procedure"),
    ("docs/runtime.md", "(`--mode`, `force+dob` by", "run"),
    ("docs/dashboard.md", "The **mode** is any of the cascade's", "simulate"),
    ("docs/sweeps.md", "- `mode`: a compensation mode", "simulate"),
)
"""Where a document lists the modes (or names the default) of a command's ``--mode``: the
paragraph (or list item) starting at the text."""
BACKTICKED_MODE = re.compile(r"`(none|force(?:\+[a-z0-9]+)*)`")


def accepted_modes(command: str, alias: bool = False) -> list[str]:
    """The modes ``headmotion COMMAND`` accepts, as its own refusal of an unknown one lists
    them; without the alias ``best`` (``procedure.recommended_mode``) unless ``alias``."""
    code, _, err = invoke([*MODE_COMMANDS[command], "--mode", "bogus"], ROOT)
    assert code == 2, err
    allowed = re.search(r"\(allowed: ([^)]*)\)", err)
    assert allowed, err
    return [mode for mode in allowed.group(1).split(", ") if alias or mode != "best"]


def paragraph(text: str, anchor: str) -> str:
    """The paragraph or list item of ``text`` that starts with the line holding ``anchor``."""
    at = text.index(anchor)
    start = text.rfind("\n", 0, at) + 1
    end = len(text)
    for stop in ("\n\n", "\n- ", "\n|"):
        found = text.find(stop, at)
        if found != -1:
            end = min(end, found)
    return text[start:end]


def test_every_mode_command_accepts_the_cascades_modes() -> None:
    from headmotion.control.cascade import MODE_LABELS, Mode

    every = list(MODE_LABELS.values())
    compensating = [label for mode, label in MODE_LABELS.items() if mode != Mode.NONE]
    for command in MODE_COMMANDS:
        assert accepted_modes(command) in (every, compensating), command
    modes = {name for name in ("simulate", "compare") if accepted_modes(name) == every}
    assert modes == {"simulate", "compare"}  # the stage held (none) is a mode of a simulation
    # issue 17: --mode best wherever a single mode is run; compare takes several
    best = {name for name in MODE_COMMANDS if "best" in accepted_modes(name, alias=True)}
    assert best == {"simulate", "procedure", "faults", "run"}


def test_the_help_lists_the_modes_the_command_accepts() -> None:
    for command in MODE_COMMANDS:
        option = options_of(command_of([command])[0])["--mode"]
        listed = MODE_TOKEN.findall(option.help or "")
        if listed:  # compare's help says "default: every mode" and lists none
            assert listed == accepted_modes(command), (command, option.help)


def test_the_documents_list_the_modes_the_cli_accepts() -> None:
    for doc, anchor, command in DOCUMENTED_MODES:
        text = paragraph((ROOT / doc).read_text(encoding="utf-8"), anchor)
        listed = list(dict.fromkeys(BACKTICKED_MODE.findall(text)))
        accepted = accepted_modes(command)
        if len(listed) > 1:
            assert sorted(listed) == sorted(accepted), (doc, anchor, listed, accepted)
        default = re.search(r"`([^`]+)`(?:\s+\(default\)|\s+by\s+default)", text)
        if default:
            option = options_of(command_of([command])[0])["--mode"]
            assert default.group(1) == option.default, (doc, anchor, option.default)


def test_every_list_of_modes_in_the_documents_is_checked() -> None:
    """A new paragraph listing modes is added to :data:`DOCUMENTED_MODES` (tables, one mode a
    row, are not lists)."""
    checked = {(doc, anchor) for doc, anchor, _ in DOCUMENTED_MODES}
    for path in DOCUMENTS:
        doc = path.relative_to(ROOT).as_posix()
        text = path.read_text(encoding="utf-8")
        for block in re.split(r"\n\s*\n|\n(?=- )", text):
            if block.lstrip().startswith("|") or "```" in block:
                continue
            if len(set(BACKTICKED_MODE.findall(block))) < 3:
                continue
            if not re.search(r"`--mode`|\*\*mode\*\*|`mode`", block):
                continue
            assert any(d == doc and a in block for d, a in checked), (doc, block[:200])

"""The project lock (lock.py, ``Project.lock``): a second process that would write a project is refused in one line
naming the holder, reading commands go on, a lock file left by a killed process blocks nothing, and one process
takes the lock again without waiting for itself. docs/reliability.md, "One writer at a time"."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import tiny_project
from vmorals_cli.errors import LockedError
from vmorals_cli.project import Project

SRC = Path(__file__).resolve().parents[1] / "src"
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}

#: Holds the lock of the project argv[1] as the command argv[2] and prints its pid (and that of a forked child that
#: outlives it, with argv[3]), then sleeps.
HOLD = """
import os, sys, time
from vmorals_cli.project import Project
with Project(sys.argv[1]).lock(sys.argv[2]):
    child = os.fork() if len(sys.argv) > 3 else -1
    if child == 0:
        time.sleep(60)
        os._exit(0)
    print(os.getpid(), child, flush=True)
    time.sleep(60)
"""

#: Takes the lock of the project argv[1] and lets it go: exit 0, or 3 and the message when it is refused.
PROBE = """
import sys
from vmorals_cli.errors import LockedError
from vmorals_cli.project import Project
try:
    with Project(sys.argv[1]).lock("probe"):
        pass
except LockedError as exc:
    print(exc)
    sys.exit(3)
"""

#: Commands that write the project (each takes the lock) and commands that only read it (none does).
WRITERS = [["collect", "-n", "2"], ["import", "nowhere"], ["mask"], ["train"], ["graph"], ["roa"], ["score"],
           ["run", "--preset", "pendulum"], ["policy", "train", "--env", "pendulum"], ["report"]]
READERS = [["status"], ["status", "--verify"], ["export-dot"], ["run", "--preset", "pendulum", "--dry-run"],
           ["run", "--list"], ["envs"], ["controllers"]]


@contextlib.contextmanager
def holder(root: Path, command: str = "vmorals train", fork: bool = False):
    """A process holding the project lock of ``root``: yields (its Popen, its forked child's pid or -1)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(root), command, *(["fork"] if fork else [])], env=ENV,
                            stdout=subprocess.PIPE, text=True)
    child = -1
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 30)
        line = proc.stdout.readline() if ready else ""
        assert line, "the holder did not take the lock"
        pid, child = (int(x) for x in line.split())
        yield proc, child
    finally:
        for p in (proc.pid, child):
            if p > 0:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p, signal.SIGKILL)
        proc.wait()


def probe(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", PROBE, str(root)], env=ENV, capture_output=True, text=True,
                          timeout=60)


def lock_info(root: Path) -> dict:
    return json.loads(Project(root).path("lock").read_text())


@pytest.fixture(scope="module")
def locked(tmp_path_factory):
    """A tiny real project up to its graph, locked by another process as `vmorals train`: (root, holder pid)."""
    root = tiny_project.build(tmp_path_factory.mktemp("lock") / "proj", upto="graph")
    with holder(root) as (proc, _):
        yield root, proc.pid


@pytest.mark.parametrize("args", WRITERS, ids=lambda a: " ".join(a[:2]))
def test_a_writing_command_on_a_locked_project_is_one_line_naming_the_holder(locked, cli, args):
    root, pid = locked
    before = tiny_project.tree_hash(root)
    res = cli(*args, project_dir=root)
    assert res.exit_code == 1, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert lines[0].startswith(f"error: project {root} is in use by another vmorals process (pid {pid} on host ")
    assert "`vmorals train`, since " in lines[0] and " UTC); wait for it to finish" in lines[0]
    assert lines[0].endswith(f"or if that process is gone delete {root / '.vmorals.lock'}")
    assert tiny_project.tree_hash(root) == before  # nothing written, the holder's lock file untouched


def test_the_refusal_of_a_real_vmorals_process_is_one_line_on_stderr(locked):
    root, pid = locked
    res = subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(root), "train"], env=ENV,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and res.stdout == ""
    assert res.stderr.count("\n") == 1 and f"is in use by another vmorals process (pid {pid} " in res.stderr


@pytest.mark.parametrize("args", READERS, ids=" ".join)
def test_a_reading_command_works_while_the_project_is_locked(locked, cli, args):
    root, _ = locked
    res = cli(*args, project_dir=root)
    assert res.exit_code == 0, res.output
    assert "in use" not in res.output
    if args == ["export-dot"]:
        assert "digraph MorseGraph {" in res.output


@pytest.mark.parametrize("args", WRITERS + READERS, ids=" ".join)
def test_exactly_the_writing_commands_take_the_lock_named_after_the_command(cli, monkeypatch, args):
    """Each writing command takes the lock once, as `vmorals <its command>`; no reading command takes it."""
    taken = []

    def lock(self, command):
        taken.append(command)
        raise LockedError("locked for the test")

    monkeypatch.setattr(Project, "lock", lock)
    res = cli(*args)
    writes = args in WRITERS
    assert taken == ([f"vmorals {' '.join(args[:2] if args[0] == 'policy' else args[:1])}"] if writes else [])
    assert ("locked for the test" in res.output) == writes


@pytest.mark.parametrize("fork", [False, True], ids=["holder", "holder with a forked child alive"])
def test_a_lock_file_left_by_a_killed_holder_blocks_nothing(tmp_path, fork):
    """SIGKILL of the holder: its lock file stays, with its details, and the next process takes the lock (a child
    it forked, still running, holds no lock: it closed its copy of the descriptor)."""
    root = tmp_path / "p"
    with holder(root, fork=fork) as (proc, child):
        refused = probe(root)
        assert refused.returncode == 3 and f"(pid {proc.pid} on host " in refused.stdout, refused.stderr
        proc.kill()
        assert proc.wait() == -signal.SIGKILL
        if fork:
            os.kill(child, 0)  # still running
        assert lock_info(root)["pid"] == proc.pid  # left behind by the killed process
        with Project(root).lock("vmorals mask"):
            assert lock_info(root)["pid"] == os.getpid() and lock_info(root)["command"] == "vmorals mask"
            assert probe(root).returncode == 3
        assert not Project(root).path("lock").exists()
        assert probe(root).returncode == 0


def test_a_killed_vmorals_command_leaves_a_lock_file_the_next_run_takes(tmp_path, cli):
    root = tmp_path / "p"
    args = ["collect", "-n", "3", "--steps", "4", "--size", "16", "--workers", "1", "--no-progress"]
    killed = subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(root), *args],
                            env={**ENV, "VMORALS_KILL_AT": "collect:1"}, capture_output=True, text=True, timeout=120)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert lock_info(root)["command"] == "vmorals collect"
    res = cli(*args, project_dir=root)
    assert res.exit_code == 0, res.output
    assert not Project(root).path("lock").exists()  # let go at the end of the command


def test_the_lock_is_reentrant_in_one_process_and_let_go_by_the_outermost(tmp_path, cli):
    proj = Project(tmp_path / "new" / "p")
    with proj.lock("vmorals run"):
        with Project(proj.root).lock("vmorals train"):  # another Project of the same folder, as a stage would make
            res = cli("mask", project_dir=proj.root)  # a command in this process takes it again, without waiting
            assert res.exit_code == 1 and "no trajectories" in res.output and "in use" not in res.output
        assert lock_info(proj.root)["command"] == "vmorals run"
        refused = probe(proj.root)  # the inner ones let go, the outermost still holds it
        assert refused.returncode == 3 and f"(pid {os.getpid()} on host " in refused.stdout
        assert "`vmorals run`" in refused.stdout
    assert probe(proj.root).returncode == 0
    assert not (tmp_path / "new").exists()  # the folders the lock made, left empty, are gone again

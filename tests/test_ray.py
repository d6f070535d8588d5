"""`collect --backend ray` (issue 16): the same files as local workers, resume, a lost worker retried, bad input.

One local Ray of 2 CPUs serves the module (a ``ray.init`` costs seconds); collect finds it connected and uses it.
The cases that need a process with no Ray in it (joining a cluster at --address) run `vmorals` in a subprocess.
Skipped where Ray is not installed (`make test` installs it: pip install 'vmorals-cli[ray]').
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
from test_collect import cli, one_line_error

from vmorals_cli.fileio import TEMP_RE, file_hash
from vmorals_cli.project import Project

N = 4
SMALL = ["--env", "pendulum", "-n", str(N), "--steps", "6", "--size", "16", "--no-progress"]
RAY = ["--backend", "ray", "--workers", "2"]


def hashes(root: Path) -> dict[str, str]:
    """file name -> sha256 of every trajectory file of the project."""
    return {p.name: file_hash(p) for p in sorted((root / "data").glob("traj_*.npz"))}


def leftovers(root: Path) -> list[str]:
    return [str(p) for p in root.rglob("*") if p.is_file() and TEMP_RE.match(p.name)]


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, str]:
    """The hashes of an uninterrupted `--workers 2` collect."""
    root = tmp_path_factory.mktemp("reference")
    res = cli("-p", root, "collect", *SMALL, "--workers", "2")
    assert res.exit_code == 0, res.output
    assert len(hashes(root)) == N
    return hashes(root)


def _cpus_back(ray, timeout_s: float = 60.0) -> bool:
    """Whether the cluster's 2 CPUs are free again (the run's actors ended) within ``timeout_s`` (generous: on a
    loaded 2-core machine Ray can take seconds to reap a killed actor; the test is that they end, not how fast)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if ray.available_resources().get("CPU", 0) >= 2:
            return True
        time.sleep(0.2)
    return False


# ------------------------------------------------------------------------------------------ the same data
def test_ray_writes_the_files_of_workers_2(ray_local, reference, tmp_path):
    res = cli("-p", tmp_path, "collect", *SMALL, *RAY)
    assert res.exit_code == 0, res.output
    assert hashes(tmp_path) == reference  # byte for byte: the driver writes what the actors made
    rec = Project(tmp_path).record("data")
    assert rec["params"]["backend"] == "ray" and rec["figures"]["collected"] == N
    assert _cpus_back(ray_local)
    # the backend is not part of the dataset: a local collect into it resumes everything, refuses nothing
    res = cli("-p", tmp_path, "collect", *SMALL, "--workers", "2")
    assert res.exit_code == 0, res.output
    assert f"resuming: {N} of {N}" in res.output and hashes(tmp_path) == reference


def test_more_workers_than_cpus_do_not_hold_trajectories_back(ray_local, reference, tmp_path):
    res = cli("-p", tmp_path, "collect", *SMALL, "--backend", "ray", "--workers", "4")  # 4 actors, 2 CPUs
    assert res.exit_code == 0, res.output
    assert hashes(tmp_path) == reference
    assert _cpus_back(ray_local)


def test_ray_executor_yields_results_and_raises_a_workers_error_as_itself(ray_local):
    from vmorals_cli.executors import make_executor
    from vmorals_cli.executors_ray import RayExecutor

    with make_executor(2, "ray") as ex:
        assert isinstance(ex, RayExecutor) and not ex.shared_files
        assert sorted(ex.map_unordered(None, (), abs, [-1, -2, -3, 4, -5])) == [1, 2, 3, 4, 5]
        with pytest.raises(ValueError, match="invalid literal"):  # not a RayTaskError: the worker's own error
            list(ex.map_unordered(None, (), int, ["1", "x"]))
    assert ray_local.is_initialized()  # a Ray it did not start is left running
    assert _cpus_back(ray_local)


# ------------------------------------------------------------------------------------- resume, lost workers
def test_ray_resumes_an_interrupted_collect(ray_local, reference, tmp_path):
    import contextlib

    from vmorals_cli.callbacks import Callbacks, Task
    from vmorals_cli.collect import CollectConfig, run

    class StopAfter2(Callbacks):  # Ctrl-C after the second trajectory is written
        def task(self, description, total, **fields):
            class T(Task):
                done = 0

                def advance(self, n=1, **f):
                    T.done += n
                    if T.done == 2:
                        raise KeyboardInterrupt

            return contextlib.nullcontext(T())

    cfg = CollectConfig(env="pendulum", n=N, steps=6, size=16, backend="ray", workers=2)
    with pytest.raises(KeyboardInterrupt):
        run(Project(tmp_path), cfg, StopAfter2())
    kept = hashes(tmp_path)
    assert len(kept) == 2 and all(reference[k] == v for k, v in kept.items()) and leftovers(tmp_path) == []
    assert _cpus_back(ray_local)  # the interrupted run's actors were ended
    res = cli("-p", tmp_path, "collect", *SMALL, *RAY)
    assert res.exit_code == 0, res.output
    assert f"resuming: 2 of {N}" in res.output and hashes(tmp_path) == reference


def test_ray_retries_the_trajectory_of_a_worker_killed_mid_trajectory(ray_local, reference, tmp_path, monkeypatch):
    marker = tmp_path / "killed"
    # the first actor to reach its 9th control step (in its second trajectory of 6 steps) is killed with SIGKILL,
    # once: the actor Ray restarts in its place goes on
    monkeypatch.setenv("VMORALS_KILL_AT", "rollout:9")
    monkeypatch.setenv("VMORALS_KILL_ONCE", str(marker))
    proj = tmp_path / "proj"
    res = cli("-p", proj, "collect", *SMALL, *RAY)
    assert res.exit_code == 0, res.output
    assert marker.exists()  # a worker did die
    assert hashes(proj) == reference and leftovers(proj) == []
    assert _cpus_back(ray_local)


def test_ray_gives_up_on_a_worker_that_always_dies(ray_local, tmp_path, monkeypatch):
    from vmorals_cli.executors_ray import RETRIES

    monkeypatch.setenv("VMORALS_KILL_AT", "rollout:3")  # every actor, every time it starts
    res = cli("-p", tmp_path, "collect", *SMALL, "--backend", "ray", "--workers", "1")
    out = one_line_error(res, 1)
    assert f"a Ray worker was lost {RETRIES + 1} times" in out
    assert hashes(tmp_path) == {} and leftovers(tmp_path) == []  # nothing half-written
    assert _cpus_back(ray_local)


# ------------------------------------------------------------------------- import --format states on Ray
IMPORT = ["--env", "pendulum", "--size", "16"]


@pytest.fixture(scope="module")
def state_source(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """4 pendulum state files of 5 rows, and the hashes of their `import --workers 1`."""
    from test_import import make_state_dataset

    src = tmp_path_factory.mktemp("states") / "src"
    make_state_dataset(src, n=N, rows=5)
    root = tmp_path_factory.mktemp("import-reference")
    res = cli("-p", root, "import", src, *IMPORT)
    assert res.exit_code == 0, res.output
    assert len(hashes(root)) == N
    return src, hashes(root)


def test_ray_import_writes_the_files_of_workers_1_and_resumes_a_deleted_one(ray_local, state_source, tmp_path):
    src, reference = state_source
    res = cli("-p", tmp_path, "import", src, *IMPORT, *RAY)
    assert res.exit_code == 0, res.output
    assert hashes(tmp_path) == reference  # byte for byte: the driver writes what the actors rendered
    rec = Project(tmp_path).record("data")
    assert rec["params"]["backend"] == "ray" and rec["figures"]["imported"] == N
    assert _cpus_back(ray_local)
    Project(tmp_path).traj_path(1).unlink()
    res = cli("-p", tmp_path, "import", src, *IMPORT, *RAY)
    assert res.exit_code == 0, res.output
    fig = Project(tmp_path).record("data")["figures"]
    assert (fig["imported"], fig["skipped"]) == (1, N - 1) and hashes(tmp_path) == reference
    assert _cpus_back(ray_local)


def test_ray_import_retries_the_trajectory_of_a_worker_killed_mid_render(ray_local, state_source, tmp_path,
                                                                        monkeypatch):
    src, reference = state_source
    marker = tmp_path / "killed"
    # the first actor to render its 7th row (in its second trajectory of 5 rows) is killed, once
    monkeypatch.setenv("VMORALS_KILL_AT", "import.render:7")
    monkeypatch.setenv("VMORALS_KILL_ONCE", str(marker))
    proj = tmp_path / "proj"
    res = cli("-p", proj, "import", src, *IMPORT, *RAY)
    assert res.exit_code == 0, res.output
    assert marker.exists()  # a worker did die
    assert hashes(proj) == reference and leftovers(proj) == []
    assert _cpus_back(ray_local)


# ----------------------------------------------------------------------------------------------- bad input
def _command(command: str, tmp_path: Path) -> list:
    """collect's small dataset, or the import of a small folder of state files (made here)."""
    if command == "collect":
        return ["collect", *SMALL]
    from test_import import make_state_dataset

    make_state_dataset(tmp_path / "src", n=2, rows=3)
    return ["import", tmp_path / "src", *IMPORT]


@pytest.mark.parametrize("command", ["collect", "import"])
def test_ray_not_installed_is_one_line_with_the_pip_command(tmp_path, monkeypatch, command):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails
    out = one_line_error(cli("-p", tmp_path / "p", *_command(command, tmp_path), "--backend", "ray"), 2)
    assert "pip install 'vmorals-cli[ray]'" in out
    assert not tmp_path.joinpath("p", "data").exists()


@pytest.mark.parametrize("command", ["collect", "import"])
@pytest.mark.parametrize("args, expected", [
    (["--address", "127.0.0.1:6379"], "pass --backend ray with it"),
    (["--backend", "ray", "--address", "nowhere"], "must look like HOST:PORT"),
    (["--backend", "ray", "--address", "ray://head"], "must look like HOST:PORT"),
    (["--backend", "spark"], "--backend must be one of local, ray"),
])
def test_bad_backend_options_are_one_line(tmp_path, command, args, expected):
    assert expected in one_line_error(cli("-p", tmp_path / "p", *_command(command, tmp_path), *args), 2)
    assert not tmp_path.joinpath("p", "data").exists()


@pytest.mark.parametrize("address", ["ray://head.example:10001", "ray://10.0.0.5:10001", "ray://[::1]:10001",
                                     "head:6379", "auto"])
def test_check_address_takes_ray_client_addresses(address):
    from vmorals_cli.executors_ray import check_address

    check_address(address)  # no error: the forms --address documents


def _vmorals(project: Path, *args: str, timeout_s: float) -> tuple[subprocess.CompletedProcess, float]:
    env = {**os.environ, "VMORALS_RAY_TIMEOUT_S": "3"}
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(project), *args], env=env,
                          capture_output=True, text=True, timeout=timeout_s)
    return proc, time.monotonic() - t0


def _error_lines(proc: subprocess.CompletedProcess) -> list[str]:
    return [ln for ln in (proc.stdout + proc.stderr).splitlines() if ln.strip()]


def test_unreachable_address_is_one_line_within_the_timeout(tmp_path):
    pytest.importorskip("ray")
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc, took = _vmorals(tmp_path, "collect", *SMALL, "--backend", "ray", "--address", f"127.0.0.1:{port}",
                          timeout_s=60)
    lines = _error_lines(proc)
    assert proc.returncode == 1 and len(lines) == 1 and "cannot reach a Ray cluster" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and not tmp_path.joinpath("data").exists()
    assert took < 30


def _serve(server: socket.socket, reply: bytes, stop: threading.Event) -> None:
    """Take connections, send ``reply`` on each, then say nothing more (until ``stop``)."""
    server.settimeout(0.2)
    conns = []
    while not stop.is_set():
        try:
            conn, _ = server.accept()
        except OSError:
            continue
        conns.append(conn)
        if reply:
            conn.sendall(reply)
    for conn in conns:
        conn.close()


@pytest.mark.parametrize("reply", [b"", b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"], ids=["silent", "http2-then-silent"])
def test_an_address_that_is_not_ray_is_one_line_within_the_timeout(tmp_path, reply):
    """Something listens at the address: it never answers (the probe waits 3 s), or it answers like an HTTP/2 server
    and then never again (ray.init waits, bounded at 3 s)."""
    pytest.importorskip("ray")
    stop = threading.Event()
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        thread = threading.Thread(target=_serve, args=(server, reply, stop), daemon=True)
        thread.start()
        try:
            proc, took = _vmorals(tmp_path, "collect", *SMALL, "--backend", "ray", "--address",
                                  f"127.0.0.1:{port}", timeout_s=90)
        finally:
            stop.set()
            thread.join()
    lines = _error_lines(proc)
    assert proc.returncode == 1 and len(lines) == 1 and "no Ray cluster answer" in lines[0], proc.stdout + proc.stderr
    assert "within 3 s" in lines[0] and "Traceback" not in proc.stderr and not tmp_path.joinpath("data").exists()
    assert took < 40


HEAD = """
import logging, sys, ray
ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
print(ray.get_runtime_context().gcs_address, flush=True)
sys.stdin.read()  # until the test closes it
ray.shutdown()
"""


@pytest.mark.slow
def test_ray_joins_a_running_cluster_at_its_address(reference, tmp_path):
    """A Ray head in another process (as `ray start --head` would be), joined with --address HOST:PORT."""
    pytest.importorskip("ray")
    head = subprocess.Popen([sys.executable, "-c", HEAD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        address = head.stdout.readline().strip()
        assert address, "the head did not start"
        proc, _ = _vmorals(tmp_path, "collect", *SMALL, "--backend", "ray", "--workers", "2", "--address", address,
                           timeout_s=180)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert hashes(tmp_path) == reference
    finally:
        head.stdin.close()
        head.wait(timeout=60)


def test_a_connect_left_running_logs_nothing_after_the_one_line_error():
    """When the join times out, the connect thread goes on and Ray's C++ client logs its retries to file descriptor
    2 seconds later (under load after the error line: "Failed to connect to GCS ... within 5 seconds"). The held
    descriptor stays on its file for the rest of the process; Python's stderr (the error line) reaches the console."""
    code = (
        "import os, sys\n"
        "from vmorals_cli.executors_ray import _stderr_held\n"
        "with _stderr_held() as held:\n"
        "    os.write(2, b'during the hold\\n')\n"
        "    held.keep()\n"
        "os.write(2, b'C++ log after the hold\\n')\n"
        "print('error: the one line', file=sys.stderr)\n"
        "with _stderr_held() as held:\n"
        "    pass\n"
        "print('a later hold restores', file=sys.stderr)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == ["error: the one line", "a later hold restores"]

"""Kill points: every stage killed with SIGKILL at a known moment, then run again.

Each case copies a project state made beforehand (nothing, after collect, after mask, ...), runs one command in a
subprocess with ``VMORALS_KILL_AT=<point>:<k>`` (the test hook ``fileio.kill_point``: the k-th time the process
passes that point it sends itself SIGKILL, as ``kill -9`` would), checks that the kill left the recorded stages as
they were (``status --verify``: nothing else damaged), then runs the same command again (in this process) and
checks: it finishes, its outputs are identical to those of an uninterrupted run (content hashes; the manifest and
timing fields aside), no temporary file or unfinished folder is left, and ``status --verify`` is clean.
docs/reliability.md lists the cases.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from vmorals_cli.cli.app import app
from vmorals_cli.fileio import TEMP_RE
from vmorals_cli.project import Project

runner = CliRunner()

COLLECT = ["collect", "-n", "8", "--steps", "16", "--size", "32", "--no-progress"]
MASK = ["mask", "--size", "16", "--no-progress"]
MASK8 = ["mask", "--size", "8", "--no-progress"]
TRAIN = ["train", "--epochs", "2", "--history", "2", "--threads", "1", "--width", "4", "--hidden", "16"]
GRAPH = ["graph", "--subdiv", "3", "--steps", "2"]
RUN = ["run", "--preset", "pendulum", "--latent-dim", "2",
       "--set", "collect.n=8", "--set", "collect.steps=16", "--set", "collect.size=32", "--set", "collect.workers=1",
       "--set", "mask.size=16", "--set", "train.epochs=2", "--set", "train.history=2", "--set", "train.width=4",
       "--set", "train.hidden=16", "--set", "graph.subdiv=3", "--set", "graph.steps=2",
       "--set", "graph.select_subdiv=3,2", "--set", "graph.select_steps=1,2"]

#: record and file fields that hold times, rates or the machine: not part of what a stage makes
TIMING = {"timings_s", "seconds", "duration_s", "started", "ended", "pairs_per_s", "frames_per_s", "host",
          "versions", "time_s"}


def cli(project: Path, *args: str) -> None:
    res = runner.invoke(app, ["-p", str(project), *args])
    assert res.exit_code == 0, res.output


def killed(project: Path, point: str, *args: str) -> None:
    """Run ``vmorals -p project ARGS`` in a subprocess that kills itself at ``point`` ("name:k")."""
    env = {**os.environ, "VMORALS_KILL_AT": point, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(project), *args], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, f"not killed at {point} (exit {proc.returncode}): {proc.stderr[-500:]}"


# ------------------------------------------------------------------------------------------------ comparing
def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in TIMING}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            for k in sorted(z.files):
                a = z[k]
                h.update(f"{k}{a.dtype}{a.shape}".encode())
                h.update(np.ascontiguousarray(a).tobytes())
    elif path.suffix == ".json":
        h.update(json.dumps(_strip(json.loads(path.read_text())), sort_keys=True).encode())
    elif path.suffix == ".pt":
        import torch

        from vmorals_cli.artifacts import load_checkpoint

        def walk(o, pre=""):
            if isinstance(o, torch.Tensor):
                h.update(pre.encode() + o.detach().cpu().numpy().tobytes())
            elif isinstance(o, np.ndarray):
                h.update(pre.encode() + o.tobytes())
            elif isinstance(o, dict):
                for k in sorted(o, key=str):
                    if k not in TIMING:
                        walk(o[k], f"{pre}/{k}")
            elif isinstance(o, (list, tuple)):
                for i, v in enumerate(o):
                    walk(v, f"{pre}/{i}")
            else:
                h.update(f"{pre}={o!r}".encode())

        walk(load_checkpoint(path))
    elif path.suffix == ".csv":
        rows = [line.split(",") for line in path.read_text().splitlines()]
        keep = [i for i, c in enumerate(rows[0]) if c not in TIMING] if rows else []
        for row in rows:
            h.update(",".join(row[i] for i in keep if i < len(row)).encode())
    else:
        h.update(path.read_bytes())
    return h.hexdigest()


#: files that describe the run rather than hold its results: the manifest (times, hosts) and the HTML report
#: (the project's path, the manifest's rates)
NOT_RESULTS = {"manifest.json", "report.html"}


def content(root: Path) -> dict[str, str]:
    """{relative path: content digest} of every project file but the manifest and the report."""
    return {str(p.relative_to(root)): _digest(p) for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in NOT_RESULTS}


def leftovers(root: Path) -> list[str]:
    """Temporary files of killed writes and folders of unfinished runs."""
    out = [str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and TEMP_RE.match(p.name)]
    return out + [name for name in ("masks.new", "masks.old", "data.new", "data.old") if (root / name).exists()]


def problems(root: Path, skip: str | None = None) -> dict[str, list[str]]:
    """status --verify's problems per stage (``skip``: the stage that was killed, which may say what to rerun)."""
    return {r["stage"]: r["problems"] for r in Project(root).status(verify=True)
            if r["problems"] and r["stage"] != skip}


def states(root: Path) -> dict[str, str]:
    return {r["stage"]: r["state"] for r in Project(root).status() if r["state"] != "missing"}


# ------------------------------------------------------------------------------------------------ fixtures
def _frames_source(folder: Path) -> None:
    """Six trajectories of PNG frames (a box moving left or right) and their labels."""
    import cv2

    folder.mkdir(parents=True)
    lines = []
    for i in range(6):
        label = i % 2
        d = folder / f"run_{i}"
        d.mkdir()
        for t in range(10):
            img = np.zeros((32, 32, 3), np.uint8)
            x = 8 + (t if label else -t // 2) + i
            img[10:20, max(0, x) : max(0, x) + 6] = (255, 140, 25)
            cv2.imwrite(str(d / f"frame_{t:03d}.png"), img)
        lines.append(f"run_{i},{label}")
    (folder / "labels.csv").write_text("name,label\n" + "\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Project states made without interruption: {name: folder}; each later one continues the one before."""
    base = tmp_path_factory.mktemp("made")
    out = {"empty": base / "empty"}
    out["empty"].mkdir()
    steps = [("collected", COLLECT), ("masked", MASK), ("trained", TRAIN), ("graphed", GRAPH), ("roa", ["roa"])]
    prev = out["empty"]
    for name, args in steps:
        out[name] = base / name
        shutil.copytree(prev, out[name])
        cli(out[name], *args)
        prev = out[name]
    out["masked8"] = base / "masked8"  # the masks of other parameters, made over the masked state
    shutil.copytree(out["masked"], out["masked8"])
    cli(out["masked8"], *MASK8)
    out["source"] = base / "source"
    _frames_source(out["source"])
    out["imported"] = base / "imported"
    cli(out["imported"], "import", str(out["source"]))
    out["run"] = base / "run"
    cli(out["run"], *RUN)
    return out


def _case(made, tmp_path, start, point, args, expect, rerun=None):
    """Copy state ``start``, run ``args`` killed at ``point``, check, run ``rerun`` (default: the same args), compare
    with state ``expect``."""
    proj = tmp_path / "p"
    shutil.copytree(made[start], proj)
    before = states(proj)
    killed(proj, point, *args)
    stage = {"collect": "data", "import": "data", "mask": "mask", "train": "train:vmorals", "graph": "graph:vmorals",
             "roa": "roa:vmorals", "run": None}[args[0]]
    if stage:  # the kill damaged no other stage's recorded files, nor their states
        assert problems(proj, skip=stage) == {}
        assert {k: v for k, v in states(proj).items() if k != stage} == {k: v for k, v in before.items() if k != stage}
    runner_args = rerun or args
    cli(proj, *runner_args)
    assert leftovers(proj) == []
    assert problems(proj) == {}
    assert "stale" not in states(proj).values()
    got, want = content(proj), content(made[expect])
    assert got == want, sorted(k for k in set(got) | set(want) if got.get(k) != want.get(k))
    return proj


CASES = [
    # name, start state, kill point, command, expected state
    ("collect after 3 trajectories", "empty", "collect:3", COLLECT, "collected"),
    ("collect inside the write of trajectory 3", "empty", "write:4", COLLECT, "collected"),
    ("collect inside the manifest write", "empty", "write:10", COLLECT, "collected"),
    ("collect --workers 2 after 2 trajectories", "empty", "collect:2", [*COLLECT, "--workers", "2"], "collected"),
    ("mask after 3 trajectories", "collected", "mask:3", MASK, "masked"),
    ("mask --size 8 over masks of size 16, after 3", "masked", "mask:3", MASK8, "masked8"),
    ("mask --size 8 between the renames of the swap", "masked", "swap:1", MASK8, "masked8"),
    ("train inside epoch 2", "masked", "train.batch:3", TRAIN, "trained"),
    ("train after the checkpoint of epoch 1", "masked", "train.epoch:1", TRAIN, "trained"),
    ("train inside the first checkpoint write", "masked", "write:2", TRAIN, "trained"),
    ("graph between graph.npz and morse_graph.json", "trained", "write:2", GRAPH, "graphed"),
    ("roa inside its first write", "graphed", "write:1", ["roa"], "roa"),
    ("run after collect and mask", "empty", "stage:2", RUN, "run"),
    ("run inside train, after epoch 1", "empty", "train.epoch:1", RUN, "run"),
]


@pytest.mark.parametrize("name,start,point,args,expect", CASES, ids=[c[0] for c in CASES])
def test_kill_then_rerun_gives_the_uninterrupted_result(made, tmp_path, name, start, point, args, expect):
    _case(made, tmp_path, start, point, args, expect)


def test_a_killed_mask_of_other_parameters_leaves_the_previous_masks(made, tmp_path):
    proj = tmp_path / "p"
    shutil.copytree(made["masked"], proj)
    killed(proj, "mask:3", *MASK8)
    masks = {k: v for k, v in content(proj).items() if k.startswith("masks/")}
    assert masks == {k: v for k, v in content(made["masked"]).items() if k.startswith("masks/")}
    assert problems(proj) == {} and states(proj)["mask"] == "done"
    # train reads the masks the manifest describes (16 px), not a partial new set
    cli(proj, *TRAIN)
    assert Project(proj).record("train:vmorals")["figures"]["epochs"] == 2


@pytest.mark.parametrize("start,point", [("empty", "import:2"), ("empty", "write:3"), ("collected", "import:2")],
                         ids=["after 2 trajectories", "inside the third write", "--force over a collected dataset"])
def test_kill_import_then_rerun(made, tmp_path, start, point):
    proj = tmp_path / "p"
    shutil.copytree(made[start], proj)
    args = ["import", str(made["source"]), "--force"]
    killed(proj, point, *args)
    # a replaced dataset stays whole until the new one is: the collected one is still there, as recorded
    assert content(proj).items() >= {k: v for k, v in content(made[start]).items()}.items()
    assert problems(proj) == {}
    cli(proj, *args)
    assert leftovers(proj) == [] and problems(proj) == {}
    assert content(proj) == content(made["imported"])


def test_two_runs_of_the_default_path_are_identical(made, tmp_path):
    """`vmorals run` (the presets train on one thread) makes the same files twice (item 12 of issue 13)."""
    proj = tmp_path / "again"
    cli(proj, *RUN)
    assert content(proj) == content(made["run"])


def test_workers_die_with_a_killed_collect(tmp_path):
    """After kill -9 of `collect --workers 2` no worker goes on: no file of data/ changes afterwards."""
    proj = tmp_path / "p"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-m", "vmorals_cli", "-p", str(proj), "collect", "-n", "8", "--steps",
                             "600", "--size", "32", "--workers", "2", "--no-progress"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    import time

    def children(pid: int) -> set[int]:
        out = set()
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.add(int(stat.parent.name))
        return out | {g for c in out for g in children(c)} if out else out

    try:
        deadline = time.time() + 120
        while not list((proj / "data").glob("traj_*.npz")) and time.time() < deadline:
            time.sleep(0.02)
        workers = children(proc.pid)
        assert len(workers) >= 2  # the forkserver (or resource tracker) and its workers
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()

    def snapshot() -> dict[str, tuple[int, int]]:
        return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in (proj / "data").iterdir()}

    time.sleep(0.3)
    first = snapshot()
    time.sleep(1.5)
    assert snapshot() == first
    def alive() -> list[int]:
        out = []
        for w in workers:
            try:
                if Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X"):
                    out.append(w)
            except OSError:  # gone
                pass
        return out

    # a worker notices its parent's death at its next step; on a loaded machine that can take a few seconds
    deadline = time.time() + 20
    while alive() and time.time() < deadline:
        time.sleep(0.2)
    assert alive() == []
    assert snapshot() == first


# ------------------------------------------------------------------------------------- issue 35
def _run(project: Path, *args: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """``vmorals -p project ARGS`` in a subprocess (MUJOCO_GL kept; ``env`` added), bounded by ``timeout``."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **(env or {})}
    return subprocess.run([sys.executable, "-m", "vmorals_cli", "-p", str(project), *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def _one_error(proc: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert "Traceback" not in proc.stderr and len(errors) == 1, proc.stderr[-2000:]
    return errors[0]


def test_a_killed_collect_worker_is_one_line_at_once_and_the_rerun_resumes(made, tmp_path):
    """A local worker killed mid-rollout (issue 35, item 4): the pool used to wait for its task forever, holding
    the lock. Now one line within seconds, exit 1, the lock free; the same command resumes to the uninterrupted
    data."""
    import time

    proj = tmp_path / "p"
    t0 = time.monotonic()
    proc = _run(proj, *COLLECT, "--workers", "2",
                env={"VMORALS_KILL_AT": "rollout:9", "VMORALS_KILL_ONCE": str(tmp_path / "once")}, timeout=90)
    assert proc.returncode == 1 and time.monotonic() - t0 < 60
    assert "a worker process died" in _one_error(proc)
    assert (tmp_path / "once").exists()
    cli(proj, *COLLECT, "--workers", "2")  # the lock was released; it resumes
    assert leftovers(proj) == [] and problems(proj) == {}
    assert content(proj) == content(made["collected"])


def test_a_killed_import_worker_is_one_line_at_once_and_the_rerun_resumes(tmp_path):
    from test_import import make_state_dataset

    src = tmp_path / "src"
    make_state_dataset(src, n=4, rows=5)
    args = ["import", str(src), "--env", "pendulum", "--size", "16", "--workers", "2"]
    ref = tmp_path / "ref"
    cli(ref, *args[:-2])
    proj = tmp_path / "p"
    proc = _run(proj, *args, env={"VMORALS_KILL_AT": "import.render:3", "VMORALS_KILL_ONCE": str(tmp_path / "once")},
                timeout=90)
    assert proc.returncode == 1 and "a worker process died" in _one_error(proc)
    cli(proj, *args)
    assert problems(proj) == {} and content(proj) == content(ref)


#: Module --success functions of the user's: one that fails on the third trajectory it sees (trajectory 0 is
#: tried alone first), one that calls sys.exit.
PREDICATES = '''
CALLS = [0]
def late(trajectory):
    CALLS[0] += 1
    if CALLS[0] >= 3:
        raise ValueError("late failure")
    return True
def leave(state):
    import sys
    sys.exit(3)
'''


@pytest.mark.parametrize("extra", [["--success", "preds35:late"], ["--controller-option", "cutoff=nan"]],
                         ids=["a predicate failing on a later trajectory", "cutoff=nan"])
def test_a_failing_collect_force_keeps_the_old_dataset(made, tmp_path, extra):
    """`collect --force` of another dataset that fails after it began (issue 35, item 2): the old dataset and its
    record stay whole (the new one was built in data.new/), one line names the trajectory."""
    (tmp_path / "preds35.py").write_text(PREDICATES)
    proj = tmp_path / "p"
    shutil.copytree(made["collected"], proj)
    before = content(proj)
    proc = _run(proj, *COLLECT, "--force", "--seed", "4", *extra, env={"PYTHONPATH": f"{tmp_path}:{os.environ.get('PYTHONPATH', '')}"})
    line = _one_error(proc)
    assert proc.returncode in (1, 2), proc.stderr
    assert ("trajectory 2" in line and "late failure" in line) or "cutoff must be a finite number" in line, line
    kept = {k: v for k, v in content(proj).items() if not k.startswith("data.new/")}  # resumable, not live
    assert kept == before and problems(proj) == {}


def test_a_predicate_calling_sys_exit_is_one_line(tmp_path):
    (tmp_path / "preds35.py").write_text(PREDICATES)
    proc = _run(tmp_path / "p", *COLLECT, "--success", "preds35:leave",
                env={"PYTHONPATH": f"{tmp_path}:{os.environ.get('PYTHONPATH', '')}"})
    assert proc.returncode == 1 and "SystemExit" in _one_error(proc) and "trajectory 0" in _one_error(proc)
    assert not list((tmp_path / "p").rglob("traj_*.npz"))


GYM = ["collect", "--env", "gym:InvertedPendulum-v5", "--controller", "random", "--success", "alive", "-n", "6",
       "--steps", "20", "--size", "16", "--no-progress"]


def _bytes(project: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((project / "data").glob("traj_*.npz"))}


@pytest.mark.parametrize("seg", [[], ["--no-segmentation"]], ids=["segmentation", "no segmentation"])
def test_a_resumed_or_parallel_gym_collect_is_byte_identical(tmp_path, seg):
    """gymnasium points its free camera where the geoms are when its viewer is made (issue 35, item 3): the frames
    depended on the first trajectory a process rendered. A resumed collect and --workers 2 now make the same bytes."""
    ref, resumed, parallel = tmp_path / "ref", tmp_path / "resumed", tmp_path / "parallel"
    cli(ref, *GYM, *seg)
    killed(resumed, "collect:2", *GYM, *seg)
    cli(resumed, *GYM, *seg)
    cli(parallel, *GYM, *seg, "--workers", "2")
    assert len(_bytes(ref)) == 6
    assert _bytes(resumed) == _bytes(ref)
    assert _bytes(parallel) == _bytes(ref)

"""Graph + roa stage functions vs a bare batched LD^R evaluation vs CMGDB, on all-valid 2D 1024^2 / 3D 128^3 grids.

Each part runs in its own subprocess so that its peak memory (ru_maxrss) is its own; the bare evaluation and the
graph + roa run alternate ``--repeat`` times and the fastest of each is kept (the ratio compares the two measured
side by side; on a shared machine the slowest runs are mostly other load). LD is a small random tanh MLP (seeded), or
the trained one of a project (`--project DIR [--model NAME]`).

"graph + roa" is what the graph stage computes for the configured graph (`graph.build`: vertices, evaluate,
lipschitz, edges, morse) plus the Conley index test the stage runs after it (`conley`: the Betti numbers and exit
cells of every Morse set) plus the basin search of roa (`roa`: `morse.basins` of the attractors). Usage:
    python benchmarks/bench_graph.py [--steps 4,12] [--repeat 3] [--only 2d|3d] [--cmgdb-max-s 300] [--threads 2]
(`--cmgdb-max-s 0` skips CMGDB; `--threads`: torch's threads for LD, default 2; numpy's steps run on one).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np

CASES = {"2d": (2, 10), "3d": (3, 7)}  # dim, K (2^K cells per axis)
STEPS = ("vertices", "evaluate", "lipschitz", "edges", "morse", "conley", "roa")


def _dynamics(dim: int, project: str | None, model: str, threads: int = 2):
    import torch

    torch.set_num_threads(threads)
    if project:
        from vmorals_cli.project import Project
        from vmorals_cli.artifacts import load_latent_dynamics

        return load_latent_dynamics(Project(project), model, "cpu")
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(dim, 32), torch.nn.Tanh(), torch.nn.Linear(32, 32), torch.nn.Tanh(),
                               torch.nn.Linear(32, dim), torch.nn.Tanh()).eval()


def part(name: str, dim: int, k: int, steps: int, project: str | None, model: str, threads: int = 2) -> dict:
    from vmorals_cli.graph import build, latent_map
    from vmorals_cli.morse import cellgraph as cg
    from vmorals_cli.morse import morse as ms
    from vmorals_cli.morse.conley import exit_cells, is_trivial, morse_set_betti
    from vmorals_cli.morse.grid import cell_vertices, unit_grid

    grid = unit_grid(dim, k)
    cells = np.arange(grid.num_cells)
    g = latent_map(_dynamics(dim, project, model, threads), steps)
    out: dict = {"part": name, "dim": dim, "cells_per_axis": grid.n}
    if name == "bare":
        verts, _ = cell_vertices(grid, cells)
        pts = grid.vertex_coords(verts).astype(np.float32)
        c0, t0 = _cpu(), time.perf_counter()
        cg.evaluate_vertices(g, pts, 65536)
        out.update(seconds=time.perf_counter() - t0, cpu_s=_cpu() - c0)
        out["vertices"] = int(verts.size)
    elif name == "graph_roa":
        c0, t0 = _cpu(), time.perf_counter()
        res = build(grid, cells, g)
        t1 = time.perf_counter()
        adj = res.graph.adjacency  # as graph.run after build: every Morse set's index pair
        betti = [morse_set_betti(grid, res.cells, adj, s) for s in res.morse.morse_sets]
        exits = [exit_cells(adj, s) for s in res.morse.morse_sets]
        t2 = time.perf_counter()
        b = ms.basins(adj, res.morse.morse_sets, res.morse.attractors)
        t3 = time.perf_counter()
        steps_s = dict(res.timings, conley=t2 - t1, roa=t3 - t2)
        out.update(seconds=t3 - t0, cpu_s=_cpu() - c0, steps_s=steps_s, edges=res.graph.num_edges, morse_sets=res.morse.num_morse_sets,
                   nontrivial=sum(not is_trivial(x) for x in betti), exit_cells=sum(exits),
                   attractors=len(res.morse.attractors), delta=res.delta, lipschitz=res.lipschitz,
                   ambiguous=int((b.basin == ms.AMBIGUOUS).sum()))
    else:  # cmgdb
        from vmorals_cli.morse.cmgdb_engine import cmgdb_morse_graph

        verts, corners = cell_vertices(grid, cells)
        imgs = cg.evaluate_vertices(g, grid.vertex_coords(verts))
        from vmorals_cli.graph import GraphConfig

        q = GraphConfig().lipschitz_quantile  # the same δ rule as the graph stage's default
        delta = cg.delta_from_lipschitz(grid, cg.lipschitz_estimate(grid, verts, imgs, q))
        del verts, corners, imgs
        t0 = time.perf_counter()
        r = cmgdb_morse_graph(grid, g, delta)
        out.update(seconds=time.perf_counter() - t0, morse_sets=len(r.morse_sets), attractors=len(r.attractors))
    out["peak_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9
    return out


def _cpu() -> float:
    """This process's user + system CPU seconds (all its threads): on a machine shared with other jobs, less
    disturbed by them than the wall clock when LD runs on one thread."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _sub(name, dim, k, steps, args, timeout):
    cmd = [sys.executable, __file__, "--part", name, "--dim", str(dim), "--k", str(k), "--steps", str(steps),
           "--model", args.model, "--threads", str(args.threads)]
    cmd += ["--project", args.project] if args.project else []
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"part": name, "cells_per_axis": 2**k, "seconds": None, "note": f"timed out after {timeout} s"}
    if proc.returncode != 0:
        return {"part": name, "cells_per_axis": 2**k, "seconds": None, "note": proc.stderr.strip()[-300:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _fastest(runs: list[dict]) -> dict:
    """The fastest run, with each step's fastest time over the runs beside its own (``steps_min_s``)."""
    ok = [r for r in runs if r.get("seconds") is not None]
    if not ok:
        return runs[-1]
    best = dict(min(ok, key=lambda r: r["seconds"]))
    best["runs_s"] = [round(r["seconds"], 2) for r in ok]
    best["cpu_min_s"] = min(r["cpu_s"] for r in ok)
    if "steps_s" in best:
        best["steps_min_s"] = {s: min(r["steps_s"][s] for r in ok) for s in best["steps_s"]}
    return best


def _cmgdb_rows(dim, k, steps, args) -> list[dict]:
    if args.cmgdb_max_s <= 0:
        return []
    small = _sub("cmgdb", dim, k - 1, steps, args, args.cmgdb_max_s)  # half resolution first
    rows = [small]
    est = small["seconds"] * 2**dim * 1.2 if small.get("seconds") else None
    if est is not None and est < args.cmgdb_max_s:
        rows.append(_sub("cmgdb", dim, k, steps, args, args.cmgdb_max_s * 2))
    else:
        rows.append({"part": "cmgdb", "cells_per_axis": 2**k, "seconds": None,
                     "note": f"not run: estimated {est and round(est)} s from the half resolution"})
    return rows


def _print_case(case, dim, k, steps, bare, gr, cmgdb_rows) -> str | None:
    print(f"== {case}: {2**k}^{dim} valid cells, g = LD^{steps} (random tanh MLP unless --project)")
    for r in [bare, gr] + cmgdb_rows:
        s = "-" if r.get("seconds") is None else f"{r['seconds']:.2f} s"
        extra = {kk: v for kk, v in r.items()
                 if kk not in ("part", "dim", "cells_per_axis", "seconds", "steps_s", "steps_min_s", "cpu_s")}
        print(f"  {r['part']:<10} {r['cells_per_axis']:>5}/axis  {s:>10}  {json.dumps(extra)}")
    if not (bare.get("seconds") and gr.get("seconds")):
        return None
    st = gr["steps_s"]
    other = gr["seconds"] - st["evaluate"]
    print("  steps (fastest run, s): " + "  ".join(f"{s} {st[s]:.3f}" for s in STEPS)
          + f"  | all but evaluate {other:.3f}")
    print("  steps (fastest of each, s): " + "  ".join(f"{s} {gr['steps_min_s'][s]:.3f}" for s in STEPS))
    ratio = gr["seconds"] / bare["seconds"]
    line = (f"{case} R={steps}: graph+roa / bare LD^R = {ratio:.2f} (target <= 2); evaluate in build / bare = "
            f"{st['evaluate'] / bare['seconds']:.2f}; all but evaluate / bare = {other / bare['seconds']:.2f}")
    print("  " + line)
    print(f"  CPU seconds (user + sys, least of the runs): graph+roa / bare = "
          f"{gr['cpu_min_s'] / bare['cpu_min_s']:.2f} (with --threads 1 the load of other jobs counts less)")
    sys.stdout.flush()
    return line


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part")
    ap.add_argument("--dim", type=int)
    ap.add_argument("--k", type=int)
    ap.add_argument("--steps", default="4,12", help="R of g = LD^R, comma-separated (one table per value)")
    ap.add_argument("--repeat", type=int, default=3, help="alternating runs of bare and graph+roa (fastest kept)")
    ap.add_argument("--project")
    ap.add_argument("--model", default="vmorals")
    ap.add_argument("--only", choices=list(CASES))
    ap.add_argument("--cmgdb-max-s", type=float, default=300.0)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of LD (1 on a machine shared with others)")
    args = ap.parse_args()
    if args.part:
        print(json.dumps(part(args.part, args.dim, args.k, int(args.steps), args.project, args.model, args.threads)))
        return
    summary = []
    for steps in [int(s) for s in str(args.steps).split(",") if s.strip()]:
        for case, (dim, k) in CASES.items():
            if args.only and case != args.only:
                continue
            bare_runs, gr_runs = [], []
            for _ in range(max(1, args.repeat)):
                bare_runs.append(_sub("bare", dim, k, steps, args, 1800))
                gr_runs.append(_sub("graph_roa", dim, k, steps, args, 1800))
            line = _print_case(case, dim, k, steps, _fastest(bare_runs), _fastest(gr_runs),
                               _cmgdb_rows(dim, k, steps, args))
            if line:
                summary.append(line)
    print("== summary (this machine; fastest of --repeat runs each)")
    for line in summary:
        print("  " + line)


if __name__ == "__main__":
    main()

"""Graph + roa stage functions vs a bare batched LD^R evaluation vs CMGDB, on all-valid 2D 1024^2 / 3D 128^3 grids.

Each part runs in its own subprocess so that its peak memory (ru_maxrss) is its own. LD is a small random tanh MLP
(seeded), or the trained one of a project (`--project DIR [--model NAME]`). Usage:
    python benchmarks/bench_graph.py [--steps 4] [--only 2d|3d] [--cmgdb-max-s 300]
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


def _dynamics(dim: int, project: str | None, model: str):
    import torch

    torch.set_num_threads(2)
    if project:
        from vmorals_cli.project import Project
        from vmorals_cli.artifacts import load_latent_dynamics

        return load_latent_dynamics(Project(project), model, "cpu")
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(dim, 32), torch.nn.Tanh(), torch.nn.Linear(32, 32), torch.nn.Tanh(),
                               torch.nn.Linear(32, dim), torch.nn.Tanh()).eval()


def part(name: str, dim: int, k: int, steps: int, project: str | None, model: str) -> dict:
    from vmorals_cli.graph import build, latent_map
    from vmorals_cli.morse import cellgraph as cg
    from vmorals_cli.morse import morse as ms
    from vmorals_cli.morse.grid import cell_vertices, unit_grid

    grid = unit_grid(dim, k)
    cells = np.arange(grid.num_cells)
    g = latent_map(_dynamics(dim, project, model), steps)
    out: dict = {"part": name, "dim": dim, "cells_per_axis": grid.n}
    if name == "bare":
        verts, _ = cell_vertices(grid, cells)
        pts = grid.vertex_coords(verts).astype(np.float32)
        t0 = time.perf_counter()
        cg.evaluate_vertices(g, pts, 65536)
        out["seconds"] = time.perf_counter() - t0
        out["vertices"] = int(verts.size)
    elif name == "graph_roa":
        t0 = time.perf_counter()
        res = build(grid, cells, g)
        t1 = time.perf_counter()
        b = ms.basins(res.graph.adjacency, res.morse.morse_sets, res.morse.attractors)
        t2 = time.perf_counter()
        out.update(seconds=t2 - t0, graph_s=t1 - t0, roa_s=t2 - t1, steps_s={k2: round(v, 2) for k2, v in res.timings.items()},
                   edges=res.graph.num_edges, morse_sets=res.morse.num_morse_sets,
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


def _sub(name, dim, k, args, timeout):
    cmd = [sys.executable, __file__, "--part", name, "--dim", str(dim), "--k", str(k), "--steps", str(args.steps),
           "--model", args.model] + (["--project", args.project] if args.project else [])
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"part": name, "cells_per_axis": 2**k, "seconds": None, "note": f"timed out after {timeout} s"}
    if proc.returncode != 0:
        return {"part": name, "cells_per_axis": 2**k, "seconds": None, "note": proc.stderr.strip()[-300:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part")
    ap.add_argument("--dim", type=int)
    ap.add_argument("--k", type=int)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--project")
    ap.add_argument("--model", default="vmorals")
    ap.add_argument("--only", choices=list(CASES))
    ap.add_argument("--cmgdb-max-s", type=float, default=300.0)
    args = ap.parse_args()
    if args.part:
        print(json.dumps(part(args.part, args.dim, args.k, args.steps, args.project, args.model)))
        return
    for case, (dim, k) in CASES.items():
        if args.only and case != args.only:
            continue
        rows = [_sub("bare", dim, k, args, 1800), _sub("graph_roa", dim, k, args, 1800)]
        small = _sub("cmgdb", dim, k - 1, args, args.cmgdb_max_s)  # half resolution first
        rows.append(small)
        est = small["seconds"] * 2**dim * 1.2 if small.get("seconds") else None
        if est is not None and est < args.cmgdb_max_s:
            rows.append(_sub("cmgdb", dim, k, args, args.cmgdb_max_s * 2))
        else:
            rows.append({"part": "cmgdb", "cells_per_axis": 2**k, "seconds": None,
                         "note": f"not run: estimated {est and round(est)} s from the half resolution"})
        print(f"== {case}: {2**k}^{dim} valid cells, g = LD^{args.steps} (random tanh MLP unless --project)")
        for r in rows:
            s = "-" if r.get("seconds") is None else f"{r['seconds']:.2f} s"
            extra = {kk: v for kk, v in r.items() if kk not in ("part", "dim", "cells_per_axis", "seconds")}
            print(f"  {r['part']:<10} {r['cells_per_axis']:>5}/axis  {s:>10}  {json.dumps(extra)}")
        bare, gr = rows[0].get("seconds"), rows[1].get("seconds")
        if bare and gr:
            print(f"  graph+roa / bare LD^R = {gr / bare:.2f} (target <= 2)")
        sys.stdout.flush()


if __name__ == "__main__":
    main()

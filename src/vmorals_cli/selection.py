"""`graph --select`: choose the grid, R, δ and the labelling rules on the TRAINING trajectories of one model.

Why: a Morse graph built from a learned LD is fragile. With one fixed setting, some models end with a single leaf
(a leak through small Morse sets) or with almost every start in an ambiguous cell; a neighbouring setting is often
fine (docs/results.md). The graph costs about a second, so every candidate is built and scored, and the best one is
kept. Only training trajectories are used: their final latents label the terminal sets (as in `roa`), their
initial latents are predicted by the score rule (`outside="nearest"`), and a metric against their labels ranks
the candidates: F1 (the default, the reported figure), or MCC / balanced accuracy (``--select-metric``), which do
not reward predicting the majority outcome everywhere on a task with little basin structure. The validation
trajectories are never looked at.

Candidates: every ``subdiv`` (default K+1 .. K-3) x ``steps`` (default 1, 2, R/4, R/2, R, 2R, 4R) x δ (the
configured δ and δ = 0; the Lipschitz rule instead of 0 when δ = 0 is configured) x terminal rule ("attractors",
"data") x ambiguous rule ("strict", "weighted", and "orbit" when the graph stage passes the starts' LD orbits).
Ties keep the earliest candidate, and the configured setting with the paper's rules (attractors, strict) comes
first. The ambiguous rule changes no graph measure (it predicts only the starts of ambiguous cells), so once a
graph and terminal rule are chosen, its ambiguous rule is the one with the best training score of that graph (ties
to the earlier: strict, weighted, orbit). A candidate grid that does not fit the memory limit is skipped
(and listed). The table of all candidates goes into morse_graph.json.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from typing import Any, Callable

import numpy as np

from .callbacks import Callbacks, Task, of
from .errors import ResourceError, UsageError
from .labelling import TERMINAL_RULES, label_graph, map_attractors, morse_predict, orbit_length, orbit_points, passing_of
from .metrics import SELECT_METRICS, binary_metrics, selection_metric
from .morse import morse as ms
from .morse.conley import exit_cells, is_trivial, morse_set_betti
from .morse.grid import cell_positions

__all__ = ["SELECT_METRICS", "SELECT_RANKS", "parse_ints", "candidate_settings", "score_labelling", "choose", "select"]

#: How --select ranks its candidates (``--select-rank``).
SELECT_RANKS = ("truth", "score")
#: "truth" ranking: candidates within this much of the best training score count as equally good.
NEAR = 0.02
#: Ambiguous rules tried with every terminal rule (TERMINAL_RULES); the paper's (attractors, strict) comes first
#: ("orbit" only with the starts' orbits).
AMBIGUOUS_TRIED = ("strict", "weighted", "orbit")
#: The columns of a candidate row that name its graph and terminal rule (the rows that differ only by the ambiguous
#: rule share them).
_GRAPH_KEYS = ("subdiv", "steps", "delta", "delta_rule", "terminals")


def parse_ints(text: str, name: str) -> list[int]:
    """'4,5,6' -> [4, 5, 6]; a one-line UsageError otherwise."""
    try:
        out = [int(x) for x in str(text).replace(" ", "").split(",") if x]
    except ValueError:
        raise UsageError(f"{name} must be a comma-separated list of integers (got {text!r})") from None
    if not out:
        raise UsageError(f"{name} is empty: give a comma-separated list of integers, e.g. 4,5,6")
    return out


def candidate_settings(cfg: Any) -> list[tuple[int, int, float | None]]:
    """(subdiv, steps, delta) candidates; delta None = the Lipschitz rule. The configured setting comes first."""
    subdivs = parse_ints(cfg.select_subdiv, "--select-subdiv") if cfg.select_subdiv else [
        k for k in range(cfg.subdiv + 1, cfg.subdiv - 4, -1) if 1 <= k <= 20]
    r = cfg.steps
    steps = parse_ints(cfg.select_steps, "--select-steps") if cfg.select_steps else sorted(
        {r, max(1, r // 2), max(1, r // 4), 2 * r, 4 * r, 1, 2}, key=lambda x: (x != r, x))
    if any(k < 0 or k > 20 for k in subdivs) or any(r < 1 for r in steps):
        raise UsageError("--select-subdiv needs values in 0..20 and --select-steps values >= 1")
    deltas: list[float | None] = [cfg.delta, 0.0 if cfg.delta != 0.0 else None]
    first = (cfg.subdiv, cfg.steps, cfg.delta)
    rest = [c for c in itertools.product(subdivs, steps, deltas) if c != first]
    return [first] + rest


def score_labelling(
    grid: Any, cells: np.ndarray, adjacency: Any, decomp: ms.MorseDecomposition, lat: dict[str, np.ndarray],
    train_ids: np.ndarray, metric: str = "f1", trivial: set[int] = frozenset(),
    orbit: Callable[[], np.ndarray] | None = None,
) -> list[dict[str, Any]]:
    """Training-split F1 (and ``metric``, as "train_score") of every labelling (terminal rule x AMBIGUOUS_TRIED)
    of one cell graph, and whether both outcomes are held by attractors with a non-trivial index (``trivial`` =
    the ids of the trivial Morse sets: a leaf whose paths all leave the model is not an attractor of the map).
    ``orbit``: a function giving the training starts' LD orbits under this graph's LD^R (labelling.orbit_points, in
    the order of the training rows of ``lat``); without it the orbit rule is not tried."""
    tr = np.isin(lat["traj_index"], train_ids)
    final_pos = cell_positions(grid, cells, lat["zT"][tr].astype(np.float64))
    y = lat["traj_label"][tr]
    z0 = lat["z0"][tr].astype(np.float64)
    out: list[dict[str, Any]] = []
    if not decomp.attractors:
        return out
    ends, _ = map_attractors(decomp.attractors, set(trivial))  # the trivial leaves end no path (as in roa)
    # labels a terminal set no final latent reaches (as in roa); the latents' cells are looked up only for one
    passing = functools.cache(lambda: passing_of(grid, cells, lat, train_ids))
    for terminal_rule in TERMINAL_RULES:
        terms, b, lab = label_graph(adjacency, decomp.morse_sets, ends, decomp.morse_of_cell, final_pos, y,
                                    terminal_rule, passing)
        success = {t for t, s in lab["success"].items() if s}
        # both outcomes held by attractors the final latents label (a set labelled by passing trajectories is not)
        held = {t: ok for t, ok in lab["success"].items() if t not in trivial and t not in lab["passing"]}
        both = terminal_rule == "attractors" and any(held.values()) and not all(held.values())
        for ambiguous in AMBIGUOUS_TRIED:
            if ambiguous == "orbit" and orbit is None:
                continue
            pred, case = morse_predict(grid, cells, b.reach, terms, success, z0, ambiguous, "nearest", lab["votes"],
                                       orbit)
            m = binary_metrics(y, pred)
            # the graph alone: a start outside a unique basin counts as wrong (score's morse_graph_basin_only)
            m_basin = binary_metrics(y, np.where(case == "basin", pred, y != 1))
            out.append({"terminals": terminal_rule, "ambiguous": ambiguous, "train_f1": m["f1"] or 0.0,
                        "train_score": selection_metric(m, metric), "metric": metric,
                        "train_basin_score": selection_metric(m_basin, metric),
                        "train_coverage": float(np.mean(case == "basin")), "terminal_sets": len(terms),
                        "outcomes_as_attractors": bool(both)})
    return out


def choose(table: list[dict[str, Any]], rank: str, near: float = NEAR) -> tuple[int | None, str]:
    """(the row of the chosen candidate, a fallback note or ""). ``rank="score"``: the best training score (ties:
    the earliest row). ``rank="truth"``: only rows whose graph has both outcomes as attractors under the paper's
    rules count; among those within ``near`` of their best basin-only training score (``train_basin_score``: a
    start outside a unique basin counts as wrong, so the graph must predict it by itself), those whose non-trivial
    attractors are all closed (``closed``: F maps each into itself, no path leaves the model), then the fewest
    non-trivial Morse sets, then the finest grid, then the higher basin-only score, then the earliest row.
    Without such a row: the "score" choice, and a note saying so. Then the chosen graph's ambiguous rule: its row of
    the same terminal rule with the best training score (ties: the earliest)."""
    pick, note = _choose_graph(table, rank, near)
    if pick is None:
        return None, note
    same = [i for i, r in enumerate(table) if all(r.get(k) == table[pick].get(k) for k in _GRAPH_KEYS)]
    return max(same, key=lambda i: (table[i]["train_score"], -i)), note


def _choose_graph(table: list[dict[str, Any]], rank: str, near: float) -> tuple[int | None, str]:
    if not table:
        return None, ""
    by_score = max(range(len(table)), key=lambda i: (table[i]["train_score"], -i))
    if rank == "score":
        return by_score, ""
    eligible = [i for i, r in enumerate(table) if r.get("outcomes_as_attractors")]
    if not eligible:
        return by_score, ("no candidate graph has both outcomes as attractors: chosen by the training score alone "
                          "(the Morse graph does not separate the outcomes by itself; a refit with the hold term, "
                          "`train --dyn-refit 20 --w-hold 1`, keeps each outcome's region under LD: docs/training.md)")
    def basin(i: int) -> float:
        return table[i].get("train_basin_score", table[i]["train_score"])

    top = max(basin(i) for i in eligible)
    near_top = [i for i in eligible if basin(i) >= top - near]
    return min(near_top, key=lambda i: (not table[i].get("closed", True), table[i]["nontrivial"],
                                        -table[i]["subdiv"], -basin(i), i)), ""


def select(
    cfg: Any, lat: dict[str, np.ndarray], train_ids: np.ndarray,
    build_one: Callable[[Any], tuple[Any, np.ndarray, Any]], callbacks: Callbacks | None = None,
    ld_step: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[Any, Any, dict[str, Any]]:
    """Build every candidate (``build_one(cfg_variant) -> (grid, cells, GraphResult)``) and keep the best.
    ``ld_step``: LD itself on (n, d) arrays (graph.latent_map with R = 1), for the orbit rule. The training starts'
    orbit under it is computed once, when a candidate first needs it, and each R's orbit is every R-th point of it.

    Returns (the chosen GraphResult, the config it was built with, the selection record for morse_graph.json).
    A progress task counts the candidates; each candidate's best score is a detail line (``--verbose``)."""
    cb = of(callbacks)
    with cb.task("graph --select", total=len(candidate_settings(cfg))) as task:
        return _select(cfg, lat, train_ids, build_one, cb, task, ld_step)


def _select(cfg: Any, lat: dict[str, np.ndarray], train_ids: np.ndarray, build_one: Callable, cb: Callbacks,
            task: Task, ld_step: Callable[[np.ndarray], np.ndarray] | None = None
            ) -> tuple[Any, Any, dict[str, Any]]:
    table, skipped, variants = [], [], []
    settings = candidate_settings(cfg)
    orbits = None
    if ld_step is not None:  # one orbit under LD, sliced per R: LD^{kR}(z0) is its (kR)-th point
        z0_train = lat["z0"][np.isin(lat["traj_index"], train_ids)].astype(np.float64)
        longest = max(r * orbit_length(r) for _, r, _ in settings)
        base = functools.cache(lambda: orbit_points(ld_step, z0_train, 1, longest))

        def orbits(r: int) -> np.ndarray:
            return base()[r - 1 : r * orbit_length(r) : r]
    for i, (k, r, dlt) in enumerate(settings):
        variant = dataclasses.replace(cfg, subdiv=k, steps=r, delta=dlt, select=False)
        try:
            grid, cells, res = build_one(variant)
        except ResourceError as exc:  # a finer candidate grid, or a longer LD^R's cell graph, may not fit
            skipped.append({"subdiv": k, "steps": r, "reason": str(exc)})
            cb.note(f"select {i + 1}: subdiv {k}, steps {r} skipped: {exc}")
            task.advance()
            continue
        trivial = {j for j, m in enumerate(res.morse.morse_sets)
                   if is_trivial(morse_set_betti(grid, cells, res.graph.adjacency, m))}
        rows = score_labelling(grid, cells, res.graph.adjacency, res.morse, lat, train_ids, cfg.select_metric, trivial,
                               functools.partial(orbits, r) if orbits is not None else None)
        nontrivial = res.morse.num_morse_sets - len(trivial)
        # every non-trivial attractor is an attracting block of the model: F maps it into itself
        closed = all(exit_cells(res.graph.adjacency, res.morse.morse_sets[a]) == 0
                     for a in res.morse.attractors if a not in trivial)
        for row in rows:
            row.update(subdiv=k, steps=r, delta=round(res.delta, 6),
                       delta_rule="lipschitz" if dlt is None else "set", morse_sets=res.morse.num_morse_sets,
                       nontrivial=nontrivial, attractors=len(res.morse.attractors), closed=closed)
            table.append(row)
            variants.append(variant)
        top = max((row["train_score"] for row in rows), default=0.0)
        cb.detail(f"select {i + 1}: subdiv {k}, steps {r}, delta {res.delta:.4g}: best train {cfg.select_metric} "
                  f"{top:.3f}")
        task.advance()
    pick, fallback = choose(table, cfg.select_rank)
    record = {"on": "train", "rank": cfg.select_rank, "chosen": None, "candidates": table, "skipped": skipped}
    if pick is None:  # no candidate has an attractor: keep the configured one
        variant = dataclasses.replace(cfg, select=False)
        record["fallback"] = "no candidate graph has an attractor: the configured graph is kept"
        cb.note(f"graph --select: {record['fallback']}")
        return build_one(variant)[2], variant, record
    if fallback:
        record["fallback"] = fallback
        cb.note(f"graph --select: {fallback}")
    record["chosen"] = dict(table[pick])
    record["best_train_score"] = max(r["train_score"] for r in table)
    variant = variants[pick]
    return build_one(variant)[2], variant, record

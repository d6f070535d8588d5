"""`vmorals score`: how well the Morse graph predicts each trajectory's outcome from its initial latent z0.

Decision rule (written into every score file):
- z0's cell is a valid cell in the basin of one terminal set A (an attractor, or with `roa --terminals data` a
  Morse set where the data end): predict success iff A is a success set.
- ambiguous cell (reaches several terminal sets): ``ambiguous="strict"`` predicts success iff EVERY set it
  reaches is a success set; ``"lenient"`` iff ANY is; ``"weighted"`` iff the final latents held by the sets it
  reaches are more often successes than failures; ``"orbit"`` follows z0's own LD orbit (LD^R of the graph applied
  to the point) until it enters a valid cell with a unique basin and predicts that basin's outcome (strict where it
  enters none within 400 LD steps); ``"auto"`` (default) = the rule `graph --select` chose, else strict.
- z0 outside the grid, in a cell that is not valid, or in a valid cell that reaches no terminal set:
  ``outside="nearest"`` (default) uses the valid cell reaching a terminal set whose centre is nearest to z0 (then
  the rules above); ``outside="failure"`` predicts failure.
Coverage = fraction of the split's z0 in a valid cell with a unique basin.

Baselines on the same z0, trained on the TRAIN split (vmorals_cli.metrics): majority class, logistic regression
(Newton's method, standardised features, L2 1e-3) and k-NN (Euclidean, majority of the k nearest, ties -> success).
Positive class = success. Precision is undefined without positive predictions (reported as null, not 0).

Beside them, clearly apart: the V-MORALS authors' own lenient count (``authors_lenient_count``, ``authors_count``): a
start is right when its cell can reach an attractor of its true label, starts outside the grid dropped. It reads the
label it is judged on, so it is an upper bound, kept only to compare with the paper's numbers like for like.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from .artifacts import load_graph, load_latents, load_roa, save_score
from .callbacks import Callbacks
from .config import check_finite, check_range, option
from .errors import DataError, UsageError
from .calibration import Margin, bootstrap_f1, confidence_measures, cross_fitted
from .data import load_terminated_at
from .labelling import (AMBIGUOUS_RULES, CellRule, cell_success, chosen_rule, label_graph, map_attractors,
                        morse_predict, morse_sets_of, orbit_points, trivial_sets)
from .morse.grid import cell_positions
from .metrics import baseline_predictions, binary_metrics, logistic_fit, logistic_proba
from .project import Project, stage_key
from .stages import upstream_keys

__all__ = ["ScoreConfig", "run", "RULE", "authors_count"]

RULE = __doc__.split("Decision rule (written into every score file):\n", 1)[1].split("\n\nBaselines", 1)[0]


@dataclass
class ScoreConfig:
    model: str = option("vmorals", "Trained model (models/<model>/).", "--model", "-m")
    split: str = option("val", "Trajectories to score: val, train or all.")
    ambiguous: str = option("auto", "Ambiguous cells: strict (all reached sets succeed), lenient (any), weighted, "
                            "orbit (z0's own LD orbit until it enters a unique basin), or auto (graph --select's "
                            "choice, else strict).")
    outside: str = option("nearest", "z0 outside the valid cells / reaching no attractor: nearest (the nearest valid "
                          "cell's basin) or failure.")
    knn_k: int = option(5, "k of the k-NN baseline.")
    alpha: float = option(0.1, "Miscoverage of the conformal prediction sets whose coverage is measured (0.1: 90 % "
                          "sets).", "--alpha")
    precision: float | None = option(None, "Also measure the precision mode at this precision P (decide only where "
                                     "the calibrated confidence reaches P).", "--precision")
    bootstrap: int = option(2000, "Bootstrap resamples of the 95 % F1 intervals.", "--bootstrap")

    def check(self) -> None:
        if self.split not in ("val", "train", "all"):
            raise UsageError(f"--split must be val, train or all (got {self.split!r})")
        if self.ambiguous not in AMBIGUOUS_RULES + ("auto",):
            raise UsageError(f"--ambiguous must be strict, lenient, weighted, orbit or auto (got {self.ambiguous!r})")
        if self.outside not in ("nearest", "failure"):
            raise UsageError(f"--outside must be nearest or failure (got {self.outside!r})")
        if self.knn_k < 1:
            raise UsageError("--knn-k must be >= 1")
        check_range(self, "knn_k", 1, 10_000)
        check_finite(self)
        if not 0 < self.alpha < 1:
            raise UsageError(f"--alpha must be in (0, 1), got {self.alpha}")
        if self.precision is not None and not 0.5 <= self.precision < 1:
            raise UsageError(f"--precision must be in [0.5, 1), got {self.precision}")
        check_range(self, "bootstrap", 100, 100_000)


def _split_ids(split: dict[str, Any], name: str) -> np.ndarray:
    if name == "all":
        return np.asarray(list(split["train"]) + list(split["val"]), dtype=np.int64)
    return np.asarray(split[name], dtype=np.int64)


def _check_classes(y: np.ndarray, name: str, what: str) -> None:
    pos, neg = int(np.sum(y == 1)), int(np.sum(y != 1))
    if len(y) == 0:
        raise DataError(f"split '{name}' has no trajectory: {what}")
    if pos == 0 or neg == 0:
        only = "failure" if pos == 0 else "success"
        raise DataError(
            f"split '{name}' holds only {only} trajectories ({pos} success, {neg} failure): "
            f"F1 and the baselines are undefined; {what}"
        )


def _splits_kept(project: Project, cfg: ScoreConfig, upstream: dict[str, str], figures: dict[str, Any]) -> dict:
    """The figures of every split scored on the same graph and roa: the manifest holds one score record per model,
    the latest split's, and keeps the other splits' figures under ``splits`` while nothing upstream changed."""
    old = project.record(stage_key("score", cfg.model)) or {}
    kept = {}
    if old.get("upstream") == upstream:
        same = {k: v for k, v in old.get("params", {}).items() if k != "split"}
        if same == {k: v for k, v in dataclasses.asdict(cfg).items() if k != "split"}:
            kept = dict(old.get("splits") or {old["params"]["split"]: old.get("figures", {})})
    kept[cfg.split] = figures
    return kept


def _paper_rules(grid: Any, arrs: dict[str, Any], mg: dict[str, Any], lat: dict[str, np.ndarray],
                 split: dict[str, Any], z0: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[int, bool]]:
    """The prediction of z0 under the paper's rules on this graph (terminal sets = the attractors, labelled by the
    training final latents; ambiguous = strict; outside = nearest), its cases, and each attractor's outcome."""
    cells, moc, adj = arrs["cells"], arrs["morse_of_cell"], arrs["adjacency"]
    tr = np.isin(lat["traj_index"], np.asarray(split["train"], dtype=np.int64))
    final_pos = cell_positions(grid, cells, lat["zT"][tr].astype(np.float64))
    sets_pos = morse_sets_of(moc, len(mg["morse_sets"]))
    attractors, _ = map_attractors([int(a) for a in mg["attractors"]], trivial_sets(mg))
    terms, b, lab = label_graph(adj, sets_pos, attractors, moc, final_pos, lat["traj_label"][tr], "attractors")
    good = {t for t, ok in lab["success"].items() if ok}
    pred, case = morse_predict(grid, cells, b.reach, terms, good, z0, "strict", "nearest", lab["counts"])
    return pred, case, {int(t): bool(ok) for t, ok in lab["success"].items()}, (b.reach, terms, good)


def authors_count(grid: Any, cells: np.ndarray, reach: np.ndarray, terminals: list[int], success: set[int],
                  z0: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The V-MORALS authors' lenient count: a start is right when its cell can reach a terminal set of its own
    (true) label, wrong otherwise; starts outside the grid's valid cells are dropped. Returns (the prediction this
    amounts to: y where right, else not y; the mask of kept starts). It reads the true label, so it is an upper
    bound on what the graph predicts, reported only to compare with the paper's numbers like for like."""
    pos = cell_positions(grid, cells, z0)
    kept = pos >= 0
    r = reach[np.maximum(pos, 0)]
    # the lenient cell rule: the cell reaches a set of that outcome
    reaches_success = cell_success(r, terminals, success, None, "lenient")
    reaches_failure = cell_success(r, terminals, {int(t) for t in terminals} - success, None, "lenient")
    right = np.where(y == 1, reaches_success, reaches_failure)
    return np.where(right, y == 1, y != 1), kept


def _graph_measures(mg: dict[str, Any], terminals: list[int], attractor_success: dict[int, bool],
                    paper_case: np.ndarray, left_out: int, passing: dict[int, bool] | None = None) -> dict[str, Any]:
    """What the Morse graph itself says (issue: a true graph, not only a score). ``passing``: roa's label of each
    attractor that no final latent reaches, given by the trajectories passing through it (labelling.py)."""
    sets = mg.get("morse_sets", [])
    has_index = all("trivial" in m for m in sets)
    passing = passing or {}
    outcomes = {int(a): ("success" if passing.get(int(a), ok) else "failure") for a, ok in attractor_success.items()}
    # an attractor with a trivial index (its paths all leave the model) is a leaf of the graph, not of the map: it
    # has no outcome (labelling.map_attractors) unless every attractor is trivial, and then it does not count here;
    # nor does one labelled by passing trajectories: no trajectory ends there
    true = [o for a, o in outcomes.items() if not sets[a].get("trivial", False) and a not in passing]
    return {
        "morse_sets": len(sets),
        "nontrivial_morse_sets": sum(not m["trivial"] for m in sets) if has_index else None,
        "trivial_attractors": left_out,  # roa's: the trivial leaves that end no path (none when all are trivial)
        # closed: F maps the set into itself (an attracting block of the model); else some of its paths leave
        "attractors": [{"id": a, "size": int(sets[a]["size"]), "outcome": o, "trivial": bool(sets[a].get("trivial")),
                        "closed": sets[a].get("exit_cells") == 0 if "exit_cells" in sets[a] else None,
                        **({"labelled_by": "passing trajectories"} if a in passing else {})}
                       for a, o in sorted(outcomes.items())],
        "success_attractors": true.count("success"),
        "failure_attractors": true.count("failure"),
        # both outcomes are (non-trivial) attractors of the graph itself: no path between them, no data-held set
        "outcomes_as_attractors": "success" in true and "failure" in true,
        "data_terminal_sets": len(set(terminals) - set(outcomes)),
        "coverage_paper_rules": float(np.mean(paper_case == "basin")) if paper_case.size else 0.0,
    }


def _ended_in_first_stack(project: Project, model: str, y: np.ndarray, lat: dict[str, np.ndarray],
                          sel: np.ndarray) -> float | None:
    """The share of the split's failures that have terminated by the last frame the model's first stack reads
    (frame (h − 1)·s): how much of the outcome the start already shows. None when the data record no terminations
    (an env that cannot end early)."""
    params = (project.record(stage_key("train", model)) or {}).get("params") or {}
    lead = (int(params.get("history", 1)) - 1) * int(params.get("history_stride", 1) or 1)
    fail_ids = lat["traj_index"][sel][y != 1]
    paths = [project.traj_path(int(i)) for i in fail_ids]
    ends = [load_terminated_at(p) for p in paths if p.exists()]
    known = [e for e in ends if e is not None]
    if not known:
        return None
    return sum(0 <= e <= lead for e in known) / len(known)


def run(project: Project, cfg: ScoreConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    cfg.check()
    roa, info = load_roa(project, cfg.model)
    grid, arrs, mg = load_graph(project, cfg.model, "score")
    if mg.get("map") is not None:
        raise UsageError(f"model {cfg.model!r} is the graph of your own map (graph --map): there are no trajectories "
                         "to score; its basins are in `vmorals roa` and `vmorals export-dot`")
    lat, split = load_latents(project, cfg.model, "score")
    terminals = [int(a) for a in roa["terminals"]] if "terminals" in roa else [int(a) for a in roa["attractors"]]
    success = {int(a) for a in info.get("success_terminals", info["success_attractors"])}
    # the counts each terminal set's label was decided on (a set no final latent reaches: its passing trajectories)
    fc = {**info.get("final_latent_counts", {}), **info.get("labelled_by_passing", {})}
    counts = {t: [int(fc[str(t)]["success"]), int(fc[str(t)]["failure"])] for t in terminals if str(t) in fc}
    ambiguous = chosen_rule(mg, "ambiguous", cfg.ambiguous, "strict")
    ids = _split_ids(split, cfg.split)
    sel = np.isin(lat["traj_index"], ids)
    z0, y = lat["z0"][sel].astype(np.float64), lat["traj_label"][sel].astype(np.int64)
    _check_classes(y, cfg.split, "score a split with both classes (collect more trajectories)")
    tr = np.isin(lat["traj_index"], np.asarray(split["train"], dtype=np.int64))
    z_tr, y_tr = lat["z0"][tr].astype(np.float64), lat["traj_label"][tr].astype(np.int64)
    _check_classes(y_tr, "train", "the baselines need both classes in the training split")
    rec = project.start("score", cfg.model, params=dataclasses.asdict(cfg))
    orbit, inputs = None, [project.path("roa", cfg.model), project.path("latents", cfg.model), project.split_path]
    if ambiguous == "orbit":  # the graph's own LD^R, applied to the points (the trained LD; graph --map refused above)
        from . import graph as graph_stage

        steps = int(mg["steps"])
        ld = graph_stage._load_dynamics(project, cfg.model, "cpu")  # the graph stage's loader: the LD it evaluated
        orbit = functools.partial(orbit_points, graph_stage.latent_map(ld, steps), z0, steps)
        inputs.append(project.path("checkpoint", cfg.model))
    rule = CellRule(grid, arrs["cells"], roa["reach"], terminals, success, ambiguous, cfg.outside, counts)
    pred, case, _ = rule.predict(z0, orbit)
    paper_pred, paper_case, attractor_success, paper_reach = _paper_rules(grid, arrs, mg, lat, split, z0)
    lenient_pred, kept = authors_count(grid, arrs["cells"], *paper_reach, z0, y)
    baselines = baseline_predictions(z_tr, y_tr, z0, cfg.knn_k)
    # only starts whose cell lies in a unique basin count as predicted; ambiguous and outside ones count as wrong
    basin_only = np.where(case == "basin", pred, y != 1)
    methods = {
        "morse_graph": binary_metrics(y, pred),
        "morse_graph_basin_only": binary_metrics(y, basin_only),
        # the paper's rules on this graph: paths end at the attractors, an ambiguous cell succeeds only if all do
        "morse_graph_paper_rules": binary_metrics(y, paper_pred),
        # the authors' own lenient count on the paper's rules (reads the true label; starts outside the grid dropped)
        "authors_lenient_count": {**binary_metrics(y[kept], lenient_pred[kept]), "dropped": int(np.sum(~kept))},
        **{name: binary_metrics(y, p) for name, p in baselines.items()},
    }
    # 95 % bootstrap intervals of each F1 and of the graph's F1 minus each other method's, on the same starts
    intervals = bootstrap_f1(y, {"morse_graph": pred, "morse_graph_basin_only": basin_only, **baselines},
                             "morse_graph", reps=cfg.bootstrap)
    # the confidence (calibration.py), cross-fitted on this split: each start's probability, set and decision come
    # from a calibration fitted on the split's other starts
    cf = cross_fitted(Margin.of_rule(rule).signed(z0, pred), y, cfg.alpha, cfg.precision)
    confidence = None if cf is None else {
        **confidence_measures(y, cf["p"], cf["set_success"], cf["set_failure"],
                              *((cf["decided_success"], cf["decided_failure"]) if cfg.precision else (None, None)),
                              p_logistic=logistic_proba(logistic_fit(z_tr, y_tr), z0)),
        "fitted": "cross-fitted on this split (5 folds)", "alpha": cfg.alpha, "precision_target": cfg.precision}
    cases = {c: int(np.sum(case == c)) for c in ("basin", "ambiguous", "outside")}
    result = {
        "split": cfg.split,
        "trajectories": int(len(y)),
        "successes": int(np.sum(y == 1)),
        "coverage": cases["basin"] / len(y),
        "cases": cases,
        "rule": {"ambiguous": ambiguous, "terminals": info.get("terminal_rule", "attractors"),
                 "outside": cfg.outside, "text": RULE},
        "success_attractors": sorted(success),
        "methods": methods,
        "intervals": intervals,
        "confidence": confidence,
        "failures_ended_in_first_stack": _ended_in_first_stack(project, cfg.model, y, lat, sel),
        "graph": _graph_measures(mg, terminals, attractor_success, paper_case,
                                 len(info.get("trivial_attractors", [])),
                                 {int(t): int(t) in success for t in info.get("labelled_by_passing", {})}),
    }
    # the data's held successes (collect's figure, success.py): a low one explains a graph without both outcomes
    result["graph"]["success_held"] = ((project.record("data") or {}).get("figures") or {}).get("success_held")
    out = save_score(project, cfg.model, cfg.split, result)
    mm = methods["morse_graph"]
    figures = {
        "split": cfg.split,
        "f1": mm["f1"],
        "precision": mm["precision"],
        "recall": mm["recall"],
        "accuracy": mm["accuracy"],
        "coverage": result["coverage"],
        "f1_logistic": methods["logistic"]["f1"],
        f"f1_knn_{cfg.knn_k}": methods[f"knn_{cfg.knn_k}"]["f1"],
        "f1_majority": methods["majority"]["f1"],
        "f1_interval": intervals["f1"]["morse_graph"],
        **({} if confidence is None else {"ece": confidence["ece"], "brier": confidence["brier"],
                                          "conformal_coverage": confidence["coverage"]}),
        "f1_basin_only": methods["morse_graph_basin_only"]["f1"],
        "f1_paper_rules": methods["morse_graph_paper_rules"]["f1"],
        "f1_authors_lenient": methods["authors_lenient_count"]["f1"],
        "authors_lenient_dropped": methods["authors_lenient_count"]["dropped"],
        **{k: v for k, v in result["graph"].items() if k != "attractors"},
    }
    upstream = upstream_keys("score", cfg.model)
    rec_out = rec.finish(
        inputs=inputs,
        outputs=[out],
        figures=figures,
        upstream=upstream,
        command="score",
        extra={"splits": _splits_kept(project, cfg, rec.upstream_of(*upstream), figures)},
    )
    rec_out["result"] = result
    return rec_out

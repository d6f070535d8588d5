"""Terminal sets, cut basins, the weighted rule, and `graph --select` (training trajectories only)."""

from __future__ import annotations

import json

import numpy as np
import scipy.sparse as sp

from vmorals_cli.labelling import cell_success, label_terminals, terminal_sets
from vmorals_cli.morse import morse as ms

from test_graph_stage import make_project, patched  # noqa: F401  (fixture)


def _chain():
    """0 -> 1 <-> 2 (Morse set A) -> 3 (self-loop, attractor B); 4 -> 3; 5 -> 1."""
    edges = [(0, 1), (1, 2), (2, 1), (2, 3), (3, 3), (4, 3), (5, 1)]
    r, c = zip(*edges)
    return sp.csr_matrix((np.ones(len(edges)), (r, c)), shape=(6, 6))


def test_leaking_set_is_a_terminal_when_the_data_end_there():
    adj = _chain()
    d = ms.morse_decomposition(adj)
    assert d.attractors == [1]  # only B is a leaf: A leaks into it
    a_id = int(d.morse_of_cell[1])
    # 3 of 4 final latents sit in A (cells 1, 2), one in B (cell 3)
    final_pos = np.array([1, 2, 2, 3])
    assert terminal_sets(d.attractors, d.morse_of_cell, final_pos, "attractors") == [1]
    terms = terminal_sets(d.attractors, d.morse_of_cell, final_pos, "data")
    assert terms == sorted([a_id, 1])
    b_plain = ms.basins(adj, d.morse_sets, d.attractors)
    assert np.all(b_plain.basin == 1)  # every cell drains into B through the leak
    b = ms.basins(adj, d.morse_sets, terms)
    # with the cut, cells 0, 1, 2, 5 end in A; 3, 4 in B; nothing is ambiguous
    assert list(b.basin) == [a_id, a_id, a_id, 1, 1, a_id]
    lab = label_terminals(terms, d.morse_of_cell, b.basin, final_pos, np.array([0, 0, 0, 1]))
    assert lab["success"] == {a_id: False, 1: True} and lab["unassigned"] == 0


def test_weighted_rule_follows_the_final_latent_counts():
    reach = np.array([[1, 1], [1, 0], [0, 1], [0, 0]], dtype=bool)
    counts = {7: [30, 2], 9: [1, 10]}
    assert list(cell_success(reach, [7, 9], {7}, counts, "strict")) == [False, True, False, False]
    assert list(cell_success(reach, [7, 9], {7}, counts, "lenient")) == [True, True, False, False]
    assert list(cell_success(reach, [7, 9], {7}, counts, "weighted")) == [True, True, False, False]
    counts = {7: [3, 2], 9: [1, 10]}  # now the failures outnumber the successes over both sets
    assert list(cell_success(reach, [7, 9], {7}, counts, "weighted")) == [False, True, False, False]


def test_select_ignores_validation_labels_and_picks_the_best_training_f1(cli, patched):  # noqa: F811
    for rank in ("score", "truth"):
        chosen = []
        for val_labels in (None, 0):  # the second project has every validation label flipped to failure
            make_project(cli.project, n=40, val_labels=val_labels)
            r = cli("graph", "--subdiv", "3", "--steps", "1", "--delta", "0.6", "--select", "--select-subdiv", "3,4",
                    "--select-steps", "1,3", "--select-rank", rank)
            assert r.exit_code == 0, r.output
            mg = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())
            sel = mg["selection"]
            assert len(sel["candidates"]) == 2 * 2 * 2 * 4  # subdiv x steps x delta x labelling
            if rank == "score":  # the truth rank trades a little training F1 for a truer graph (test_selection_rank)
                best = max(c["train_f1"] for c in sel["candidates"])
                assert sel["chosen"]["train_f1"] == best
            assert mg["subdiv"] == sel["chosen"]["subdiv"] and mg["steps"] == sel["chosen"]["steps"]
            chosen.append(sel["chosen"])
        assert chosen[0] == chosen[1]
    # the configured setting (a huge δ: one Morse set) is worse than the chosen one on the training split
    first = sel["candidates"][0]
    assert (first["subdiv"], first["steps"], first["delta_rule"]) == (3, 1, "set")
    assert sel["chosen"]["train_f1"] > first["train_f1"]
    assert cli("roa").exit_code == 0
    r = cli("score", "--split", "train")
    assert r.exit_code == 0, r.output
    score = json.loads((cli.project / "models/vmorals/score/score_train.json").read_text())
    assert abs(score["methods"]["morse_graph"]["f1"] - sel["chosen"]["train_f1"]) < 1e-9
    assert score["rule"]["ambiguous"] == sel["chosen"]["ambiguous"]


def test_select_rejects_bad_candidate_lists(cli, patched):  # noqa: F811
    make_project(cli.project)
    r = cli("graph", "--select", "--select-steps", "3,x")
    assert r.exit_code != 0 and "comma-separated" in r.output and "Traceback" not in r.output


def test_selection_metrics_on_a_confusion():
    from vmorals_cli.metrics import binary_metrics
    from vmorals_cli.metrics import selection_metric

    y = np.array([1] * 8 + [0] * 2)
    always = binary_metrics(y, np.ones(10, dtype=bool))  # predicts the majority everywhere
    assert selection_metric(always, "f1") > 0.88
    assert selection_metric(always, "mcc") == 0.0 and selection_metric(always, "balanced") == 0.5
    pred = np.array([1] * 6 + [0] * 2 + [0, 1], dtype=bool)  # tp 6, fn 2, tn 1, fp 1
    m = binary_metrics(y, pred)
    assert abs(selection_metric(m, "balanced") - 0.5 * (6 / 8 + 1 / 2)) < 1e-12
    assert abs(selection_metric(m, "mcc") - (6 * 1 - 1 * 2) / np.sqrt(7 * 8 * 2 * 3)) < 1e-12


def test_select_metric_ranks_the_candidates(cli, patched):  # noqa: F811
    make_project(cli.project, n=40)
    r = cli("graph", "--subdiv", "3", "--steps", "1", "--select", "--select-subdiv", "3,4", "--select-steps", "1,3",
            "--select-metric", "mcc", "--select-rank", "score")
    assert r.exit_code == 0, r.output
    sel = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())["selection"]
    assert {c["metric"] for c in sel["candidates"]} == {"mcc"}
    assert sel["chosen"]["train_score"] == max(c["train_score"] for c in sel["candidates"])
    # the truth rank compares the same metric on the basin-only predictions
    r = cli("graph", "--subdiv", "3", "--steps", "1", "--select", "--select-subdiv", "3,4", "--select-steps", "1,3",
            "--select-metric", "mcc")
    sel = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())["selection"]
    eligible = [c["train_basin_score"] for c in sel["candidates"] if c["outcomes_as_attractors"]]
    assert sel["chosen"]["train_basin_score"] >= max(eligible) - 0.02
    r = cli("graph", "--select", "--select-metric", "auc")
    assert r.exit_code != 0 and "--select-metric must be one of" in r.output and "Traceback" not in r.output


def test_default_candidates_and_a_grid_too_big_is_skipped(cli, patched, monkeypatch):  # noqa: F811
    from types import SimpleNamespace

    import vmorals_cli.graph as graph_mod
    from vmorals_cli.selection import candidate_settings

    cands = candidate_settings(SimpleNamespace(subdiv=6, steps=12, delta=0.0, select_subdiv="", select_steps=""))
    assert cands[0] == (6, 12, 0.0) and len(cands) == 5 * 7 * 2 and len(set(cands)) == len(cands)
    assert {k for k, _, _ in cands} == {3, 4, 5, 6, 7} and {r for _, r, _ in cands} == {1, 2, 3, 6, 12, 24, 48}
    assert {k for k, _, _ in candidate_settings(SimpleNamespace(subdiv=1, steps=1, delta=0.1, select_subdiv="",
                                                                select_steps=""))} == {1, 2}
    make_project(cli.project, n=40)
    real = graph_mod.estimate_bytes
    monkeypatch.setattr(graph_mod, "estimate_bytes", lambda grid, n: 1e15 if grid.subdiv > 3 else real(grid, n))
    r = cli("graph", "--subdiv", "3", "--steps", "1", "--select", "--select-subdiv", "4,3", "--select-steps", "1,3")
    assert r.exit_code == 0, r.output
    sel = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())["selection"]
    assert {c["subdiv"] for c in sel["candidates"]} == {3}
    assert {s["subdiv"] for s in sel["skipped"]} == {4} and "GB" in sel["skipped"][0]["reason"]


def test_morse_sets_of_groups_cells_by_their_set():
    from vmorals_cli.labelling import morse_sets_of

    sets = morse_sets_of(np.array([-1, 2, 0, 0, -1, 1, 2, 2]), 4)
    assert [x.tolist() for x in sets] == [[2, 3], [5], [1, 6, 7], []]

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
            assert len(sel["candidates"]) == 2 * 2 * 2 * 6  # subdiv x steps x delta x labelling (2 terminal x 3 ambiguous rules)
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


def _two_sinks():
    """0 (self-loop, attractor) <- 3; 1 (self-loop, attractor) <- 2."""
    edges = [(0, 0), (1, 1), (2, 1), (3, 0)]
    r, c = zip(*edges)
    return sp.csr_matrix((np.ones(len(edges)), (r, c)), shape=(4, 4))


def test_an_attractor_no_final_latent_reaches_is_labelled_by_the_trajectories_passing_through_it():
    from vmorals_cli.labelling import passing_counts

    adj = _two_sinks()
    d = ms.morse_decomposition(adj)
    assert len(d.attractors) == 2
    a0, a1 = int(d.morse_of_cell[0]), int(d.morse_of_cell[1])
    terms = terminal_sets(d.attractors, d.morse_of_cell, np.array([0, 0, 0]), "attractors")
    b = ms.basins(adj, d.morse_sets, terms)
    # three trajectories end in cell 0: two failures, one success; none ends in cell 1
    final_pos, labels = np.array([0, 0, 0]), np.array([0, 0, 1])
    plain = label_terminals(terms, d.morse_of_cell, b.basin, final_pos, labels)
    assert plain["counts"][a1] == [0, 0] and plain["success"] == {a0: False, a1: False} and plain["passing"] == {}
    # every latent of those trajectories: the success (id 7) passes through cells 2 and 1 (twice in cell 1), a
    # failure (id 5) through cell 1 once; so two trajectories pass cell 1: one success, one failure -> a tie
    pos = np.array([2, 1, 1, 0, 3, 1, 0, 3, 0])
    traj = np.array([7, 7, 7, 7, 5, 5, 5, 6, 6])
    y = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0])
    assert passing_counts(a1, d.morse_of_cell, pos, traj, y) == [1, 1]  # each trajectory once
    tie = label_terminals(terms, d.morse_of_cell, b.basin, final_pos, labels, (pos, traj, y))
    assert tie["passing"] == {a1: [1, 1]} and tie["success"][a1] is False  # ties mean failure
    # without the failure's visit, cell 1 is passed by the success alone: a success set, decided on those votes
    pos[5] = 0
    lab = label_terminals(terms, d.morse_of_cell, b.basin, final_pos, labels, (pos, traj, y))
    assert lab["success"] == {a0: False, a1: True} and lab["votes"][a1] == [1, 0]
    assert lab["counts"][a1] == [0, 0] and lab["votes"][a0] == lab["counts"][a0] == [1, 2]
    # a start in cell 2 (basin of the cell-1 sink) is now predicted success; cell 3 stays failure
    assert list(cell_success(b.reach, terms, {a1}, lab["votes"], "weighted")) == [False, True, True, False]
    # a set that final latents reach keeps their label, whatever passes through it
    held = label_terminals(terms, d.morse_of_cell, b.basin, np.array([0, 0, 1]), np.array([0, 0, 0]), (pos, traj, y))
    assert held["passing"] == {} and held["success"] == {a0: False, a1: False}


def test_the_drawn_morse_graph_marks_a_set_labelled_by_passing_trajectories():
    from vmorals_cli.dot import morse_graph_dot

    mg = {"morse_sets": [{"id": 0, "size": 3}, {"id": 1, "size": 1}], "attractors": [0, 1], "edges": []}
    text = morse_graph_dot(mg, {0: False, 1: True}, terminals=[0, 1], passing={1})
    node1 = next(line for line in text.splitlines() if line.strip().startswith("1 ["))
    node0 = next(line for line in text.splitlines() if line.strip().startswith("0 ["))
    assert "attractor: success\\n(passing)" in node1 and "(passing)" not in node0


def test_the_passing_latents_are_looked_up_only_when_a_set_no_final_latent_reaches_exists():
    adj = _two_sinks()
    d = ms.morse_decomposition(adj)
    terms = terminal_sets(d.attractors, d.morse_of_cell, np.array([0, 1]), "attractors")
    b = ms.basins(adj, d.morse_sets, terms)
    calls = []

    def lazy():
        calls.append(1)
        return np.array([1]), np.array([0]), np.array([1])

    label_terminals(terms, d.morse_of_cell, b.basin, np.array([0, 1]), np.array([0, 1]), lazy)
    assert calls == []  # both sinks hold a final latent
    lab = label_terminals(terms, d.morse_of_cell, b.basin, np.array([0, 0]), np.array([0, 1]), lazy)
    assert calls == [1] and lab["success"][int(d.morse_of_cell[1])] is True

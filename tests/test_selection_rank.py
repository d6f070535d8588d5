"""graph --select's ranking: "truth" requires both outcomes as (non-trivial) attractors and prefers few non-trivial
Morse sets and fine grids among candidates near the best training score; "score" is the training score alone."""

from __future__ import annotations

import json

from vmorals_cli.selection import choose

from test_graph_stage import make_project, patched  # noqa: F401  (the bistable dynamics fixture)


def row(score, both=True, nontrivial=3, subdiv=4):
    return {"train_score": score, "outcomes_as_attractors": both, "nontrivial": nontrivial, "subdiv": subdiv}


def test_score_rank_takes_the_best_training_score_earliest_on_ties():
    table = [row(0.9), row(0.95, both=False), row(0.95)]
    assert choose(table, "score") == (1, "")


def test_truth_rank_requires_both_outcomes_and_prefers_few_sets_then_fine_grids():
    table = [
        row(0.99, both=False),  # the best score, but the graph does not separate the outcomes
        row(0.95, nontrivial=5, subdiv=6),
        row(0.94, nontrivial=2, subdiv=4),  # within 0.02 of 0.95, fewer non-trivial Morse sets
        row(0.94, nontrivial=2, subdiv=5),  # the same, on a finer grid: chosen
        row(0.80, nontrivial=1, subdiv=7),  # too far below the best eligible score
    ]
    assert choose(table, "truth") == (3, "")


def test_truth_rank_scores_the_graph_alone_and_prefers_closed_attractors():
    table = [
        # the best score with fallbacks, but most of its starts lie outside a unique basin
        {**row(0.99, nontrivial=2), "train_basin_score": 0.80},
        {**row(0.95, nontrivial=2, subdiv=6), "train_basin_score": 0.95, "closed": False},  # paths leave the model
        {**row(0.94, nontrivial=3, subdiv=5), "train_basin_score": 0.94, "closed": True},  # chosen
    ]
    assert choose(table, "truth") == (2, "")
    table[1]["closed"] = True  # then the fewest non-trivial Morse sets wins again
    assert choose(table, "truth") == (1, "")


def test_truth_rank_without_a_true_graph_falls_back_and_says_so():
    pick, note = choose([row(0.9, both=False), row(0.7, both=False)], "truth")
    assert pick == 0 and "no candidate graph has both outcomes as attractors" in note
    assert choose([], "truth") == (None, "")


def test_select_on_the_bistable_map_chooses_a_true_graph(cli, patched):  # noqa: F811
    make_project(cli.project)
    r = cli("graph", "--select", "--subdiv", "4", "--steps", "3", "--select-subdiv", "4,3", "--select-steps", "2,3")
    assert r.exit_code == 0, r.output
    mg = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())
    sel = mg["selection"]
    assert sel["rank"] == "truth" and "fallback" not in sel
    assert sel["chosen"]["outcomes_as_attractors"] and sel["chosen"]["terminals"] == "attractors"
    assert all("nontrivial" in c and "closed" in c and "train_basin_score" in c for c in sel["candidates"])
    bad = cli("graph", "--select", "--select-rank", "best")
    assert bad.exit_code == 2 and "--select-rank must be one of truth, score" in bad.output


def test_the_chosen_graph_takes_its_best_ambiguous_rule_ties_to_the_earlier():
    def lab(score, ambiguous, subdiv, nontrivial):
        return {**row(score, nontrivial=nontrivial, subdiv=subdiv), "ambiguous": ambiguous, "steps": 12,
                "delta": 0.0, "delta_rule": "set", "terminals": "attractors", "train_basin_score": 0.95}

    table = [lab(0.95, "strict", 6, 5), lab(0.97, "weighted", 6, 5), lab(0.97, "orbit", 6, 5),
             lab(0.95, "strict", 7, 3), lab(0.96, "weighted", 7, 3), lab(0.97, "orbit", 7, 3)]
    # the graph: subdiv 7 (fewer non-trivial sets; the rule changes no graph measure); then its best rule
    assert choose(table, "truth") == (5, "")
    table[5]["train_score"] = 0.96  # a tie with weighted: the earlier rule
    assert choose(table, "truth") == (4, "")
    table[4]["train_score"] = table[5]["train_score"] = 0.95
    assert choose(table, "truth") == (3, "")
    table[3]["terminals"] = "data"  # another terminal rule is another labelling: not a row of this graph
    table[4]["train_score"] = 0.97  # better, but of the other labelling: not taken
    assert choose(table, "truth")[0] == 3


def test_select_tries_the_orbit_rule_and_score_follows_the_starts_ld_orbits(cli, patched):  # noqa: F811
    """On the bistable map (the fixture's LD is the true dynamics) each start's own orbit goes to its true end, so
    the orbit rule gets every start of an ambiguous cell right, where strict calls them failures."""
    make_project(cli.project, n=40)
    assert cli("graph", "--select", "--subdiv", "3", "--steps", "1", "--select-subdiv", "3",
               "--select-steps", "1").exit_code == 0
    sel = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())["selection"]
    rules = {c["ambiguous"] for c in sel["candidates"]}
    assert rules == {"strict", "weighted", "orbit"}
    assert cli("roa").exit_code == 0
    scores = {}
    for rule in ("strict", "orbit"):
        r = cli("score", "--split", "all", "--ambiguous", rule)
        assert r.exit_code == 0, r.output
        scores[rule] = json.loads((cli.project / "models/vmorals/score/score_all.json").read_text())
    strict, orbit = (scores[k]["methods"]["morse_graph"]["confusion"] for k in ("strict", "orbit"))
    assert scores["orbit"]["cases"]["ambiguous"] > 0  # the coarse grid leaves starts in ambiguous cells
    assert orbit["fn"] == 0 and orbit["fp"] == 0 and strict["fn"] > 0
    # the graph's own count is the same under both rules: the orbit rule moves no start into a basin
    assert scores["orbit"]["methods"]["morse_graph_basin_only"] == scores["strict"]["methods"]["morse_graph_basin_only"]
    assert scores["orbit"]["rule"]["ambiguous"] == "orbit" and "orbit" in scores["orbit"]["rule"]["text"]
    bad = cli("score", "--ambiguous", "path")
    assert bad.exit_code == 2 and "orbit" in bad.output

"""Score rules (ambiguous / outside cells), metrics with undefined values, and the numpy baselines."""

from __future__ import annotations

import numpy as np
import pytest

from vmorals_cli.morse.grid import unit_grid
from vmorals_cli.labelling import morse_predict
from vmorals_cli.metrics import binary_metrics, knn_baseline, logistic_baseline, majority_baseline
from vmorals_cli.score import authors_count

# 2x2 grid over [-1,1]^2: cells 0 (x<0,y<0), 1 (x<0,y>0), 2 (x>0,y<0), 3 (x>0,y>0).
GRID = unit_grid(2, 1)
CELLS = np.array([0, 1, 2, 3])
# Attractor 7 (success) and 9 (failure). Cell 0 -> 7, cell 1 -> 9, cell 2 -> both, cell 3 -> none.
REACH = np.array([[True, False], [False, True], [True, True], [False, False]])
ATT = [7, 9]
Z0 = np.array([[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5], [0.1, 0.9], [-1.5, -0.5]])


def test_rules_for_unique_ambiguous_and_outside_cells():
    pred, case = morse_predict(GRID, CELLS, REACH, ATT, {7}, Z0, "strict", "nearest")
    assert case.tolist() == ["basin", "basin", "ambiguous", "outside", "outside"]
    # cell 3's z0 (0.1, 0.9) is nearest to cell 1 (failure); (-1.5, -0.5) outside the grid nearest to cell 0.
    assert pred.tolist() == [True, False, False, False, True]
    pred, _ = morse_predict(GRID, CELLS, REACH, ATT, {7}, Z0, "lenient", "failure")
    assert pred.tolist() == [True, False, True, False, False]
    pred, _ = morse_predict(GRID, CELLS, REACH, ATT, {7, 9}, Z0, "strict", "nearest")
    assert pred.tolist() == [True, True, True, True, True]


def test_authors_lenient_count_reads_the_label_and_drops_starts_outside():
    # true labels: cell 0 success (reaches 7: right), cell 1 success (reaches only 9: wrong), cell 2 failure
    # (reaches 9 too: right), cell 3 success (reaches nothing: wrong), outside the grid: dropped
    y = np.array([1, 1, 0, 1, 0])
    pred, kept = authors_count(GRID, CELLS, REACH, ATT, {7}, Z0, y)
    assert kept.tolist() == [True, True, True, True, False]
    assert pred[kept].tolist() == [True, False, False, False]
    # an ambiguous cell is right for either label: the count is lenient where the strict rule is not
    pred, _ = authors_count(GRID, CELLS, REACH, ATT, {7}, Z0, np.array([1, 1, 1, 1, 0]))
    assert pred[2] and not morse_predict(GRID, CELLS, REACH, ATT, {7}, Z0, "strict", "nearest")[0][2]


def test_metrics_and_undefined_values():
    m = binary_metrics(np.array([1, 1, 0, 0, 1]), np.array([1, 0, 1, 0, 1]))
    assert m["confusion"] == {"tp": 2, "fp": 1, "fn": 1, "tn": 1}
    assert m["precision"] == pytest.approx(2 / 3) and m["recall"] == pytest.approx(2 / 3)
    assert m["f1"] == pytest.approx(2 / 3) and m["accuracy"] == pytest.approx(0.6)
    none_pred = binary_metrics(np.array([1, 0]), np.array([0, 0]))
    assert none_pred["precision"] is None and none_pred["f1"] == 0.0  # a real 0: there was a success to find
    no_pos = binary_metrics(np.array([0, 0]), np.array([0, 1]))
    assert no_pos["recall"] is None and no_pos["f1"] is None


def test_baselines():
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(60, 2))
    y = (x[:, 0] + 0.5 * x[:, 1] > 0.2).astype(int)
    xt = rng.uniform(-1, 1, size=(40, 2))
    yt = (xt[:, 0] + 0.5 * xt[:, 1] > 0.2).astype(int)
    assert np.mean(logistic_baseline(x, y, xt) == yt) >= 0.9
    assert np.mean(knn_baseline(x, y, xt, 5) == yt) >= 0.85
    assert majority_baseline(y, 3).tolist() == [bool(np.mean(y) >= 0.5)] * 3
    assert knn_baseline(x, y, x[:5], 1).tolist() == y[:5].astype(bool).tolist()


def test_the_orbit_rule_follows_an_ambiguous_start_until_it_enters_a_unique_basin():
    from vmorals_cli.labelling import ORBIT_STEPS, orbit_points

    # starts: cell 0 (basin of 7), and three in the ambiguous cell 2
    z0 = np.array([[-0.5, -0.5], [0.5, -0.5], [0.6, -0.6], [0.7, -0.7]])
    orbit = np.array([
        # step 1: start 1 still in cell 2, start 2 in cell 1 (basin of 9), start 3 outside the grid
        [[0.5, 0.5], [0.5, -0.4], [-0.5, 0.5], [3.0, 3.0]],
        # step 2: start 1 in cell 0 (basin of 7); start 3 in cell 3, which reaches nothing; start 0 never looked at
        [[0.5, 0.5], [-0.5, -0.5], [-0.5, -0.5], [0.5, 0.5]],
    ])
    pred, case = morse_predict(GRID, CELLS, REACH, ATT, {7}, z0, "orbit", "nearest", orbit=orbit)
    assert case.tolist() == ["basin", "ambiguous", "ambiguous", "ambiguous"]  # the start's own cell's case
    # start 1: success (its first unique basin is 7's); start 2: failure (9's, not the later 7); start 3: never in a
    # unique basin: strict (cell 2 reaches a failure set)
    assert pred.tolist() == [True, True, False, False]
    strict, _ = morse_predict(GRID, CELLS, REACH, ATT, {7}, z0, "strict", "nearest")
    assert strict.tolist() == [True, False, False, False]
    # the orbits may come from a function (called only when an ambiguous start exists)
    calls = []
    lazy = lambda: calls.append(1) or orbit  # noqa: E731
    assert morse_predict(GRID, CELLS, REACH, ATT, {7}, z0, "orbit", "nearest", orbit=lazy)[0].tolist() == pred.tolist()
    morse_predict(GRID, CELLS, REACH, ATT, {7}, z0[:1], "orbit", "nearest", orbit=lazy)
    assert len(calls) == 1
    with pytest.raises(ValueError, match="orbit"):
        morse_predict(GRID, CELLS, REACH, ATT, {7}, z0, "orbit", "nearest")
    # orbit_points: g applied K = ceil(ORBIT_STEPS / R) times, each point kept
    pts = orbit_points(lambda z: z * 0.5, z0, steps=ORBIT_STEPS // 4)
    assert pts.shape == (4, 4, 2)
    np.testing.assert_allclose(pts[0], z0 * 0.5)
    np.testing.assert_allclose(pts[3], z0 / 16)
    assert orbit_points(lambda z: z, z0, steps=ORBIT_STEPS + 1).shape[0] == 1

"""Which Morse sets end a trajectory ("terminal sets"), which of them mean success, and the per-cell prediction.

Shared by `roa`, `score` and the graph stage's selection (`graph --select`). All functions are pure.
The prediction for an initial latent (``morse_predict``) follows the decision rule written out in score.py.

Terminal sets (``terminals=``):
- ``"attractors"``: the attractors of the Morse graph (the paper's rule) whose Conley index is non-trivial
  (``map_attractors``). A leaf of the Morse graph with a trivial index is not an attractor of the map: F maps part
  of it onto cells whose paths leave the model, and its homology says it isolates nothing. It ends no path, takes
  no basin and no outcome, and the drawn Morse graph hides it. Only when every attractor is trivial are they all
  kept, and roa says so in one line and records it.
- ``"data"``: the attractors plus every Morse set whose cells hold more than ``min_share`` (5 %) of the labelling
  final latents. Why: an outer approximation can leak, so the Morse set where the failed trajectories end has an
  edge on into the success attractor and is not a leaf; the attractor rule then sees one attractor and labels all
  of it failure. The data say the trajectories end in that set, so paths are cut there (morse.basins).

Success (the paper's "L_s vs L_f" majority rule): every labelling final latent is assigned to the terminal set whose
cells hold it, else to the unique terminal basin of its cell, else to none (counted as unassigned). A terminal set
is a success set when it holds strictly more final latents of successful than of failed trajectories (ties mean
failure).

A terminal set that no final latent reaches (0 = 0) is an attractor of the learned map where no trajectory ends:
LD has a sink, or a flow slower than the grid resolves, where the real trajectories only pass. The paper's rule
calls it failure, which then takes every start of its basin for failure. With ``passing`` (the cell of every latent
of the labelling trajectories, and its trajectory) such a set is labelled instead by the trajectories that pass
through its cells, each counted once: success when more of them succeeded than failed (ties, and none passing, mean
failure). The result says which sets were so labelled (``passing``), and roa says so in one line. The paper's
fixed-setting rule (score's ``morse_graph_paper_rules``) keeps the final latents alone.

A cell reaching several terminal sets (``ambiguous=``): ``"strict"`` predicts success iff every one is a success
set, ``"lenient"`` iff any is, ``"weighted"`` iff the final latents held by the sets it reaches are more often
successes than failures, ``"orbit"`` follows the start's own LD orbit (``orbit_points``: LD^R applied to the point,
not to its cell) until it enters a cell of a unique basin and predicts that basin's outcome (strict where the orbit
enters none within ``ORBIT_STEPS`` LD steps). Why: the cell graph is an outer approximation, so a cell whose image
straddles the boundary reaches both outcomes, while the point itself has one orbit; in a unique basin the graph's
prediction is LD's own (docs/graph.md, "score — the decision rule").
"""

from __future__ import annotations

from typing import Any, Callable, Union

import numpy as np

from .morse.grid import Grid, cell_positions

__all__ = ["TERMINAL_RULES", "AMBIGUOUS_RULES", "map_attractors", "trivial_sets", "morse_sets_of", "terminal_sets", "label_terminals", "label_graph", "passing_counts", "passing_of",
           "cell_success", "morse_predict", "CellRule", "drawn_morse_sets", "chosen_rule", "orbit_points", "orbit_length", "ORBIT_STEPS"]

TERMINAL_RULES = ("attractors", "data")
#: label_terminals' ``passing``: (cell positions, trajectory ids, trajectory labels) of every latent, or a function
#: returning them (the positions cost a lookup per latent, so callers pass it lazily)
Passing = Union[tuple[np.ndarray, np.ndarray, np.ndarray], Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]]]
AMBIGUOUS_RULES = ("strict", "lenient", "weighted", "orbit")
MIN_SHARE = 0.05
#: The orbit rule follows a start for at most this many LD steps (ceil(ORBIT_STEPS / R) applications of LD^R).
ORBIT_STEPS = 400


def map_attractors(attractors: list[int], trivial: set[int]) -> tuple[list[int], list[int]]:
    """(the attractors that end paths, the trivial ones left out): the attractors whose Conley index is non-trivial
    (``trivial`` = the ids of the Morse sets with a trivial index, morse.conley); all of them, and none left out,
    when every attractor is trivial (the caller says so: module doc)."""
    atts = [int(a) for a in attractors]
    kept = [a for a in atts if a not in trivial]
    if not kept:
        return atts, []
    return kept, [a for a in atts if a in trivial]


def trivial_sets(morse_graph: dict[str, Any]) -> set[int]:
    """The ids of morse_graph.json's Morse sets with a trivial index (none in files written without the index)."""
    return {int(m["id"]) for m in morse_graph.get("morse_sets", []) if m.get("trivial", False)}


def morse_sets_of(morse_of_cell: np.ndarray, num_sets: int) -> list[np.ndarray]:
    """The sorted cell positions of each Morse set, from the per-cell Morse set ids (-1 = in none) of graph.npz."""
    moc = np.asarray(morse_of_cell)
    inside = np.flatnonzero(moc >= 0)
    order = inside[np.argsort(moc[inside], kind="stable")]
    bounds = np.searchsorted(moc[order], np.arange(num_sets + 1))
    return [order[bounds[i]:bounds[i + 1]] for i in range(num_sets)]


def terminal_sets(
    attractors: list[int], morse_of_cell: np.ndarray, final_pos: np.ndarray, rule: str, min_share: float = MIN_SHARE
) -> list[int]:
    """Sorted Morse set ids that end paths under ``rule`` (module doc); ``final_pos`` = cell positions, -1 outside."""
    if rule not in TERMINAL_RULES:
        raise ValueError(f"unknown terminal rule {rule!r}")
    out = {int(a) for a in attractors}
    if rule == "data" and final_pos.size:
        inside = final_pos[final_pos >= 0]
        held = morse_of_cell[inside]
        held = held[held >= 0]
        if held.size:
            ids, n = np.unique(held, return_counts=True)
            out |= {int(i) for i, c in zip(ids, n) if c > min_share * final_pos.size}
    return sorted(out)


def label_terminals(
    terminals: list[int], morse_of_cell: np.ndarray, basin: np.ndarray, final_pos: np.ndarray, labels: np.ndarray,
    passing: Passing | None = None,
) -> dict[str, Any]:
    """Majority rule (module doc): {"success": {t: bool}, "counts": {t: [n_success, n_failure]} (final latents),
    "votes": the counts the label was decided on (the final latents', or for a set none reaches, with ``passing``
    = (cell position of each latent, -1 outside; its trajectory id; its trajectory's label), or a function
    returning them, called only when such a set exists: the passing trajectories'), "passing": {t: [n_success,
    n_failure]} of the sets labelled so, "unassigned"}."""
    term = set(int(a) for a in terminals)
    counts = {int(a): [0, 0] for a in terminals}
    unassigned = 0
    for p, y in zip(final_pos, labels):
        a = -1
        if p >= 0:
            m = int(morse_of_cell[p])
            a = m if m in term else int(basin[p])
        if a < 0:
            unassigned += 1
            continue
        counts[a][0 if int(y) == 1 else 1] += 1
    votes = {a: list(c) for a, c in counts.items()}
    passed: dict[int, list[int]] = {}
    empty = [a for a, c in counts.items() if c == [0, 0]]
    if passing is not None and empty:
        data = passing() if callable(passing) else passing
        for a in empty:
            passed[a] = votes[a] = passing_counts(a, morse_of_cell, *data)
    success = {a: c[0] > c[1] for a, c in votes.items()}
    return {"success": success, "counts": counts, "votes": votes, "passing": passed, "unassigned": unassigned}


def passing_counts(
    morse_set: int, morse_of_cell: np.ndarray, pos: np.ndarray, traj: np.ndarray, labels: np.ndarray
) -> list[int]:
    """[n_success, n_failure] of the trajectories with a latent in ``morse_set``'s cells, each trajectory once
    (``pos``: each latent's cell position, -1 outside; ``traj``, ``labels``: its trajectory and that one's label)."""
    pos = np.asarray(pos)
    inside = pos >= 0
    hit = np.zeros(pos.shape, dtype=bool)
    hit[inside] = np.asarray(morse_of_cell)[pos[inside]] == morse_set
    ids, first = np.unique(np.asarray(traj)[hit], return_index=True)
    y = np.asarray(labels)[hit][first]
    return [int(np.sum(y == 1)), int(np.sum(y != 1))]


def label_graph(
    adjacency: Any, morse_sets: list[np.ndarray], attractors: list[int], morse_of_cell: np.ndarray,
    final_pos: np.ndarray, labels: np.ndarray, rule: str, passing: Passing | None = None,
) -> tuple[list[int], Any, dict[str, Any]]:
    """(terminal sets, their basins (morse.Basins), label_terminals' result) of one cell graph under ``rule``."""
    from .morse import morse as ms

    terminals = terminal_sets(attractors, morse_of_cell, final_pos, rule)
    b = ms.basins(adjacency, morse_sets, terminals)
    return terminals, b, label_terminals(terminals, morse_of_cell, b.basin, final_pos, labels, passing)


def passing_of(grid: Grid, cells: np.ndarray, lat: dict[str, np.ndarray], ids: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``passing`` for label_terminals from latents.npz: every latent of the trajectories ``ids`` (their cell
    positions, trajectory ids, trajectory labels)."""
    sel = np.isin(lat["traj"], np.asarray(ids))
    traj = lat["traj"][sel]
    order = np.argsort(lat["traj_index"], kind="stable")
    labels = np.asarray(lat["traj_label"])[order][np.searchsorted(lat["traj_index"][order], traj)]
    return cell_positions(grid, cells, lat["z"][sel].astype(np.float64)), traj, labels.astype(np.int64)


def cell_success(
    reach: np.ndarray, terminals: list[int], success: set[int], counts: dict[int, list[int]] | None, ambiguous: str
) -> np.ndarray:
    """(C,) bool: the prediction for a start in each cell (module doc); False where a cell reaches nothing."""
    if ambiguous not in AMBIGUOUS_RULES:
        raise ValueError(f"unknown ambiguous rule {ambiguous!r}")
    succ_col = np.array([int(a) in success for a in terminals], dtype=bool)
    nreach = reach.sum(axis=1)
    if ambiguous in ("strict", "orbit"):  # orbit: per cell as strict; morse_predict moves its starts (module doc)
        return (nreach > 0) & np.all(reach <= succ_col[None, :], axis=1)
    if ambiguous == "lenient":
        return np.any(reach & succ_col[None, :], axis=1)
    if counts is None:
        raise ValueError("the weighted rule needs the final-latent counts of the terminal sets")
    c = np.array([counts.get(int(a), [0, 0]) for a in terminals], dtype=np.float64).reshape(len(terminals), 2)
    r = reach.astype(np.float64)
    # in one basin this is that set's majority label (ties -> failure, as in label_terminals); no set: 0 > 0 fails
    return r @ c[:, 0] > r @ c[:, 1]


class CellRule:
    """The decision rule of one labelled cell graph, with what every start needs precomputed (each cell's reach
    count and prediction, the nearest-cell tree of ``outside="nearest"``): :meth:`predict` gives
    :func:`morse_predict`'s answer for any number of starts, at the cost of a lookup per start."""

    def __init__(self, grid: Grid, cells: np.ndarray, reach: np.ndarray, attractors: list[int], success: set[int],
                 ambiguous: str = "strict", outside: str = "nearest", counts: dict[int, list[int]] | None = None):
        self.grid, self.cells, self.ambiguous, self.outside = grid, cells, ambiguous, outside
        self.attractors = [int(a) for a in attractors]
        self.nreach = reach.sum(axis=1)
        self.cell_pred = cell_success(reach, attractors, success, counts, ambiguous)
        #: the terminal set of each cell with a unique basin, -1 elsewhere
        self.cell_terminal = np.full(len(cells), -1, dtype=np.int64)
        unique = self.nreach == 1
        if unique.any():
            self.cell_terminal[unique] = np.asarray(self.attractors)[np.argmax(reach[unique], axis=1)]
        #: the valid cells reaching a terminal set: the candidates of ``outside="nearest"``
        self.candidates = np.flatnonzero(self.nreach > 0)
        self._tree = None

    def nearest(self, z: np.ndarray) -> np.ndarray:
        """Positions (among ``cells``) of the candidate cells whose centres are nearest to the points ``z``."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.grid.cell_centers(self.cells[self.candidates]))
        return self.candidates[self._tree.query(np.asarray(z, dtype=np.float64))[1]]

    def predict(self, z0: np.ndarray, orbit: np.ndarray | Callable[[], np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(prediction (n,) bool, case (n,) str, the position of the cell that decided each start (-1: none))."""
        if self.ambiguous == "orbit" and orbit is None:
            raise ValueError("the orbit rule needs the starts' LD orbits (orbit_points)")
        nreach, cell_pred = self.nreach, self.cell_pred
        pos = cell_positions(self.grid, self.cells, z0)
        has = np.zeros(len(z0), dtype=bool)
        has[pos >= 0] = nreach[pos[pos >= 0]] > 0
        case = np.where(has, np.where(nreach[np.maximum(pos, 0)] == 1, "basin", "ambiguous"), "outside")
        pred = np.zeros(len(z0), dtype=bool)
        pred[has] = cell_pred[pos[has]]
        decided = np.where(has, pos, -1)
        miss = ~has
        if self.outside == "nearest" and np.any(miss) and self.candidates.size:
            j = self.nearest(np.asarray(z0, dtype=np.float64)[miss])
            pred[miss] = cell_pred[j]
            decided[miss] = j
        left = np.flatnonzero(case == "ambiguous") if self.ambiguous == "orbit" else np.zeros(0, dtype=np.int64)
        if left.size:
            for points in (orbit() if callable(orbit) else orbit):  # the first point of each orbit in a unique basin
                at = cell_positions(self.grid, self.cells, np.asarray(points, dtype=np.float64)[left])
                done = at >= 0
                done[done] = nreach[at[done]] == 1
                pred[left[done]] = cell_pred[at[done]]
                decided[left[done]] = at[done]
                left = left[~done]
                if not left.size:
                    break
        return pred, case, decided


def morse_predict(
    grid: Grid,
    cells: np.ndarray,
    reach: np.ndarray,
    attractors: list[int],
    success: set[int],
    z0: np.ndarray,
    ambiguous: str = "strict",
    outside: str = "nearest",
    counts: dict[int, list[int]] | None = None,
    orbit: np.ndarray | Callable[[], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(prediction (n,) bool, case (n,) str: 'basin' | 'ambiguous' | 'outside') by the module's rule.

    ``attractors`` are the terminal sets (the columns of ``reach``); ``counts`` their [success, failure] final
    latents (the weighted rule needs them); ``orbit`` the starts' LD orbits (``orbit_points``, or a function
    returning them; the orbit rule needs them). The case is the start's own cell's: an ambiguous start that the
    orbit rule resolves stays "ambiguous" (the basin-only count does not take it). Many calls on one graph:
    :class:`CellRule`."""
    pred, case, _ = CellRule(grid, cells, reach, attractors, success, ambiguous, outside, counts).predict(z0, orbit)
    return pred, case


def orbit_length(steps: int) -> int:
    """K = ceil(ORBIT_STEPS / R): how many applications of LD^R the orbit rule follows."""
    return -(-ORBIT_STEPS // max(1, int(steps)))


def orbit_points(g: Callable[[np.ndarray], np.ndarray], z0: np.ndarray, steps: int, k: int | None = None
                 ) -> np.ndarray:
    """(K, n, d): the points g^k(z0), k = 1..K, for g = LD^``steps`` (graph.latent_map), K = ``k`` or
    orbit_length(steps): the orbits the orbit rule follows (morse_predict)."""
    z = np.asarray(z0, dtype=np.float64)
    out = np.empty((orbit_length(steps) if k is None else int(k), *z.shape))
    for i in range(out.shape[0]):
        z = np.asarray(g(z), dtype=np.float64)
        out[i] = z
    return out


def drawn_morse_sets(mg: dict[str, Any], morse_of_cell: np.ndarray, terminals: list[int]) -> np.ndarray:
    """The per-cell Morse set ids the ROA plot draws dark: -1 for the cells of a trivial Morse set (Conley index
    test) that is not a terminal set, which is drawn as the basin it lies in, as the drawn Morse graph hides it."""
    trivial = [i for i, m in enumerate(mg["morse_sets"]) if m.get("trivial") and i not in set(terminals)]
    return np.where(np.isin(morse_of_cell, trivial), -1, morse_of_cell)


def chosen_rule(mg: dict[str, Any], name: str, value: str, default: str) -> str:
    """``value``, or for "auto" the rule `graph --select` chose (morse_graph.json), else ``default``."""
    if value != "auto":
        return value
    return str(((mg.get("selection") or {}).get("chosen") or {}).get(name, default))

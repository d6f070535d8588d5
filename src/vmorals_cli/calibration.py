"""A confidence for the Morse graph's answer: its margin, a calibrated probability, conformal sets, a precision
mode and bootstrap intervals (pure functions over arrays; no project I/O).

- **Margin.** A start's signed distance to the Morse graph's decision boundary: the distance, in cell widths, from
  z0 to the centre of the nearest valid cell (one reaching a terminal set) whose own prediction is the other
  outcome, positive where the graph predicts success, negative where it predicts failure (:class:`Margin`). A start
  deep in a unique basin has a large margin, one on the edge of an ambiguous band a small one.
- **Probability.** Platt scaling of the margin, p = σ(a·tanh(m / 1 cell) + b) (Platt's smoothed targets), fitted on calibration
  starts that fitted nothing else (the validation split: the encoder, the dynamics and `graph --select` use the training split only).
- **Conformal sets** (split conformal, per class / Mondrian): for each outcome c, the non-conformity of a
  calibration start of class c is 1 − p̂(c | x); q̂_c is its ⌈(n_c + 1)(1 − α)⌉-th smallest value (1 when that
  exceeds n_c); the set of a new start is {c : 1 − p̂(c | x) ≤ q̂_c}, which holds its true outcome with probability
  at least 1 − α for each outcome, under exchangeability. A set of both outcomes, or of none, is *undetermined*.
- **Precision mode.** A success is decided where p̂ ≥ t_s, a failure where 1 − p̂ ≥ t_f; t is the smallest
  calibration confidence at which (right decisions) / (decisions + 1) ≥ P on the calibration starts: their
  precision with one more wrong decision counted, a finite-sample margin (the precision reached is measured on
  other starts: `predict --labels`). Elsewhere the answer is undetermined.
- **Measures.** Expected calibration error (10 equal-width bins, weighted by their counts), Brier score,
  reliability table, and percentile bootstrap intervals for F1 (and paired ones for a difference of F1 on the same
  starts).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .metrics import logistic_fit, logistic_proba

__all__ = ["Margin", "Calibration", "fit_calibration", "expected_calibration_error", "brier", "reliability",
           "conformal_quantiles", "prediction_sets", "precision_thresholds", "bootstrap_f1", "f1_of_counts",
           "cross_fitted", "confidence_measures", "margin_feature", "BINS", "MARGIN_CAP", "MARGIN_SCALE"]

#: Bins of the reliability table and of the expected calibration error.
BINS = 10
#: Margins are clipped to this many cell widths before scaling (far inside a basin, more distance says no more).
MARGIN_CAP = 16.0
#: Platt scaling reads tanh(margin / MARGIN_SCALE): the margin matters within a few cells of the boundary, and deep
#: inside a basin the probability levels off at that basin's own error rate (a logistic in the raw margin cannot do
#: both; docs/predict.md has the cross-fitted ECE of each)
MARGIN_SCALE = 1.0


def margin_feature(margin: np.ndarray, scale: float | None = None) -> np.ndarray:
    """(n, 1): the feature Platt scaling reads, tanh(margin / scale) (scale 0: the raw margin)."""
    scale = MARGIN_SCALE if scale is None else scale
    m = np.asarray(margin, dtype=np.float64).reshape(-1, 1)
    return m if scale == 0 else np.tanh(m / scale)


class Margin:
    """The signed margin (module doc) of starts on one labelled cell graph.

    ``centres`` (C, d): the centres of the valid cells that reach a terminal set; ``cell_success`` (C,) their own
    prediction; ``widths`` (d,): a cell's size per axis (distances are measured in cell widths)."""

    def __init__(self, centres: np.ndarray, cell_success: np.ndarray, widths: np.ndarray):
        from scipy.spatial import cKDTree

        self.widths = np.asarray(widths, dtype=np.float64)
        pts = np.asarray(centres, dtype=np.float64) / self.widths
        ok = np.asarray(cell_success, dtype=bool)
        self._trees = {True: cKDTree(pts[ok]) if ok.any() else None, False: cKDTree(pts[~ok]) if (~ok).any() else None}

    @classmethod
    def of_rule(cls, rule: Any) -> "Margin":
        """The margin on the cells of a :class:`~vmorals_cli.labelling.CellRule` (its candidates and their
        predictions)."""
        cand = rule.candidates
        return cls(rule.grid.cell_centers(rule.cells[cand]), rule.cell_pred[cand], rule.grid.h)

    def signed(self, z: np.ndarray, success: np.ndarray) -> np.ndarray:
        """(n,) float64: + distance to the nearest failure cell where ``success``, − distance to the nearest success
        cell elsewhere, clipped to ±MARGIN_CAP (the cap where the graph has no cell of the other outcome)."""
        z = np.asarray(z, dtype=np.float64).reshape(len(z), -1) / self.widths
        success = np.asarray(success, dtype=bool)
        out = np.full(len(z), MARGIN_CAP)
        for pred, other in ((True, False), (False, True)):
            sel = success == pred
            tree = self._trees[other]
            if sel.any() and tree is not None:
                out[sel] = np.minimum(tree.query(z[sel])[0], MARGIN_CAP)
        return np.where(success, out, -out)


@dataclass(frozen=True)
class Calibration:
    """Platt scaling of the margin and the Mondrian conformal quantiles, fitted on ``n`` calibration starts."""

    fit: tuple[np.ndarray, np.ndarray, np.ndarray]  # metrics.logistic_fit of the margin
    alpha: float
    q_success: float
    q_failure: float
    n: int
    successes: int
    thresholds: dict[str, float] | None = None  # precision mode: {"success": t_s, "failure": t_f, "precision": P}
    scale: float = MARGIN_SCALE  # the feature's scale (margin_feature)

    def proba(self, margin: np.ndarray) -> np.ndarray:
        """P(success) at these margins."""
        return logistic_proba(self.fit, margin_feature(margin, self.scale))

    def sets(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(success in the set, failure in the set) for probabilities ``p``."""
        return prediction_sets(p, self.q_success, self.q_failure)

    def decided(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Precision mode: (decided success, decided failure) masks; both False without thresholds."""
        p = np.asarray(p, dtype=np.float64)
        if self.thresholds is None:
            return np.zeros(p.shape, bool), np.zeros(p.shape, bool)
        return p >= self.thresholds["success"], 1.0 - p >= self.thresholds["failure"]

    def describe(self) -> dict[str, Any]:
        mu, sd, w = self.fit
        # p = σ(w0 + w1 (x − mu) / sd) = σ(a x + b), x = tanh(margin / scale)
        a = float(w[1] / sd[0])
        return {"method": f"platt on tanh(margin / {self.scale:g}), the signed margin in cell widths", "a": a,
                "b": float(w[0] - a * mu[0]), "scale": self.scale,
                "alpha": self.alpha, "q_success": self.q_success, "q_failure": self.q_failure,
                "calibration_starts": self.n, "calibration_successes": self.successes,
                # a threshold above 1 (inf) decides nothing of that outcome: null
                "precision_thresholds": None if self.thresholds is None else {
                    k: (v if np.isfinite(v) else None) for k, v in self.thresholds.items()}}


def fit_calibration(margin: np.ndarray, y: np.ndarray, alpha: float = 0.1, precision: float | None = None,
                    scale: float | None = None) -> Calibration:
    """Platt scaling, conformal quantiles (and with ``precision`` the precision-mode thresholds) fitted on
    calibration starts of both outcomes: margins ``margin``, true outcomes ``y`` (1 = success)."""
    scale = MARGIN_SCALE if scale is None else float(scale)
    m = margin_feature(margin, scale)
    y = np.asarray(y).astype(np.int64)
    if len(y) == 0 or y.min() == y.max():
        raise ValueError("calibration needs starts of both outcomes")
    n_pos, n_neg = int(y.sum()), int(y.size - y.sum())
    # Platt's targets: (N+ + 1) / (N+ + 2) and 1 / (N- + 2), so that separable calibration starts still give a
    # finite slope
    fit = logistic_fit(m, np.where(y == 1, (n_pos + 1) / (n_pos + 2), 1 / (n_neg + 2)), l2=1e-3)
    p = logistic_proba(fit, m)
    qs, qf = conformal_quantiles(p, y, alpha)
    thresholds = None
    if precision is not None:
        ts, tf = precision_thresholds(p, y, precision)
        thresholds = {"success": ts, "failure": tf, "precision": float(precision)}
    return Calibration(fit, float(alpha), qs, qf, int(len(y)), int(y.sum()), thresholds, scale)


def conformal_quantiles(p: np.ndarray, y: np.ndarray, alpha: float) -> tuple[float, float]:
    """(q̂_success, q̂_failure): the per-class split-conformal quantiles of the non-conformity 1 − p̂(y | x)."""
    p, y = np.asarray(p, dtype=np.float64), np.asarray(y).astype(bool)
    out = []
    for cls, scores in ((True, 1.0 - p[y]), (False, p[~y])):
        n = scores.size
        k = int(np.ceil((n + 1) * (1.0 - alpha)))
        out.append(1.0 if k > n or n == 0 else float(np.sort(scores)[k - 1]))
    return out[0], out[1]


def prediction_sets(p: np.ndarray, q_success: float, q_failure: float) -> tuple[np.ndarray, np.ndarray]:
    """(success in the set, failure in the set) of the conformal sets at probabilities ``p``."""
    p = np.asarray(p, dtype=np.float64)
    return 1.0 - p <= q_success + 1e-12, p <= q_failure + 1e-12


def precision_thresholds(p: np.ndarray, y: np.ndarray, precision: float) -> tuple[float, float]:
    """(t_s, t_f) of the precision mode (module doc); a threshold above 1 decides nothing of that outcome."""
    p, y = np.asarray(p, dtype=np.float64), np.asarray(y).astype(bool)
    out = []
    for conf, right in ((p, y), (1.0 - p, ~y)):
        order = np.argsort(-conf, kind="stable")
        c, r = conf[order], right[order].astype(np.float64)
        n = np.arange(1, c.size + 1)
        ok = np.cumsum(r) / (n + 1) >= precision  # deciding the top n (threshold c[n-1])
        # thresholds are the distinct confidences; a tie decides all of its starts together
        last_of_tie = np.append(c[1:] != c[:-1], True)
        good = np.flatnonzero(ok[last_of_tie])
        out.append(float(c[last_of_tie][good[-1]]) if good.size else float("inf"))
    return out[0], out[1]


def expected_calibration_error(p: np.ndarray, y: np.ndarray, bins: int = BINS) -> float:
    """Σ_b (n_b / n) |mean p̂ − frequency of success| over equal-width bins of p̂."""
    rows = reliability(p, y, bins)
    n = sum(r["count"] for r in rows)
    return float(sum(r["count"] * abs(r["mean_p"] - r["frequency"]) for r in rows) / n) if n else float("nan")


def brier(p: np.ndarray, y: np.ndarray) -> float:
    """Mean squared difference between p̂ and the outcome (1 = success)."""
    p, y = np.asarray(p, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return float(np.mean((p - y) ** 2)) if p.size else float("nan")


def reliability(p: np.ndarray, y: np.ndarray, bins: int = BINS) -> list[dict[str, Any]]:
    """The non-empty bins of p̂: count, mean p̂, observed frequency of success."""
    p, y = np.asarray(p, dtype=np.float64), np.asarray(y, dtype=np.float64)
    b = np.minimum((p * bins).astype(np.int64), bins - 1)
    rows = []
    for k in range(bins):
        sel = b == k
        if sel.any():
            rows.append({"bin": [k / bins, (k + 1) / bins], "count": int(sel.sum()), "mean_p": float(p[sel].mean()),
                         "frequency": float(y[sel].mean())})
    return rows


def f1_of_counts(tp: np.ndarray, fp: np.ndarray, fn: np.ndarray) -> np.ndarray:
    """F1 = 2tp / (2tp + fp + fn), NaN where there is no positive at all."""
    den = 2 * tp + fp + fn
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, 2 * tp / np.maximum(den, 1), np.nan)


def bootstrap_f1(y: np.ndarray, preds: dict[str, np.ndarray], reference: str, reps: int = 2000, seed: int = 0,
                 level: float = 0.95) -> dict[str, Any]:
    """Percentile bootstrap over the starts (the same resamples for every method): a ``level`` interval for each
    method's F1, and for ``reference``'s F1 minus each other method's (paired, on the same starts)."""
    y = np.asarray(y).astype(bool)
    n = y.size
    idx = np.random.default_rng(seed).integers(0, n, size=(reps, n)) if n else np.zeros((reps, 0), np.int64)
    yb = y[idx]
    f1s = {}
    for name, pred in preds.items():
        pb = np.asarray(pred).astype(bool)[idx]
        f1s[name] = f1_of_counts((yb & pb).sum(1), (~yb & pb).sum(1), (yb & ~pb).sum(1))
    lo, hi = (1 - level) / 2 * 100, (1 + level) / 2 * 100

    def interval(v: np.ndarray) -> list[float] | None:
        v = v[np.isfinite(v)]
        return [float(np.percentile(v, lo)), float(np.percentile(v, hi))] if v.size else None

    out: dict[str, Any] = {"reps": reps, "level": level, "seed": seed, "f1": {k: interval(v) for k, v in f1s.items()},
                           "difference": {}}
    for name, v in f1s.items():
        if name != reference:
            iv = interval(f1s[reference] - v)
            out["difference"][name] = {"interval": iv,
                                       "verdict": None if iv is None else ("over" if iv[0] > 0 else "under"
                                                                           if iv[1] < 0 else "at")}
    return out


def confidence_measures(y: np.ndarray, p: np.ndarray, set_success: np.ndarray, set_failure: np.ndarray,
                        decided_success: np.ndarray | None = None, decided_failure: np.ndarray | None = None,
                        p_logistic: np.ndarray | None = None) -> dict[str, Any]:
    """How good the confidence is on starts of known outcome ``y``: ECE, Brier and the reliability table of ``p``
    (beside the logistic baseline's ``p_logistic`` on the same starts), the conformal sets' coverage (all starts
    and per outcome) and sizes, and with decisions the precision mode's precision and share decided."""
    y = np.asarray(y).astype(bool)
    s, f = np.asarray(set_success, bool), np.asarray(set_failure, bool)
    covered = np.where(y, s, f)
    out: dict[str, Any] = {
        "starts": int(y.size),
        "ece": expected_calibration_error(p, y), "brier": brier(p, y), "reliability": reliability(p, y),
        "coverage": float(covered.mean()) if y.size else None,
        "coverage_success": float(covered[y].mean()) if y.any() else None,
        "coverage_failure": float(covered[~y].mean()) if (~y).any() else None,
        "set_single": float(np.mean(s ^ f)) if y.size else None,
        "set_both": float(np.mean(s & f)) if y.size else None,
        "set_empty": float(np.mean(~s & ~f)) if y.size else None,
    }
    if p_logistic is not None:
        out["logistic"] = {"ece": expected_calibration_error(p_logistic, y), "brier": brier(p_logistic, y)}
    if decided_success is not None and decided_failure is not None:
        ds, df = np.asarray(decided_success, bool), np.asarray(decided_failure, bool)
        one = ds ^ df
        right = one & np.where(ds, y, ~y)
        out["precision_mode"] = {"decided": float(one.mean()) if y.size else None,
                                 "precision": float(right.sum() / one.sum()) if one.any() else None,
                                 "decided_success": int((one & ds).sum()), "decided_failure": int((one & df).sum()),
                                 "wrong": int(one.sum() - right.sum())}
    return out


def cross_fitted(margin: np.ndarray, y: np.ndarray, alpha: float, precision: float | None, folds: int = 5,
                 seed: int = 0, scale: float | None = None) -> dict[str, np.ndarray] | None:
    """Calibration measured on the starts that fit it, honestly: each fold's probabilities, sets and decisions
    come from a calibration fitted on the other folds (stratified; fewer folds when an outcome has fewer starts).
    Returns p, set_success, set_failure, decided_success, decided_failure (n,); None when an outcome has fewer
    than 2 starts."""
    m, y = np.asarray(margin, dtype=np.float64), np.asarray(y).astype(np.int64)
    folds = min(folds, int(y.sum()), int(y.size - y.sum()))
    if folds < 2:
        return None
    rng = np.random.default_rng(seed)
    fold = np.empty(y.size, np.int64)
    for cls in (0, 1):
        where = np.flatnonzero(y == cls)
        fold[where] = rng.permutation(where.size) % folds
    out = {k: np.zeros(y.size, dtype=np.float64 if k == "p" else bool)
           for k in ("p", "set_success", "set_failure", "decided_success", "decided_failure")}
    for f in range(folds):
        test, fit_on = fold == f, fold != f
        if not test.any():
            continue
        cal = fit_calibration(m[fit_on], y[fit_on], alpha, precision, scale)
        p = cal.proba(m[test])
        out["p"][test] = p
        out["set_success"][test], out["set_failure"][test] = cal.sets(p)
        out["decided_success"][test], out["decided_failure"][test] = cal.decided(p)
    return out

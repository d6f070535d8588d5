"""Binary metrics, the metric that ranks `graph --select` candidates, and the trivial baselines (pure functions).

Positive class = success. Precision is undefined without positive predictions (reported as None, not 0).
Baselines on the same features, fitted on the TRAIN split: majority class, logistic regression (Newton's method,
standardised features, L2 1e-3) and k-NN (Euclidean, majority of the k nearest, ties -> success).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["SELECT_METRICS", "binary_metrics", "selection_metric", "majority_baseline", "logistic_baseline",
           "logistic_fit", "logistic_logit", "logistic_proba", "knn_baseline", "baseline_predictions"]

#: Metrics that can rank the `graph --select` candidates (``--select-metric``).
SELECT_METRICS = ("f1", "mcc", "balanced")


def binary_metrics(y: np.ndarray, pred: np.ndarray) -> dict[str, Any]:
    """Precision, recall, F1 (positive = success), accuracy, confusion matrix; None where undefined."""
    y = np.asarray(y).astype(bool)
    pred = np.asarray(pred).astype(bool)
    tp = int(np.sum(y & pred))
    fp = int(np.sum(~y & pred))
    fn = int(np.sum(y & ~pred))
    tn = int(np.sum(~y & ~pred))
    precision = tp / (tp + fp) if tp + fp else None
    recall = tp / (tp + fn) if tp + fn else None
    f1 = 2 * tp / (2 * tp + fp + fn) if tp + fn else None
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "accuracy": (tp + tn) / len(y) if len(y) else None,
        "confusion": {"tp": tp, "fp": fp, "fn": fn, "tn": tn},
    }


def majority_baseline(y_train: np.ndarray, n: int) -> np.ndarray:
    """The training split's majority class for every trajectory (ties -> success)."""
    return np.full(n, np.mean(np.asarray(y_train) == 1) >= 0.5, dtype=bool)


def logistic_fit(x_train: np.ndarray, y_train: np.ndarray, l2: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, std, weights) of a logistic regression fitted by Newton's method on standardised features (L2 ``l2``
    on the weights, not the intercept)."""
    x_train = np.asarray(x_train, dtype=np.float64).reshape(len(x_train), -1)
    mu, sd = x_train.mean(axis=0), x_train.std(axis=0) + 1e-12
    X, y = _logistic_features(x_train, mu, sd), np.asarray(y_train, dtype=np.float64)
    w = np.zeros(X.shape[1])
    reg = l2 * np.eye(X.shape[1])
    reg[0, 0] = 0.0
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-np.clip(X @ w, -30, 30)))
        grad = X.T @ (p - y) + reg @ w
        hess = (X * (p * (1 - p))[:, None]).T @ X + reg + 1e-9 * np.eye(X.shape[1])
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.max(np.abs(step)) < 1e-8:
            break
    return mu, sd, w


def _logistic_features(a: np.ndarray, mu: np.ndarray, sd: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64).reshape(len(a), -1)
    return np.hstack([np.ones((len(a), 1)), (a - mu) / sd])


def logistic_logit(fit: tuple[np.ndarray, np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    """The log-odds of success of a :func:`logistic_fit` at ``x``."""
    mu, sd, w = fit
    return _logistic_features(x, mu, sd) @ w


def logistic_proba(fit: tuple[np.ndarray, np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    """P(success) of a :func:`logistic_fit` at ``x``."""
    return 1.0 / (1.0 + np.exp(-np.clip(logistic_logit(fit, x), -30, 30)))


def logistic_baseline(x_train: np.ndarray, y_train: np.ndarray, x: np.ndarray, l2: float = 1e-3) -> np.ndarray:
    """Logistic regression fitted by Newton's method on standardised features; predicts p >= 0.5."""
    return logistic_logit(logistic_fit(x_train, y_train, l2), x) >= 0.0


def knn_baseline(x_train: np.ndarray, y_train: np.ndarray, x: np.ndarray, k: int = 5) -> np.ndarray:
    """Majority vote of the k nearest training z0 (Euclidean; ties -> success)."""
    from scipy.spatial import cKDTree

    k = min(k, len(x_train))
    _, j = cKDTree(np.asarray(x_train, dtype=np.float64)).query(np.asarray(x, dtype=np.float64), k=k)
    j = np.asarray(j).reshape(len(x), k)
    return np.asarray(y_train)[j].mean(axis=1) >= 0.5


def baseline_predictions(x_train: np.ndarray, y_train: np.ndarray, x: np.ndarray, k: int = 5) -> dict[str, np.ndarray]:
    """The trivial baselines' predictions at ``x``, fitted on (``x_train``, ``y_train``): ``majority``,
    ``logistic``, ``knn_<k>`` (the methods `score` and `predict --labels` print beside the Morse graph)."""
    return {"majority": majority_baseline(y_train, len(x)), "logistic": logistic_baseline(x_train, y_train, x),
            f"knn_{k}": knn_baseline(x_train, y_train, x, k)}


def selection_metric(m: dict[str, Any], metric: str) -> float:
    """The ranking value of a binary_metrics result: F1, Matthews correlation or balanced accuracy (0 where
    undefined)."""
    c = m["confusion"]
    tp, fp, fn, tn = (float(c[k]) for k in ("tp", "fp", "fn", "tn"))
    if metric == "f1":
        return float(m["f1"] or 0.0)
    if metric == "mcc":
        den = ((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn)) ** 0.5
        return (tp * tn - fp * fn) / den if den else 0.0
    if metric == "balanced":
        tpr = tp / (tp + fn) if tp + fn else 0.0
        tnr = tn / (tn + fp) if tn + fp else 0.0
        return 0.5 * (tpr + tnr)
    raise ValueError(f"unknown selection metric {metric!r}")  # GraphConfig.check names the option to the user

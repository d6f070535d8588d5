"""`vmorals predict SOURCE`: a trained model's answer for new image sequences, offline or at every step.

SOURCE is another vmorals project (its data: e.g. a `collect` with another seed), a folder in a layout `vmorals
import` reads (sub-folders of frames, or videos), or one video / one folder of frames. Every sequence goes through
the model project's recorded masking (predictor.py) and is answered by :class:`~vmorals_cli.predictor.Predictor`:
the Morse graph's call, the kind of its basin, the attractor, a calibrated probability of success and the conformal
prediction set. A source that cannot match the model (another env, another frame size, sequences shorter than the
model's stack) is refused in one line before any work. Nothing in the model's project is written and no lock is
taken on it: the outputs go to ``--out`` (CSV or JSON) and files beside it.

Files written (``--out DIR/NAME.csv``): NAME.csv (or .json) with one row per sequence; NAME.summary.json (the model,
its calibration, counts, and with labels the score); NAME.roa.png (the new starts on the model's ROA views); with
``--online`` NAME.online.csv (one row per sequence and step) and, with labels, NAME.online.png (accuracy against
step). Labels: ``--labels FILE`` (``name,label`` lines, as `import` reads), a labels file in the folder, or a source
project's own labels; with them the starts are scored as `score` scores them, baselines (fitted on the model's
training split) and bootstrap intervals included, and the confidence is measured (calibration.py).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from . import callbacks as _callbacks
from .callbacks import Callbacks
from .calibration import bootstrap_f1, confidence_measures
from .config import check_finite, check_range, option
from .errors import DataError, UsageError
from .fileio import atomic_write_bytes, atomic_write_json, atomic_write_text
from .metrics import baseline_predictions, binary_metrics, logistic_fit, logistic_proba
from .predictor import Predictor, Predictions
from .project import Project

__all__ = ["PredictConfig", "run", "Sequence", "sources", "online_summary"]

OUT_SUFFIXES = (".csv", ".json")
#: The files written beside --out NAME.csv|json, by what they hold (module doc).
BESIDE_SUFFIXES = {"summary": ".summary.json", "roa": ".roa.png", "online": ".online.csv", "online_plot": ".online.png"}
DEFAULT_OUT = "predictions" + OUT_SUFFIXES[0]


@dataclass
class PredictConfig:
    source: str = option(".", "A vmorals project, a folder of frame folders or videos, or one video / frame folder.",
                         parse=str, typed=Path, argument=True)
    model: str = option("vmorals", "Trained model of the project (-p) that answers.", "--model", "-m")
    out: str = option(DEFAULT_OUT, "Output file: .csv or .json; the summary, the ROA plot (and --online's "
                      "files) go beside it.", "--out", "-o", parse=str, typed=Path)
    labels: str | None = option(None, "Labels file of 'name,label' lines (1 = success) to score the answers.",
                                "--labels", "-l", show_default="SOURCE/labels.csv or a source project's labels",
                                parse=str, typed=Path)
    online: bool = option(False, "Answer at every step from the latest frames too (a runtime monitor).", "--online")
    alpha: float = option(0.1, "Miscoverage of the conformal prediction sets (0.1: 90 % sets).", "--alpha")
    precision: float | None = option(None, "Decide success or failure only where the calibrated confidence reaches "
                                     "this precision P on the calibration starts; elsewhere undetermined.",
                                     "--precision")
    calibration: str | None = option(None, "A vmorals project of labelled trajectories of the model's env that "
                                     "nothing fitted (e.g. a second fresh collect) to calibrate the probability and "
                                     "the sets on.", "--calibration", show_default="the model's validation split",
                                     parse=str, typed=Path)
    ambiguous: str = option("auto", "Ambiguous cells: as `score --ambiguous` (auto: graph --select's choice).",
                            "--ambiguous")
    outside: str = option("nearest", "Starts outside the valid cells: nearest or failure (as `score`).", "--outside")
    mask_method: str = option("auto", "Masks of the source: auto (the model project's own method and settings), "
                              "colour, background (the plate a collect recorded, or the sequence's background) or "
                              "segmentation: e.g. a real camera's masks for a model trained on exact ones.",
                              "--mask-method")
    subsample: int = option(1, "Keep every N-th frame of a video or frame folder.", "--subsample")
    knn_k: int = option(5, "k of the k-NN baseline (with labels).", "--knn-k")
    bootstrap: int = option(2000, "Bootstrap resamples of the F1 intervals (with labels).", "--bootstrap")

    def check(self) -> None:
        check_finite(self)
        if not 0 < self.alpha < 1:
            raise UsageError(f"--alpha must be in (0, 1), got {self.alpha}")
        if self.precision is not None and not 0.5 <= self.precision < 1:
            raise UsageError(f"--precision must be in [0.5, 1), got {self.precision}")
        if Path(self.out).suffix.lower() not in OUT_SUFFIXES:
            raise UsageError(f"--out {self.out} must end in .csv or .json")
        check_range(self, "subsample", 1, 100_000)
        check_range(self, "knn_k", 1, 10_000)
        check_range(self, "bootstrap", 100, 100_000)


@dataclass
class Sequence:
    """One sequence of a source: its id, frames, and what the source knows of it."""

    id: str
    frames: np.ndarray
    segmentation: np.ndarray | None = None
    label: int | None = None
    terminated_at: int | None = None
    rng: np.random.Generator | None = None  # the mask stage's noise generator of a project's trajectory
    plate: np.ndarray | None = None  # the background plate collect recorded with it


# ---------------------------------------------------------------------------------------------------- sources
def _labels_of(path: Path | None, folder: Path | None) -> dict[str, int]:
    from .importer import LABEL_FILE_NAMES, read_labels

    if path is None and folder is not None:
        path = next((folder / n for n in LABEL_FILE_NAMES if (folder / n).is_file()), None)
    return {} if path is None else read_labels(path)


def sources(cfg: PredictConfig, predictor: Predictor) -> tuple[str, list[str], Iterator[Sequence]]:
    """(the source's kind, the ids of its sequences, an iterator over them): checked against ``predictor`` before
    anything is read beyond what the checks need (one line, exit 2, on a mismatch)."""
    from .importer import IMAGE_SUFFIXES, VIDEO_SUFFIXES, Item, _frame_files, natural_key, read_frames, read_video

    src = Path(cfg.source).expanduser()
    if not src.exists():
        raise UsageError(f"source {src} does not exist: pass a vmorals project, a folder of frame folders or videos, "
                         "or one video / frame folder")
    labels_path = Path(cfg.labels).expanduser() if cfg.labels else None
    if labels_path is not None and not labels_path.is_file():
        raise UsageError(f"labels file {labels_path} does not exist")
    if src.is_dir() and Project(src).manifest_path.exists():
        return _project_source(src, labels_path, predictor)
    if src.is_file():
        if src.suffix.lower() not in VIDEO_SUFFIXES:
            raise UsageError(f"source {src} is not a video ({'/'.join(VIDEO_SUFFIXES)}), a folder or a vmorals project")
        items = [Item(src.stem, -1, [src])]
        kind, folder = "video", src.parent if labels_path else None
    else:
        has_images = any(p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES for p in src.iterdir())
        if has_images:  # one folder of frames
            items, kind, folder = [Item(src.name, -1, _frame_files(src))], "frames", None
        else:
            dirs = sorted((p for p in src.iterdir() if p.is_dir() and not p.name.startswith(".") and any(
                c.is_file() and c.suffix.lower() in IMAGE_SUFFIXES for c in p.iterdir())), key=lambda p: natural_key(p.name))
            videos = sorted((p for p in src.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES),
                            key=lambda p: natural_key(p.stem))
            if dirs and videos:
                raise UsageError(f"source folder {src} holds both frame folders and videos: keep one kind")
            if not dirs and not videos:
                raise UsageError(f"source folder {src} holds no frame folders, videos or vmorals project "
                                 "(docs/predict.md, \"Sources\")")
            items = [Item(p.name, -1, _frame_files(p)) for p in dirs] or [Item(p.stem, -1, [p]) for p in videos]
            kind, folder = ("frames" if dirs else "video"), src
    labels = _labels_of(labels_path, folder)
    read = read_frames if kind == "frames" else read_video
    ids = [it.name for it in items]
    by_id: dict[str, int] = {}
    unknown = []
    for name, value in labels.items():  # a labels file may name a video with its extension
        key = name if name in ids else Path(name).stem
        if key in ids:
            by_id[key] = value
        else:
            unknown.append(name)
    if unknown:
        raise UsageError(f"labels name {len(unknown)} sequence(s) not in {src}: {', '.join(sorted(unknown)[:5])}")
    first = read(items[0], cfg.subsample)
    _check_frames(first, predictor, f"{items[0].name} of {src}")

    def it() -> Iterator[Sequence]:
        for k, item in enumerate(items):
            frames = first if k == 0 else read(item, cfg.subsample)
            if k:
                _check_frames(frames, predictor, f"{item.name} of {src}")
            yield Sequence(item.name, frames, label=by_id.get(item.name))

    return kind, ids, it()


def _check_frames(frames: np.ndarray, predictor: Predictor, what: str) -> None:
    h, w = predictor.frame_shape
    if frames.shape[1:3] != (h, w):
        raise UsageError(f"frames of {what} are {frames.shape[2]}x{frames.shape[1]} px, model "
                         f"{predictor.model_name!r} was trained on {w}x{h}: record at its frame size (collect --size)")
    if len(frames) < predictor.span:
        raise UsageError(f"{what} has {len(frames)} frames, model {predictor.model_name!r} reads {predictor.span} "
                         "(its history and stride)")


def _project_source(root: Path, labels_path: Path | None, predictor: Predictor
                    ) -> tuple[str, list[str], Iterator[Sequence]]:
    from .data import load_trajectory

    project = Project(root)
    rec = project.require("data")
    env = (rec.get("params") or {}).get("env") if rec.get("command") != "import" else None
    if predictor.env is not None and env is not None and env != predictor.env:
        raise UsageError(f"source project {root} holds {env} trajectories, model {predictor.model_name!r} was "
                         f"trained on {predictor.env}: predict on data of the model's env")
    indices = project.trajectory_indices()
    if not indices:
        raise UsageError(f"source project {root} holds no trajectory: run `vmorals collect` there first")
    labels = _labels_of(labels_path, None)
    first = load_trajectory(project.traj_path(indices[0]))
    _check_frames(first.frames, predictor, f"trajectory {indices[0]} of {root}")
    mask_seed = predictor.mask_cfg.seed

    def it() -> Iterator[Sequence]:
        for k, i in enumerate(indices):
            tr = first if k == 0 else load_trajectory(project.traj_path(i))
            if k:
                _check_frames(tr.frames, predictor, f"trajectory {i} of {root}")
            label = labels.get(str(i), labels.get(tr.name, tr.label if not labels else None))
            yield Sequence(str(i), tr.frames, tr.segmentation, label, tr.terminated_at,
                           np.random.default_rng(np.random.SeedSequence([mask_seed, i])), tr.plate)

    return "project", [str(i) for i in indices], it()


# ---------------------------------------------------------------------------------------------------- outputs
def _rows(ids: list[str], ans: Predictions, labels: list[int | None]) -> list[dict[str, Any]]:
    rows = []
    for i, sid in enumerate(ids):
        p = ans.item(i)
        row = {"id": sid, "outcome": p.outcome, "graph": "success" if p.success else "failure", "basin": p.basin,
               "attractor": "" if p.attractor is None else p.attractor,
               "p_success": "" if p.p_success is None else round(p.p_success, 6),
               "set": "+".join(p.prediction_set) or "none", "margin": round(p.margin, 4)}
        row.update({f"z0_{j + 1}": round(v, 6) for j, v in enumerate(p.z0)})
        if labels[i] is not None:
            row["label"] = "success" if labels[i] == 1 else "failure"
        rows.append(row)
    return rows


def _csv_text(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _beside(out: Path, what: str) -> Path:
    return out.with_name(out.stem + BESIDE_SUFFIXES[what])


def _score(predictor: Predictor, ans: Predictions, y: np.ndarray, cfg: PredictConfig) -> dict[str, Any]:
    """`score`'s measures on labelled new starts: the Morse graph and the baselines fitted on the model's training
    split, bootstrap intervals, and the confidence measures."""
    lat, split = predictor.latents, predictor.split
    tr = np.isin(lat["traj_index"], np.asarray(split["train"], dtype=np.int64))
    z_tr, y_tr = lat["z0"][tr].astype(np.float64), lat["traj_label"][tr].astype(np.int64)
    basin_only = np.where(ans.basin == "unique", ans.success, y != 1)
    preds = {"morse_graph": ans.success, "morse_graph_basin_only": basin_only,
             **baseline_predictions(z_tr, y_tr, ans.z0, cfg.knn_k)}
    methods = {k: binary_metrics(y, v) for k, v in preds.items()}
    out: dict[str, Any] = {"trajectories": int(y.size), "successes": int(y.sum()), "methods": methods,
                           "coverage": float(np.mean(ans.basin == "unique")),
                           "intervals": bootstrap_f1(y, preds, "morse_graph", reps=cfg.bootstrap)}
    if predictor.calibration is not None:
        dec = predictor.calibration.decided(ans.p_success) if predictor.precision is not None else (None, None)
        out["confidence"] = confidence_measures(y, ans.p_success, ans.set_success, ans.set_failure, *dec,
                                                p_logistic=logistic_proba(logistic_fit(z_tr, y_tr), ans.z0))
    return out


def online_summary(steps: list[Predictions], y: list[int | None], ends: list[int], lead: int) -> dict[str, Any]:
    """Per sequence the first frame from which the answer no longer changes and is decided; over labelled
    sequences the accuracy of the graph's call at each step (a sequence past its end keeps its last answer) and
    the lead time of failures: frames between the frame from which "failure" holds to the end and the sequence's
    end (its termination, else its last frame)."""
    settled = []
    for s in steps:
        o = s.outcome
        changed = np.flatnonzero(o[1:] != o[:-1])
        first = int(changed[-1] + 1) if changed.size else 0
        settled.append(None if o[-1] == "undetermined" else lead + first)
    out: dict[str, Any] = {"settled_frame": settled}
    known = [i for i, v in enumerate(y) if v is not None]
    if not known:
        return out
    n_steps = max(len(steps[i].success) for i in known)
    acc = []
    for j in range(n_steps):
        right = [bool(steps[i].success[min(j, len(steps[i].success) - 1)]) == (y[i] == 1) for i in known]
        acc.append(float(np.mean(right)))
    leads, called = [], 0
    failures = [i for i in known if y[i] == 0]
    for i in failures:
        o = steps[i].outcome
        ok = o == "failure"
        if ok[-1]:
            bad = np.flatnonzero(~ok)
            at = lead + (int(bad[-1]) + 1 if bad.size else 0)
            if at <= ends[i]:
                called += 1
                leads.append(ends[i] - at)
    out.update({"accuracy": acc, "first_frame": lead,
                "accuracy_min_minus_start": float(min(acc) - acc[0]) if acc else None,
                "failures": len(failures), "failures_called": called,
                "median_lead_frames": float(np.median(leads)) if leads else None})
    return out


def _plot_online(path: Path, summary: dict[str, Any], model: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .fileio import atomic_path

    acc = summary["accuracy"]
    frames = np.arange(len(acc)) + summary["first_frame"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(frames, acc, lw=1.5)
    ax.axhline(acc[0] - 0.02, color="grey", ls=":", lw=1, label="start's accuracy - 0.02")
    ax.set_xlabel("frame (the stack of the latest frames ends here)")
    ax.set_ylabel("accuracy of the graph's call")
    ax.set_ylim(min(0.5, min(acc) - 0.02), 1.01)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"online: model '{model}', {len(acc)} steps", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def _plot_starts(path: Path, predictor: Predictor, ans: Predictions, y: np.ndarray | None) -> None:
    from .roa_plots import plot_roa

    labels = y if y is not None else ans.success.astype(np.int64)
    what = "new starts (true outcome)" if y is not None else "new starts (coloured by the predicted outcome)"
    plot_roa(path, predictor.grid, predictor.cells, predictor.basin, predictor.drawn_sets, predictor.rule.attractors,
             predictor.terminal_success, ans.z0, np.zeros((0, predictor.grid.dim)), labels, starts=what,
             title=f"New starts on model '{predictor.model_name}'")


# ------------------------------------------------------------------------------------------------------- run
def run(project: Project, cfg: PredictConfig, callbacks: Callbacks | None = None) -> dict[str, Any]:
    """Answer for every sequence of ``cfg.source`` with model ``cfg.model`` of ``project``; write the outputs
    (module doc) and return the summary. Reads ``project``, never writes it."""
    cb = _callbacks.of(callbacks)
    cfg.check()
    out = Path(cfg.out).expanduser().resolve()
    root = project.root.resolve()
    if out == root or root in out.parents:
        raise UsageError(f"--out {out} lies inside the model's project {root}: predict changes nothing there; "
                         "write elsewhere")
    if not out.parent.is_dir():
        raise UsageError(f"--out {out}: folder {out.parent} does not exist")
    predictor = Predictor.load(project.root, cfg.model, alpha=cfg.alpha, precision=cfg.precision,
                               ambiguous=cfg.ambiguous, outside=cfg.outside, mask_method=cfg.mask_method,
                               calibration=cfg.calibration)
    kind, ids, seqs = sources(cfg, predictor)
    stacks, labels, ends, online, terminations, rules = [], [], [], [], [], []
    lead = predictor.span - 1
    with cb.task("predict", len(ids)) as task:
        for seq in seqs:
            if cfg.online:
                masks = predictor.masks_of(seq.frames, seq.segmentation, seq.rng, plate=seq.plate)
                online.append(predictor.answer(predictor.encode(
                    np.stack([predictor.stack(masks, k) for k in range(lead, len(masks))]))))
            else:
                masks = predictor.masks_of(seq.frames, seq.segmentation, seq.rng, first=predictor.span,
                                           plate=seq.plate)
            stacks.append(predictor.stack(masks))
            rules.append(predictor.mask_rule(seq.frames, seq.segmentation, seq.plate))
            labels.append(seq.label)
            end = len(seq.frames) - 1
            ends.append(seq.terminated_at if seq.terminated_at is not None and seq.terminated_at >= 0 else end)
            terminations.append(seq.terminated_at is not None)
            task.advance()
    ans = predictor.answer(predictor.encode(np.stack(stacks)))
    rows = _rows(ids, ans, labels)
    known = [i for i, v in enumerate(labels) if v is not None]
    summary: dict[str, Any] = {"source": str(Path(cfg.source).expanduser().resolve()), "source_kind": kind,
                               "params": dataclasses.asdict(cfg), "predictor": predictor.describe(),
                               "sequences": len(ids),
                               "outcomes": {o: int(np.sum(ans.outcome == o)) for o in ("success", "failure",
                                                                                        "undetermined")},
                               "basins": {b: int(np.sum(ans.basin == b)) for b in ("unique", "ambiguous", "outside")},
                               "labelled": len(known),
                               # how the sequences were masked (predictor.mask_rule): never silently another way
                               "masked_by": {r: rules.count(r) for r in sorted(set(rules))}}
    written = []
    if known:
        y = np.asarray([labels[i] for i in known], dtype=np.int64)
        if y.min() == y.max():
            summary["score"] = None
            cb.note("the labelled sequences are all of one outcome: F1 and the baselines are not computed")
        else:
            sub = Predictions(*(getattr(ans, f.name)[known] for f in dataclasses.fields(Predictions)))
            summary["score"] = _score(predictor, sub, y, cfg)
            # how much of the outcome the first stack already sees: failures ended by its last frame
            fails = [i for i in known if labels[i] == 0 and terminations[i]]  # None: no termination recorded
            summary["score"]["failures_ended_in_first_stack"] = (
                sum(ends[i] <= lead for i in fails) / len(fails) if fails else None)
    if cfg.online:
        osum = online_summary(online, labels, ends, lead)
        summary["online"] = {k: v for k, v in osum.items() if k != "settled_frame"}
        orow = []
        for sid, steps in zip(ids, online):
            for j in range(len(steps)):
                p = steps.p_success[j]
                orow.append({"id": sid, "frame": lead + j, "outcome": steps.outcome[j],
                             "graph": "success" if steps.success[j] else "failure", "basin": steps.basin[j],
                             "p_success": "" if np.isnan(p) else round(float(p), 6)})
        for r, s in zip(rows, osum["settled_frame"]):
            r["settled_frame"] = "" if s is None else s
        written.append(_beside(out, "online"))
        if "accuracy" in osum:
            written.append(_beside(out, "online_plot"))
    summary["files"] = [str(p) for p in (out, _beside(out, "roa"), *written, _beside(out, "summary"))]
    main = (json.dumps({"predictions": rows, "summary": summary}, allow_nan=False)
            if out.suffix.lower() == OUT_SUFFIXES[1] else _csv_text(rows))
    json.dumps(summary, allow_nan=False)  # a figure that is not finite stops here, before the main files
    atomic_write_bytes(out, main.encode())
    y_plot = np.asarray([-1 if v is None else v for v in labels]) if known and len(known) == len(ids) else None
    _plot_starts(_beside(out, "roa"), predictor, ans, y_plot)
    if cfg.online:
        atomic_write_text(_beside(out, "online"), _csv_text(orow))
        if "accuracy" in osum:
            _plot_online(_beside(out, "online_plot"), osum, cfg.model)
    atomic_write_json(_beside(out, "summary"), summary)
    return summary

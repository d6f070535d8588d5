"""The Python API of a trained model: ``Predictor.load(project_dir).predict(frames)``.

A :class:`Predictor` holds what one trained model of a project needs to answer for a new image sequence: the
encoder, the model project's recorded masking (method and settings) and mask size, the Morse graph's labelled cells
and decision rule (the rule `score` applies: docs/graph.md), the margin of each start to the graph's decision
boundary, and a calibration of that margin fitted on the project's validation split (calibration.py: a probability
of success, split-conformal prediction sets at ``alpha``, optionally the thresholds of a precision mode). It reads
the project once and writes nothing; :meth:`Predictor.predict` and :meth:`Predictor.predict_batch` only read its
state, so one Predictor can serve several threads.

Input frames: uint8 RGB frames (T, H, W, 3) of the model project's frame size, or binary masks (T, S, S) at its mask
size (bool, or uint8 0/1 or 0/255); a batch adds a leading axis. The start's stack is the first (h − 1)·s + 1
frames (h the model's history, s its stride), as `score` reads it; more frames are allowed, fewer are an error.
RGB frames are masked by the recorded colour or background rule (``plate``: the scene without the system, for
`mask --method background`), or with ``segmentation`` (bool (T, H, W) masks of the system, e.g. MuJoCo's
segmentation rendering) as `mask --method segmentation` does when the model was trained on those.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .calibration import Calibration, Margin, fit_calibration
from .errors import DataError, UsageError
from .labelling import AMBIGUOUS_RULES, CellRule, chosen_rule, drawn_morse_sets, orbit_points
from .project import Project

__all__ = ["Predictor", "Prediction", "Predictions", "OUTCOMES", "BASINS", "MASK_METHODS"]

#: ``mask_method`` of :meth:`Predictor.load`: auto (the model project's own) or one of the mask stage's methods.
MASK_METHODS = ("auto", "colour", "background", "segmentation")

OUTCOMES = ("success", "failure", "undetermined")
#: The kind of a start's cell: in one attractor's basin, reaching several, or outside the valid cells (or reaching
#: none: the nearest valid cell decided).
BASINS = {"basin": "unique", "ambiguous": "ambiguous", "outside": "outside"}


@dataclass(frozen=True)
class Prediction:
    """The answer for one sequence."""

    outcome: str  #: success, failure or undetermined (the conformal set, or the precision mode when set)
    success: bool  #: the Morse graph's own call (what `score` predicts)
    basin: str  #: unique, ambiguous or outside
    attractor: int | None  #: the terminal set (Morse set id) of a unique basin
    p_success: float | None  #: calibrated probability of success (None: the project has no validation split)
    prediction_set: tuple[str, ...]  #: the conformal set at ``alpha``: ("success",), ("failure",), both or ()
    margin: float  #: signed distance to the graph's decision boundary, in cell widths (+: predicted success)
    z0: tuple[float, ...]  #: the start's latent


@dataclass(frozen=True)
class Predictions:
    """The answers for a batch of n sequences, as arrays."""

    outcome: np.ndarray  #: (n,) str
    success: np.ndarray  #: (n,) bool
    basin: np.ndarray  #: (n,) str
    attractor: np.ndarray  #: (n,) int64, -1 where not a unique basin
    p_success: np.ndarray  #: (n,) float64 (NaN without calibration)
    set_success: np.ndarray  #: (n,) bool: success in the conformal set
    set_failure: np.ndarray  #: (n,) bool
    margin: np.ndarray  #: (n,) float64
    z0: np.ndarray  #: (n, d) float64

    def __len__(self) -> int:
        return int(self.success.size)

    def item(self, i: int) -> Prediction:
        s = tuple(n for n, on in (("success", self.set_success[i]), ("failure", self.set_failure[i])) if on)
        p = float(self.p_success[i])
        return Prediction(str(self.outcome[i]), bool(self.success[i]), str(self.basin[i]),
                          None if self.attractor[i] < 0 else int(self.attractor[i]), None if np.isnan(p) else p, s,
                          float(self.margin[i]), tuple(float(v) for v in self.z0[i]))


def _mask_config(params: dict[str, Any]):
    from .masking import MaskConfig

    known = {f.name for f in dataclasses.fields(MaskConfig)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items() if k in known}
    return MaskConfig(**values)


class Predictor:
    """A trained model of a project, ready to answer for new sequences (module doc). Build with :meth:`load`."""

    def __init__(self) -> None:  # use Predictor.load
        self.project: Project
        self.model_name: str

    # ------------------------------------------------------------------------------------------------ loading
    @classmethod
    def load(cls, project_dir: str | os.PathLike = ".", model: str = "vmorals", *, alpha: float = 0.1,
             precision: float | None = None, ambiguous: str = "auto", outside: str = "nearest",
             mask_method: str = "auto", calibration: str | os.PathLike | None = None,
             device: str = "cpu") -> "Predictor":
        """Read model ``model`` of the project at ``project_dir`` (trained, graphed and with its regions of
        attraction); ``alpha``: the conformal sets' miscoverage; ``precision``: the precision mode's target P
        (None: off); ``ambiguous`` / ``outside``: score's rules (auto = graph --select's choice); ``mask_method``:
        auto (the model project's recorded method), or colour / background / segmentation with the recorded
        settings (e.g. the masks a real camera gives, for a model trained on exact segmentation masks);
        ``calibration``: another vmorals project of labelled trajectories of the model's env that nothing fitted
        (e.g. a second fresh `collect`) to calibrate on instead of the validation split."""
        from .artifacts import load_graph, load_latents, load_model, load_roa

        if not 0 < alpha < 1:
            raise UsageError(f"alpha must be in (0, 1), got {alpha}")
        if precision is not None and not 0.5 <= precision < 1:
            raise UsageError(f"precision must be in [0.5, 1), got {precision}")
        if ambiguous not in AMBIGUOUS_RULES + ("auto",):
            raise UsageError(f"ambiguous must be strict, lenient, weighted, orbit or auto (got {ambiguous!r})")
        if outside not in ("nearest", "failure"):
            raise UsageError(f"outside must be nearest or failure (got {outside!r})")
        if mask_method not in MASK_METHODS:
            raise UsageError(f"mask method must be one of {', '.join(MASK_METHODS)} (got {mask_method!r})")
        project = Project(project_dir)
        if not project.manifest_path.exists():
            raise DataError(f"{project.root} is not a vmorals project (no manifest.json): pass the folder that holds "
                            "the trained model")
        self = cls()
        self.project, self.model_name, self.alpha, self.precision = project, model, float(alpha), precision
        if project.record("train:" + model) is None:
            raise DataError(f"model {model!r} of {project.root} is not trained: run `vmorals -p {project.root} train"
                            + ("" if model == "vmorals" else f" --model {model}") + "` (then graph and roa)")
        net, meta = load_model(project, model, device)
        if not net.is_image:
            raise UsageError(f"model {model!r} is a state model (MORALS): predict answers for image sequences; use "
                             "an image model (train --observations image)")
        self.net, self.device = net, device
        cfg = meta.get("config") or {}
        self.history = int(net.spec.history)
        self.stride = int(cfg.get("history_stride", 1) or 1)
        self.span = (self.history - 1) * self.stride + 1
        self.size = int(net.spec.size)
        mask_rec = project.require("mask")
        self.mask_cfg = _mask_config(mask_rec.get("params") or {})
        self.mask_method = (mask_rec.get("figures") or {}).get("method", "colour")
        self.recorded_mask_method = self.mask_method
        if mask_method != "auto":
            self.mask_method = mask_method
            self.mask_cfg = dataclasses.replace(self.mask_cfg, method=mask_method)
        self.plate = self._plate_file(self.mask_cfg.plate) if self.mask_method == "background" else None
        data_rec = project.record("data") or {}
        self.env = (data_rec.get("params") or {}).get("env") if data_rec.get("command") != "import" else None
        self.frame_shape = self._frame_shape(data_rec)
        grid, arrs, mg = load_graph(project, model, "predict")
        if mg.get("map") is not None:
            raise UsageError(f"model {model!r} is the graph of your own map (graph --map): it has no encoder to "
                             "predict from images")
        roa, info = load_roa(project, model)
        terminals = [int(a) for a in roa["terminals"]] if "terminals" in roa else [int(a) for a in roa["attractors"]]
        success = {int(a) for a in info.get("success_terminals", info["success_attractors"])}
        fc = {**info.get("final_latent_counts", {}), **info.get("labelled_by_passing", {})}
        counts = {t: [int(fc[str(t)]["success"]), int(fc[str(t)]["failure"])] for t in terminals if str(t) in fc}
        self.ambiguous = chosen_rule(mg, "ambiguous", ambiguous, "strict")
        # what the ROA picture of new starts draws (predict.py): the basins, the Morse sets drawn dark, outcomes
        self.basin = roa["basin"]
        self.drawn_sets = drawn_morse_sets(mg, arrs["morse_of_cell"], terminals)
        self.terminal_success = {t: t in success for t in terminals}
        self.outside = outside
        self.grid, self.cells = grid, arrs["cells"]
        self.rule = CellRule(grid, arrs["cells"], roa["reach"], terminals, success, self.ambiguous, outside, counts)
        self.steps = int(mg.get("steps", 1))
        self._orbit_map = None
        if self.ambiguous == "orbit":
            from .graph import latent_map

            self._orbit_map = latent_map(net.dynamics, self.steps, device)
        self.margin_of = Margin.of_rule(self.rule)
        lat, split = load_latents(project, model, "predict")
        self.latents, self.split = lat, split
        self.calibration_source = "validation split" if calibration is None else str(Path(calibration).resolve())
        self.calibration = (self._calibrate(lat, split) if calibration is None
                            else self._calibrate_on(Path(calibration)))
        return self

    @staticmethod
    def _plate_file(path: str | None) -> np.ndarray | None:
        """The model project's ``mask --plate FILE`` (its one image of the empty scene), RGB uint8."""
        if path is None:
            return None
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise DataError(f"the model's masks subtract the background plate {path} (mask --plate), which is not "
                            "a readable image here: put it back, or pass plate= to predict")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def _frame_shape(self, data_rec: dict[str, Any]) -> tuple[int, int]:
        """(H, W) of the model's frames: a collect's recorded size, else the first trajectory file's frames header
        (nothing decompressed)."""
        from .masking import frames_shape

        size = (data_rec.get("params") or {}).get("size")
        if data_rec.get("command") != "import" and isinstance(size, int):
            return size, size
        ids = self.project.trajectory_indices()
        if ids:
            shape = frames_shape(self.project.traj_path(ids[0]))
            return int(shape[1]), int(shape[2])
        raise DataError(f"{self.project.data_dir} holds no trajectory file: the frame size of model "
                        f"{self.model_name!r} is unknown (run `vmorals collect` or `vmorals import` again)")

    def _calibrate(self, lat: dict[str, np.ndarray], split: dict[str, Any]) -> Calibration | None:
        """Platt scaling and conformal quantiles on the validation split's starts (never used to fit the encoder,
        the dynamics or the graph selection); None when it lacks a start of either outcome."""
        val = np.isin(lat["traj_index"], np.asarray(split.get("val", []), dtype=np.int64))
        y = lat["traj_label"][val].astype(np.int64)
        if y.size == 0 or y.min() == y.max():
            return None
        z0 = lat["z0"][val].astype(np.float64)
        pred, _, _ = self.rule.predict(z0, self._orbits(z0))
        return fit_calibration(self.margin_of.signed(z0, pred), y, self.alpha, self.precision)

    def _calibrate_on(self, root: Path) -> Calibration:
        """Platt scaling and conformal quantiles on the first stacks of another project's labelled trajectories."""
        from .data import load_trajectory

        if root.resolve() == self.project.root.resolve():
            raise UsageError("calibration on the model's own project would reuse its training trajectories: leave "
                             "it out (the validation split calibrates) or pass another project")
        other = Project(root)
        if not other.manifest_path.exists():
            raise UsageError(f"calibration source {root} is not a vmorals project (no manifest.json)")
        rec = other.require("data")
        env = (rec.get("params") or {}).get("env") if rec.get("command") != "import" else None
        if self.env is not None and env is not None and env != self.env:
            raise UsageError(f"calibration project {root} holds {env} trajectories, model {self.model_name!r} was "
                             f"trained on {self.env}")
        stacks, labels = [], []
        for i in other.trajectory_indices():
            tr = load_trajectory(other.traj_path(i))
            if tr.frames.shape[1:3] != self.frame_shape or len(tr.frames) < self.span:
                raise UsageError(f"trajectory {i} of calibration project {root} does not fit model "
                                 f"{self.model_name!r} (frames {tr.frames.shape[1:3]}, {len(tr.frames)} of them)")
            masks = self.masks_of(tr.frames, tr.segmentation, first=self.span, plate=tr.plate)
            stacks.append(self.stack(masks))
            labels.append(tr.label)
        y = np.asarray(labels, dtype=np.int64)
        if y.size == 0 or y.min() == y.max():
            raise UsageError(f"calibration project {root} needs trajectories of both outcomes")
        z0 = self.encode(np.stack(stacks))
        pred, _, _ = self.rule.predict(z0, self._orbits(z0))
        return fit_calibration(self.margin_of.signed(z0, pred), y, self.alpha, self.precision)

    def _orbits(self, z0: np.ndarray):
        if self._orbit_map is None:
            return None
        g, steps = self._orbit_map, self.steps
        return lambda: orbit_points(g, z0, steps)

    def describe(self) -> dict[str, Any]:
        """What this predictor is: the model, its input, its rule and its calibration (JSON-ready)."""
        return {"project": str(self.project.root), "model": self.model_name, "env": self.env,
                "frame_shape": list(self.frame_shape), "mask_size": self.size, "mask_method": self.mask_method,
                "trained_on_masks": self.recorded_mask_method,
                "history": self.history, "history_stride": self.stride, "frames_needed": self.span,
                "rule": {"ambiguous": self.ambiguous, "outside": self.outside},
                "calibration": None if self.calibration is None else {**self.calibration.describe(),
                                                                      "calibrated_on": self.calibration_source}}

    # ------------------------------------------------------------------------------------------------- input
    def masks_of(self, frames: np.ndarray, segmentation: np.ndarray | None = None,
                 rng: np.random.Generator | None = None, first: int | None = None,
                 plate: np.ndarray | None = None) -> np.ndarray:
        """uint8 {0, 1} masks (T', S, S) of one sequence, as the model project's mask stage makes them (module
        doc): of its first ``first`` frames (default: all). ``rng``: the mask stage's per-trajectory generator of
        the image noise (`mask --noise`; only to reproduce a project's own masks exactly). ``plate``: the
        sequence's background plate (its view without the system) for a model masked by `--method background`
        (default: the model's `mask --plate` image; without either, the background is modelled from the whole
        sequence, so all its frames are masked)."""
        from .masking import mask_frames, mask_segmentation

        frames = np.asarray(frames)
        if segmentation is not None and np.asarray(segmentation).shape != frames.shape[:3]:
            raise UsageError(f"segmentation has shape {np.asarray(segmentation).shape}, the frames "
                             f"{frames.shape[:3]}: one bool mask (H, W) per frame")
        plate = self.plate if plate is None else np.asarray(plate)
        if plate is not None and plate.shape != frames.shape[1:]:
            raise UsageError(f"plate has shape {plate.shape}, the frames {frames.shape[1:]}: one RGB image of the "
                             "empty scene")
        noisy = self.mask_cfg.noise > 0 and rng is not None
        whole = noisy or (self.mask_method == "background" and plate is None)
        keep = slice(None) if first is None or whole else slice(0, first)
        rule = self.mask_rule(frames, segmentation, plate)
        if rule == "given":
            return (frames[keep] > 0).astype(np.uint8)
        if rule == "segmentation":
            masks, _ = mask_segmentation(np.asarray(segmentation)[keep], frames[keep], self.mask_cfg)
        else:  # the recorded colour or background rule; `mask --noise` only to reproduce the project's masks
            cfg = self.mask_cfg if noisy else dataclasses.replace(self.mask_cfg, noise=0.0)
            masks, _ = mask_frames(frames[keep], cfg, rng if noisy else None, plate=plate)
        return masks if first is None else masks[:first]

    def mask_rule(self, frames: np.ndarray, segmentation: np.ndarray | None = None,
                  plate: np.ndarray | None = None) -> str:
        """How :meth:`masks_of` masks these frames: given (masks already), segmentation, background (with a plate or
        the sequence's own background model) or colour. A model trained on segmentation masks masks RGB frames
        without them by its recorded colour rule; a segmentation asked for explicitly (``mask_method``) must be
        given."""
        if np.ndim(frames) == 3 and np.shape(frames)[1:] == (self.size, self.size):
            return "given"
        if self.mask_method == "segmentation" and segmentation is not None:
            return "segmentation"
        if self.mask_method == "segmentation" and self.recorded_mask_method != "segmentation":
            raise UsageError("mask method segmentation needs the frames' segmentation masks (collect records them for "
                             "MuJoCo envs): pass them, or use another mask method")
        if self.mask_method == "background":
            return "background" if plate is not None or self.plate is not None else "background (sequence model)"
        return "colour"

    def _check(self, frames: Any, batch: bool) -> np.ndarray:
        if not isinstance(frames, np.ndarray):
            try:
                frames = np.asarray(frames)
            except (ValueError, TypeError) as exc:
                raise UsageError(f"frames must be an array, got {type(frames).__name__}") from exc
        if frames.dtype == bool:
            frames = frames.astype(np.uint8)
        if frames.dtype != np.uint8:
            what = " holding NaN" if frames.dtype.kind == "f" and not np.all(np.isfinite(frames)) else ""
            raise UsageError(f"frames must be uint8 (0-255 RGB, or 0/1 masks) or bool, got {frames.dtype}{what}: "
                             "convert them, e.g. np.clip(x * 255, 0, 255).astype(np.uint8)")
        lead = 1 if batch else 0
        h, w = self.frame_shape
        shape = frames.shape[lead:]
        ok = (len(shape) == 4 and shape[1:] == (h, w, 3)) or (len(shape) == 3 and shape[1:] in ((h, w),
                                                                                              (self.size, self.size)))
        if frames.ndim != len(shape) + lead or not ok:
            want = f"(T, {h}, {w}, 3) RGB frames or (T, {self.size}, {self.size}) masks"
            raise UsageError(f"frames of shape {frames.shape} do not fit model {self.model_name!r}: it takes "
                             + (f"a batch (n, ...) of {want}" if batch else want))
        if shape[0] < self.span:
            raise UsageError(f"a sequence of {shape[0]} frames is too short: model {self.model_name!r} reads the "
                             f"first {self.span} (history {self.history}, stride {self.stride})")
        return frames

    # --------------------------------------------------------------------------------------------- answering
    def encode(self, masks: np.ndarray) -> np.ndarray:
        """(n, d) float64 latents of stacks (n, h, S, S) of masks."""
        import torch

        out = np.empty((len(masks), self.net.spec.latent_dim), dtype=np.float64)
        with torch.inference_mode():
            for s in range(0, len(masks), 512):
                x = torch.from_numpy(np.ascontiguousarray(masks[s:s + 512], dtype=np.float32)[:, None])
                out[s:s + 512] = self.net.encode(x.to(self.device)).cpu().numpy()
        return out

    def stack(self, masks: np.ndarray, at: int | None = None) -> np.ndarray:
        """The stack of h masks ending at frame ``at`` (default: the start's, frame (h − 1)·s)."""
        k = self.span - 1 if at is None else int(at)
        return masks[k - self.span + 1:k + 1:self.stride]

    def answer(self, z0: np.ndarray) -> Predictions:
        """The answers for starts of latents ``z0`` (n, d)."""
        z0 = np.asarray(z0, dtype=np.float64).reshape(-1, self.grid.dim)
        pred, case, decided = self.rule.predict(z0, self._orbits(z0))
        attractor = np.where((case == "basin") & (decided >= 0), self.rule.cell_terminal[np.maximum(decided, 0)], -1)
        margin = self.margin_of.signed(z0, pred)
        cal = self.calibration
        if cal is None:
            p = np.full(len(z0), np.nan)
            s_set, f_set = pred.copy(), ~pred
            outcome = np.where(pred, "success", "failure")
        else:
            p = cal.proba(margin)
            s_set, f_set = cal.sets(p)
            if cal.thresholds is not None:
                ds, df = cal.decided(p)
                outcome = np.where(ds & ~df, "success", np.where(df & ~ds, "failure", "undetermined"))
            else:
                outcome = np.where(s_set & ~f_set, "success", np.where(f_set & ~s_set, "failure", "undetermined"))
        return Predictions(outcome.astype(object), pred, np.array([BASINS[c] for c in case], dtype=object),
                           attractor.astype(np.int64), p, s_set, f_set, margin, z0)

    def predict(self, frames: Any, segmentation: np.ndarray | None = None,
                plate: np.ndarray | None = None) -> Prediction:
        """The answer for one sequence (T, H, W, 3) RGB or (T, S, S) masks, read from its first frames."""
        frames = self._check(frames, batch=False)
        masks = self.masks_of(frames, segmentation, first=self.span, plate=plate)
        return self.answer(self.encode(self.stack(masks)[None])).item(0)

    def predict_batch(self, frames: Any, segmentation: np.ndarray | None = None,
                      plate: np.ndarray | None = None) -> Predictions:
        """The answers for a batch (n, T, ...) of sequences (``plate``: one for all, or one per sequence)."""
        frames = self._check(frames, batch=True)
        if segmentation is not None and np.asarray(segmentation).shape != frames.shape[:4]:
            raise UsageError(f"segmentation has shape {np.asarray(segmentation).shape}, the frames "
                             f"{frames.shape[:4]}: one bool mask (H, W) per frame")
        n, span = len(frames), self.span
        if frames.ndim == 4 and frames.shape[2:] == (self.size, self.size) or (
                segmentation is not None and self.mask_method == "segmentation" and plate is None):
            # frame by frame, the same masks as one sequence at a time: one call for the whole batch
            flat = frames[:, :span].reshape(n * span, *frames.shape[2:])
            seg = None if segmentation is None else np.asarray(segmentation)[:, :span].reshape(n * span,
                                                                                             *frames.shape[2:4])
            masks = self.masks_of(flat, seg).reshape(n, span, self.size, self.size)
            stacks = masks[:, ::self.stride]
        else:  # the colour rule's background is each sequence's own (its first frame's border)
            plates = [plate] * n if plate is None or np.asarray(plate).ndim == 3 else list(plate)
            stacks = np.stack([self.stack(self.masks_of(f, None if segmentation is None else segmentation[i],
                                                        first=span, plate=plates[i])) for i, f in enumerate(frames)])
        return self.answer(self.encode(stacks))

    def predict_online(self, frames: Any, segmentation: np.ndarray | None = None,
                       rng: np.random.Generator | None = None, plate: np.ndarray | None = None) -> Predictions:
        """The answer at every step of one sequence: from the stack of the latest h frames ending at frame k, for
        k = (h − 1)·s .. T − 1 (row j answers at frame (h − 1)·s + j)."""
        frames = self._check(frames, batch=False)
        masks = self.masks_of(frames, segmentation, rng, plate=plate)
        ks = range(self.span - 1, len(masks))
        return self.answer(self.encode(np.stack([self.stack(masks, k) for k in ks])))

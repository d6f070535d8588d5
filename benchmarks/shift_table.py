"""The appearance-shift table: a model unchanged, answering for test sets rendered under shifted appearance.

    python benchmarks/shift_table.py --models pendulum-s1 pendulum-s2 --sets shift/clean shift/light_large ...
        [--mask-method background] [--out-dir shift-table]

Each SET is a project of the model's env collected with `collect --appearance TABLE` (or clean); each model answers
for it with `predict --mask-method M` (default background: the plate, the masks a real camera gives; never the exact
segmentation). Per set: the Morse graph's F1 on each model and their median, the logistic and k-NN on the same z0,
and the IoU of the masks predict used against the exact segmentation the collect recorded (the first stack's
frames).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np


def mask_iou(predictor, project_dir: Path, n: int = 50) -> float | None:
    """Mean IoU of the masks ``predictor`` makes of the first stack's frames against the recorded segmentation."""
    from vmorals_cli.data import load_trajectory
    from vmorals_cli.masking import mask_segmentation
    from vmorals_cli.project import Project

    proj = Project(project_dir)
    ious = []
    for i in proj.trajectory_indices()[:n]:
        tr = load_trajectory(proj.traj_path(i))
        if tr.segmentation is None:
            return None
        span = predictor.span
        got = predictor.masks_of(tr.frames, None, first=span, plate=tr.plate).astype(bool)
        exact, _ = mask_segmentation(tr.segmentation[:span], tr.frames[:span], predictor.mask_cfg)
        exact = exact.astype(bool)
        union = np.logical_or(got, exact).sum()
        ious.append(np.logical_and(got, exact).sum() / union if union else 1.0)
    return float(np.mean(ious))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", required=True)
    ap.add_argument("--sets", nargs="+", required=True)
    ap.add_argument("--mask-method", default="background")
    ap.add_argument("--out-dir", default="shift-table")
    ap.add_argument("--figure", help="also write a PNG of each set's first trajectory: frames beside their masks")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from vmorals_cli import Predictor
    from vmorals_cli.predict import PredictConfig, run
    from vmorals_cli.project import Project

    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [Path(m).name for m in args.models]
    print(f"| test set | {' | '.join(f'F1 {n}' for n in names)} | median F1 | logistic / k-NN on z0 (median) | "
          f"90 % set coverage (median) | mask IoU ({args.mask_method} vs exact) |")
    print("|---|" + "---|" * (len(names) + 4))
    predictor = Predictor.load(args.models[0], mask_method=args.mask_method)
    for s in args.sets:
        f1, lo, kn, cov = [], [], [], []
        for m in args.models:
            summ = run(Project(m), PredictConfig(source=s, out=str(out_dir / f"{Path(m).name}-{Path(s).name}.csv"),
                                                 mask_method=args.mask_method))
            sc = summ["score"]
            f1.append(sc["methods"]["morse_graph"]["f1"])
            lo.append(sc["methods"]["logistic"]["f1"])
            kn.append(sc["methods"]["knn_5"]["f1"])
            cov.append((sc.get("confidence") or {}).get("coverage"))
        iou = mask_iou(predictor, Path(s))
        med = lambda v: float(np.median([x for x in v if x is not None])) if any(x is not None for x in v) else None  # noqa: E731
        fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"| {Path(s).name} | {' | '.join(fmt(v) for v in f1)} | {fmt(med(f1))} | {fmt(med(lo))} / "
              f"{fmt(med(kn))} | {fmt(med(cov))} | {fmt(iou)} |", flush=True)
    (out_dir / "table.json").write_text(json.dumps({"models": args.models, "sets": args.sets}))
    if args.figure:
        figure(predictor, [Path(s) for s in args.sets], Path(args.figure))


def figure(predictor, sets: list[Path], path: Path) -> None:
    """One row per set (its first trajectory, 5 frames over time): the frame beside the mask predict used."""
    import cv2

    from vmorals_cli.data import load_trajectory
    from vmorals_cli.masking import preview_image
    from vmorals_cli.project import Project

    rows = []
    for s in sets:
        proj = Project(s)
        tr = load_trajectory(proj.traj_path(proj.trajectory_indices()[0]))
        rows.append((tr.frames, predictor.masks_of(tr.frames, None, plate=tr.plate)))
    img = preview_image(rows, cols=5, cell=96)
    for k, s in enumerate(sets):  # the set's name on its row
        cv2.putText(img, s.name, (6, 16 + k * img.shape[0] // len(sets)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", img)
    path.write_bytes(png.tobytes())


if __name__ == "__main__":
    main()

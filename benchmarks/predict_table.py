"""The table of docs/predict.md: each model's validation F1 beside its answers on fresh starts (F1 with its 95 %
interval, calibration, conformal coverage, the precision mode, the online monitor).

    python benchmarks/predict_table.py MODEL_PROJECT:FRESH_PROJECT [...] [--out-dir DIR] [--precision 0.98]

MODEL_PROJECT holds a trained, graphed and scored model (`vmorals run --preset X --seed S`); FRESH_PROJECT the new
starts (`vmorals collect` with the preset's settings and a seed never used, e.g. `-n 300 --seed 1001`). Each pair runs
`predict --online` and `predict --precision P` (outputs in --out-dir) and prints one markdown row.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def _f(v, nd: int = 3) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def row(model_dir: Path, fresh: Path, out_dir: Path, precision: float) -> str:
    from vmorals_cli.predict import PredictConfig, run
    from vmorals_cli.project import Project

    project = Project(model_dir)
    name = model_dir.name
    a = run(project, PredictConfig(source=str(fresh), out=str(out_dir / f"{name}.csv"), online=True))
    b = run(project, PredictConfig(source=str(fresh), out=str(out_dir / f"{name}-p{precision}.csv"),
                                   precision=precision))
    val = json.loads((model_dir / "models/vmorals/score/score_val.json").read_text())
    sc, conf, on = a["score"], a["score"]["confidence"], a["online"]
    pm = b["score"]["confidence"]["precision_mode"]
    iv = sc["intervals"]["f1"]["morse_graph"]
    f1 = sc["methods"]["morse_graph"]["f1"]
    lo = sc["intervals"]["difference"]["logistic"]
    return (f"| {name} | {_f(val['methods']['morse_graph']['f1'])} | {_f(f1)} [{_f(iv[0], 2)}–{_f(iv[1], 2)}] | "
            f"{_f(sc['methods']['logistic']['f1'])} ({lo['verdict']}) | {_f(conf['coverage'])} "
            f"({_f(conf['coverage_success'], 2)} / {_f(conf['coverage_failure'], 2)}) | {_f(conf['ece'])} "
            f"({_f(conf['logistic']['ece'])}) | {_f(conf['brier'])} | {_f(pm['precision'])} on {_f(pm['decided'])} | "
            f"{_f(on['accuracy'][0])} → min {_f(min(on['accuracy']))} | {on['median_lead_frames']} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="MODEL_PROJECT:FRESH_PROJECT")
    ap.add_argument("--out-dir", default="predict-table")
    ap.add_argument("--precision", type=float, default=0.98)
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    print("| model | val F1 | fresh F1 [95 %] | logistic F1 (graph vs it) | 90 % set coverage (success / failure) | "
          f"ECE (logistic) | Brier | precision mode {args.precision} | online accuracy | median failure lead (frames) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for pair in args.pairs:
        m, f = pair.split(":", 1)
        print(row(Path(m), Path(f), out_dir, args.precision), flush=True)


if __name__ == "__main__":
    main()

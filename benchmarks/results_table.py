"""The results table: presets for Pendulum, CartPole (LQR, and the LQR on the state seen in the frames), Humanoid,
Acrobot (caught by a SAC policy), the worked example (InvertedDoublePendulum), and on request the acrobot swing-up
(``--systems acrobot-swingup``: the chaotic case, in its own table) x latent dim {2, 3} x seeds,
plus the MORALS state reference and the Humanoid noise rows (``--noise``: sigma 25 and 50, with and without the
denoise, on the Humanoid runs' own trajectories), each run in its own project directory; writes docs/results.md.

Resumable: every run is `vmorals run`, which skips the stages already done with the same settings, so re-running
this script only does what is missing. One project per (system, seed) holds the models `vmorals-d2`,
`vmorals-d3` and `morals-d2` on the very same trajectories and split. ``--jobs N`` runs N projects at a time (the
models of one project always one after the other). The report keeps everything below KEEP_MARKER of the existing
file (the sections written by hand) under the tables it generates.

    python benchmarks/results_table.py --noise --jobs 2         # everything (`make results`; hours on 2 cores)
    python benchmarks/results_table.py --systems pendulum --seeds 0 --dims 3
    python benchmarks/results_table.py --report-only            # rebuild docs/results.md and docs/figures from finished runs
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"  # where copy_figures puts the pictures the report shows
PAPER = {  # F1 on validation from the V-MORALS paper (V-MORALS d=2, d=3, MORALS state d=2)
    "pendulum": (0.56, 0.64, 0.89),
    "cartpole": (0.29, 0.81, 0.81),
    "acrobot": (0.65, 0.82, None),
    "cartpole-vision": (0.24, 0.84, None),  # the paper's CartPole under DDPG from pixels
    "humanoid": (0.54, 0.84, 0.91),  # the paper's Humanoid under SAC (ours: the balance controller)
}
#: The systems whose targets also ask for the Morse graph within CEILING_GAP of the true-state k-NN.
CEILING_ROWS = ("cartpole-vision", "humanoid", "acrobot")
CEILING_GAP = 0.03
NOISE_LEVELS = (25.0, 50.0)
#: The noise-robustness rows are the paper's noise study: the Humanoid, d = 3. sigma = 50 + denoise on every seed (the
#: target is their median), the other three on the first seed. Each noise project starts from the base
#: project's collected trajectories and stored split (``seed_from``): the same trajectories, collect not re-run.
NOISE_SYSTEM = "humanoid"
NOISE_TARGET = (50.0, True, 0.85)
#: Systems whose outcome is nearly chaotic in the start (docs/environments.md): reported in their own table, out of
#: the headline rows and the targets.
CHAOTIC = {"acrobot-swingup": "the energy-shaping swing-up (preset acrobot-swingup): 29 % of outcomes flip when the "
                              "start moves by 1e-3, a k-NN on the true start reaches F1 0.60-0.65 (docs/environments.md)"}
#: Systems that are worked examples (examples/<folder>/): their preset file, and the folder put on PYTHONPATH (their
#: --init module). Their runs start in the repository root, where the preset's sb3: path points.
EXAMPLES = {"idp": ROOT / "examples" / "inverted_double_pendulum" / "idp.toml"}
TITLES = {"pendulum": "Pendulum", "cartpole": "CartPole",
          "acrobot": "Acrobot caught near upright by a SAC policy (`acrobot-balance`)",
          "acrobot-swingup": "Acrobot swing-up (the chaotic case)",
          "cartpole-vision": "CartPole under a controller acting on the frames (`vision-lqr`)",
          "humanoid": "dm_control's Humanoid under a balance controller (`humanoid`)",
          "idp": "gymnasium's InvertedDoublePendulum-v5 under a SAC policy, `idp`"}


def vmorals() -> list[str]:
    exe = Path(sys.executable).with_name("vmorals")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "vmorals_cli"]


def preset_args(system: str) -> list[str]:
    return ["--preset", str(EXAMPLES.get(system, system))]


def run_one(project: Path, args: list[str], log: Path) -> int:
    cmd = vmorals() + ["--project", str(project), "run", *args]
    paths = [str(p.parent) for p in EXAMPLES.values()] + [os.environ.get("PYTHONPATH", "")]
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "a") as fh:
        fh.write(f"\n$ {' '.join(cmd)}\n")
        fh.flush()
        rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT,
                             env={**os.environ, "COLUMNS": "120", "PYTHONPATH": os.pathsep.join(p for p in paths if p)})
    print(f"  {'ok ' if rc == 0 else 'FAIL'} {project.name} {' '.join(args)} ({time.perf_counter() - t0:.0f} s)",
          flush=True)
    return rc


def manifest(project: Path) -> dict:
    p = project / "manifest.json"
    return json.loads(p.read_text())["stages"] if p.exists() else {}


_STATE_KNN: dict[tuple[Path, int], float | None] = {}


def state_knn_f1(project: Path, k: int = 5, frame: int = 0) -> float | None:
    """F1 of a k-NN on the TRUE initial state (hinge angles as cos/sin, standardised), train -> val split: how
    predictable the outcome is from the initial condition at all (a reference ceiling, not a V-MORALS input).
    ``frame`` > 0: the true state at that frame instead (the last frame of a model's first stack, which z0 sees)."""
    if (project, frame) in _STATE_KNN:
        return _STATE_KNN[(project, frame)]
    import numpy as np

    from vmorals_cli import registry
    from vmorals_cli.data import load_trajectory
    from vmorals_cli.metrics import binary_metrics, knn_baseline
    from vmorals_cli.dataset import angle_features

    split_file = project / "split.json"
    stages = manifest(project)
    if not split_file.exists() or "data" not in stages:
        return None
    split = json.loads(split_file.read_text())
    cls = registry.load(registry.ENV_GROUP, stages["data"]["params"]["env"])
    env = cls(render_mode=None, size=max(16, getattr(cls, "min_size", 0)))
    hinge = env.angle_mask()
    env.close()

    def feats(ids):
        return np.array([angle_features(load_trajectory(project / "data" / f"traj_{int(i):05d}.npz").states[frame],
                                        hinge)
                         for i in ids])

    labels = {int(i): int(v) for i, v in split["labels"].items()}
    xtr, xva = feats(split["train"]), feats(split["val"])
    ytr = np.array([labels[int(i)] for i in split["train"]])
    yva = np.array([labels[int(i)] for i in split["val"]])
    mu, sd = xtr.mean(0), xtr.std(0) + 1e-12
    _STATE_KNN[(project, frame)] = binary_metrics(yva, knn_baseline((xtr - mu) / sd, ytr, (xva - mu) / sd, k))["f1"]
    return _STATE_KNN[(project, frame)]


def first_stack_frame(params: dict) -> int:
    """The last frame of a model's first stack (train params): (h - 1) s for images, 0 for states."""
    if params.get("observations", "image") != "image":
        return 0
    return (int(params.get("history", 3)) - 1) * int(params.get("history_stride", 1))


def model_row(project: Path, model: str) -> dict | None:
    stages = manifest(project)
    score_file = project / "models" / model / "score" / "score_val.json"
    if f"score:{model}" not in stages or not score_file.exists():
        return None
    res = json.loads(score_file.read_text())
    g = stages[f"graph:{model}"]["figures"]
    times = {s: stages[k]["duration_s"] for s, k in
             [("collect", "data"), ("mask", "mask"), ("train", f"train:{model}"), ("graph", f"graph:{model}"),
              ("roa", f"roa:{model}"), ("score", f"score:{model}")] if k in stages}
    knn = next(k for k in res["methods"] if k.startswith("knn"))
    mg_json = project / "models" / model / "graph" / "morse_graph.json"
    chosen = (json.loads(mg_json.read_text()).get("selection") or {}).get("chosen") if mg_json.exists() else None
    n, succ = res["trajectories"], res["successes"]
    losses = project / "models" / model / "losses.csv"
    if losses.exists():  # the training time of every epoch, a resumed or extended run included
        with open(losses, newline="") as fh:
            times["train"] = sum(float(r["seconds"]) for r in csv.DictReader(fh) if r["split"] == "train")
    times["refit"] = float(stages.get(f"train:{model}", {}).get("figures", {}).get("refit_seconds", 0.0))
    return {
        "all_success_f1": 2 * succ / (n + succ) if n else None,
        "chosen": chosen,
        "rule": res.get("rule", {}),
        "mg": res["methods"]["morse_graph"],
        "majority": res["methods"]["majority"],
        "logistic": res["methods"]["logistic"],
        "knn": res["methods"][knn],
        # the paired 95 % bootstrap interval of the graph's F1 minus the logistic's (at / over / under), where the
        # score file has it
        "vs_logistic": ((res.get("intervals") or {}).get("difference") or {}).get("logistic", {}).get("verdict"),
        "coverage": res["coverage"],
        "success_fraction": stages["data"]["figures"].get("success_fraction"),
        "state_knn": state_knn_f1(project),
        "state_knn_z0": state_knn_f1(project, frame=first_stack_frame(stages[f"train:{model}"].get("params", {}))),
        "epochs": stages[f"train:{model}"]["figures"].get("epochs"),
        "morse_sets": g["morse_sets"],
        "attractors": g["attractors"],
        "graph": res.get("graph", {}),
        "basin_only": res["methods"].get("morse_graph_basin_only", {}),
        "paper_rules": res["methods"].get("morse_graph_paper_rules", {}),
        "lenient": res["methods"].get("authors_lenient_count", {}),
        "cells_per_axis": 2 ** int(g["selected_subdiv"]) if "selected_subdiv" in g else None,
        "times": times,
        "host": stages[f"score:{model}"].get("host", "?"),
        "device": stages[f"train:{model}"].get("device", "?"),
    }


def _med(values: list[float | None]) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "–"
    med = statistics.median(vals)
    if all(isinstance(v, int) for v in vals):
        return f"{med:g}" if len(vals) == 1 else f"{med:g} [{min(vals)}–{max(vals)}]"
    if len(vals) == 1:
        return f"{med:.3f}"
    return f"{med:.3f} [{min(vals):.2f}–{max(vals):.2f}]"


#: Everything from this line on in the existing report (the section written by hand: what the tables mean) is kept,
#: under the newly generated tables.
KEEP_MARKER = "<!-- written by hand below this line: benchmarks/results_table.py keeps it -->"


def write_report(root: Path, systems: list[str], dims: list[int], seeds: list[int], out: Path) -> str:
    lines = [
        "# Results: V-MORALS on our own data (" + ", ".join(TITLES.get(s, s) for s in systems) + ")",
        "",
        "Generated by `benchmarks/results_table.py` from the runs under "
        f"`{root.relative_to(ROOT) if root.is_relative_to(ROOT) else root}` (not committed); every figure below was "
        "measured in those runs. F1 etc. are on the **held-out validation trajectories** (20%, split by trajectory, "
        "stratified, stored in each project), median over seeds with the [min–max] range. Positive = success. "
        "Beside the Morse-graph prediction: the majority-class predictor, a logistic regression and a k-NN (k=5) on "
        "the same initial latent z0, trained on the training split. MORALS = the same pipeline on the true states "
        "(`--observations state`, d=2) on the same trajectories. *k-NN on true state* = a k-NN (k=5) on the true "
        "initial state (angles as cos/sin, standardised): how predictable the outcome is from the initial condition "
        "at all, a reference that no image method is expected to beat by much. *at z0's frame*: the same on the true "
        "state at the last frame of the first stack, the moment z0 describes (frame (h-1)s: 2 for 3 consecutive "
        "masks, 4 with `--history-stride 2`).",
        "",
        "*always success* = predicting success for every trajectory (its F1 is 2s/(1+s) for a success fraction s; "
        "when successes are the majority it is the majority predictor). Accuracy columns: the Morse graph's and the "
        "majority predictor's.",
        "",
        "| system | d | seeds | success frac. | MG precision | MG recall | **MG F1** | MG acc. | majority acc. "
        "| majority F1 | always success F1 | logistic F1 "
        "| k-NN F1 | MORALS (state) F1 | k-NN on true state F1 | at z0's frame | paper V-MORALS F1 | paper MORALS F1 | Morse sets "
        "| attractors | coverage | epochs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    header_at = len(lines) - 2
    chosen_lines, target_rows = [], []
    timing_rows = []
    hosts = set()
    chaotic_lines: list[str] = []
    for system in systems:
        table = chaotic_lines if system in CHAOTIC else lines
        morals = [model_row(root / f"{system}-s{s}", "morals-d2") for s in seeds]
        morals = [r for r in morals if r]
        for d in dims:
            rows = [model_row(root / f"{system}-s{s}", f"vmorals-d{d}") for s in seeds]
            done = [r for r in rows if r]
            paper = PAPER.get(system, ("–", "–", None))
            if not done:
                table.append(f"| {system} | {d} | 0 | – | – | – | not run | – | – | – | – | – | – | – | – | – | "
                             f"{paper[d - 2]} | {paper[2] or '–'} | – | – | – | – |")
                continue
            hosts |= {r["host"] for r in done}
            g = lambda key, sub: [r[key][sub] for r in done]  # noqa: E731
            table.append(
                f"| {system} | {d} | {len(done)} | {_med([r['success_fraction'] for r in done])} "
                f"| {_med(g('mg', 'precision'))} | {_med(g('mg', 'recall'))} | **{_med(g('mg', 'f1'))}** "
                f"| {_med(g('mg', 'accuracy'))} | {_med(g('majority', 'accuracy'))} "
                f"| {_med(g('majority', 'f1'))} | {_med([r['all_success_f1'] for r in done])} "
                f"| {_med(g('logistic', 'f1'))} | {_med(g('knn', 'f1'))} "
                f"| {_med([r['mg']['f1'] for r in morals]) if d == 2 else '–'} | {_med([r['state_knn'] for r in done])} "
                f"| {_med([r['state_knn_z0'] for r in done])} | {paper[d - 2]} | {paper[2] or '–'} "
                f"| {_med([r['morse_sets'] for r in done])} | {_med([r['attractors'] for r in done])} "
                f"| {_med([r['coverage'] for r in done])} | {', '.join(str(r['epochs']) for r in done)} |"
            )
            for s_, r in zip(seeds, rows):
                if not r:
                    continue
                timing_rows.append((system, d, r["times"]))
                c = r["chosen"] or {}
                chosen_lines.append(
                    f"| {system} | {d} | {s_} | {c.get('subdiv', '–')} | {c.get('steps', '–')} | {c.get('delta', '–')} "
                    f"| {r['rule'].get('terminals', 'attractors')} | {r['rule'].get('ambiguous', '–')} "
                    f"| {c['train_f1']:.3f} | {r['mg']['f1'] or 0:.3f} |" if c else
                    f"| {system} | {d} | {s_} | – | – | – | – | – | – | {r['mg']['f1'] or 0:.3f} |")
            if system not in PAPER or system in CHAOTIC:  # a worked example or the chaotic case: no target
                continue
            med = statistics.median([r["mg"]["f1"] or 0.0 for r in done])
            goal = 0.95 if d == 3 else 0.90
            target_rows.append(f"| {system.capitalize()} d={d} ≥ {goal:.2f} | {med:.4f} ({_med(g('mg', 'f1'))}) "
                               f"| {'yes' if med >= goal else '**no**'} |")
            per_seed = [f"{(r['mg']['f1'] or 0):.3f} vs {r['logistic']['f1'] or 0:.3f} / {r['knn']['f1'] or 0:.3f}"
                        + (f" ({r['vs_logistic']} the logistic, paired 95 %)" if r.get("vs_logistic") else "")
                        for r in done]
            ok = all((r["mg"]["f1"] or 0) >= (r["logistic"]["f1"] or 0) - 1e-12
                     and (r["mg"]["f1"] or 0) >= (r["knn"]["f1"] or 0) - 0.02 for r in done)
            target_rows.append(f"| {system.capitalize()} d={d}: MG F1 ≥ logistic and within 0.02 of k-NN (per seed) "
                               f"| {'; '.join(per_seed)} | {'yes' if ok else '**no**'} |")
            if system in CEILING_ROWS:
                ceiling = statistics.median([r["state_knn"] or 0.0 for r in done])
                target_rows.append(f"| {system.capitalize()} d={d}: MG F1 within {CEILING_GAP:g} of the true-state "
                                   f"k-NN (medians) | {med:.3f} vs {ceiling:.3f} "
                                   f"| {'yes' if med >= ceiling - CEILING_GAP else '**no**'} |")
    if chaotic_lines:
        lines += ["", "## The chaotic case (not a headline row)", "",
                  *[f"- {system}: {why}." for system, why in CHAOTIC.items() if system in systems], "",
                  lines[header_at], lines[header_at + 1], *chaotic_lines]
    if chosen_lines:
        lines += [
            "",
            "## Graph settings chosen on the training split (`graph --select`)",
            "",
            "Per run: the candidate (subdiv, steps, δ, terminal rule, ambiguous rule) `graph --select` chose on the "
            "TRAINING trajectories (the preset's `--select-rank truth`, docs/graph.md; train F1 = its training F1 "
            "with fallbacks); the validation F1 is shown for reference and was not used.",
            "",
            "| system | d | seed | subdiv | steps | δ | terminal sets | ambiguous | train F1 (selection) | val F1 |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *chosen_lines,
        ]
    lines += truth_section(root, systems, dims, seeds)
    noise_lines = []
    target_f1 = []
    for sigma, denoise, seed in noise_runs(seeds):
        r = model_row(noise_project(root, sigma, denoise, seed), "vmorals-d3")
        if not r:
            continue
        if (sigma, denoise) == NOISE_TARGET[:2]:
            target_f1.append(r["mg"]["f1"] or 0.0)
        noise_lines.append(
            f"| {NOISE_SYSTEM} | 3 | {seed} | σ = {sigma:g} | {'yes' if denoise else 'no'} | {r['mg']['f1'] or 0:.3f} "
            f"| {(r['basin_only'].get('f1') or 0):.3f} | {r['coverage']:.3f} | {r['logistic']['f1'] or 0:.3f} "
            f"| {r['knn']['f1'] or 0:.3f} | {r['morse_sets']} | {r['attractors']} |")
    if target_f1:
        sigma, denoise, goal = NOISE_TARGET
        med = statistics.median(target_f1)
        target_rows.append(f"| {NOISE_SYSTEM.capitalize()} noise σ={sigma:g}{' + denoise' if denoise else ''} ≥ "
                           f"{goal:.2f} (d=3, median of {len(target_f1)} seeds) | {med:.4f} "
                           f"| {'yes' if med >= goal else '**no**'} |")
    if noise_lines:
        lines += [
            "",
            "## Robustness: Gaussian image noise before masking (`mask --noise SIGMA`, 0–255 units), on the "
            "trajectories of the noise-free runs",
            "",
            "| system | d | seed | noise | denoise | MG F1 | basin-only F1 | coverage | logistic F1 | k-NN F1 "
            "| Morse sets | attractors |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
            *noise_lines,
            "",
            "The paper's F1 under noise fell to 0.26 (d=2) / 0.30 (d=3) on Humanoid.",
        ]
    if timing_rows:
        lines += ["", "## Wall time per stage (seconds, one run each)", "",
                  "| system | d | collect | mask | train | LD refit | graph | roa | score |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for system, d, t in timing_rows:
            lines.append(f"| {system} | {d} | " + " | ".join(f"{t.get(s, 0):.0f}" for s in
                                                              ("collect", "mask", "train", "refit", "graph", "roa", "score")) + " |")
        lines.append("")
        lines.append("collect and mask are shared by the models of one project (the same trajectories), so they "
                     "are paid once per system and seed. train = the summed epoch times in losses.csv (a resumed or "
                     "extended training included; the epochs ran with 1 or 2 threads, see below); LD refit = `train "
                     "--dyn-refit` after them (0 where the model has none); graph includes "
                     "every candidate of `--select` (28 with the presets: 2 grids x 7 R x 2 δ). Runs made two at a "
                     "time share the 2 cores, so their times are not those of a quiet machine.")
    lines += ["", f"Machine: {', '.join(sorted(hosts)) or platform.node()} — {os.cpu_count()} CPU cores, no GPU "
              f"(Python {platform.python_version()})."]
    if target_rows:
        lines += ["", "## Targets against what was measured", "",
                  "| target (median over seeds, validation) | measured Morse-graph F1 | met? |", "|---|---|---|",
                  *target_rows]
    lines += figures_section(root, systems, seeds[0], out)
    text = "\n".join(lines) + "\n"
    kept = out.read_text().partition(KEEP_MARKER) if out.exists() else ("", "", "")
    if kept[1]:  # the sections written by hand below the marker stay, under the new tables
        text += "\n" + KEEP_MARKER + kept[2]
    out.write_text(text)
    return text


def figures_section(root: Path, systems: list[str], seed: int, out: Path) -> list[str]:
    """A table of the roa.png / morse_graph.png copies in docs/figures of ``systems``' runs under ``root``
    (figure_run), the links relative to ``out``; a system whose run is not under ``root`` is left out (an older copy
    in docs/figures is not of these runs)."""
    rel = os.path.relpath(FIGURES, out.parent)
    rows = []
    for system in systems:
        if (found := figure_run(root, system, seed)) is None:
            continue
        d = found[0]
        roa, mg = FIGURES / f"{system}_roa_d{d}.png", FIGURES / f"{system}_morse_graph_d{d}.png"
        if roa.exists():
            graph = f"![]({rel}/{mg.name})" if mg.exists() else "–"
            preset, env = system, ""
            if system in EXAMPLES:  # a worked example: its preset file, its folder on PYTHONPATH (as run_one runs it)
                preset = os.path.relpath(EXAMPLES[system], ROOT)
                env = f"PYTHONPATH={os.path.relpath(EXAMPLES[system].parent, ROOT)} "
            command = f"`{env}vmorals run --preset {preset} --latent-dim {d} --seed {seed} --model vmorals-d{d}`"
            rows.append(f"| {TITLES.get(system, system)} | {d} | ![]({rel}/{roa.name}) | {graph} | {command} |")
    if not rows:
        return []
    return ["", "## Figures (the first seed; d = 3, or d = 2 where d = 3 has not run)", "",
            "Each pair is the `roa` stage's `roa.png` and `morse_graph.png` (in `models/vmorals-dD/roa/`) of the run "
            "whose command is in the last column, copied to docs/figures by this script.", "",
            "| system | d | regions of attraction | Morse graph | made by |", "|---|---|---|---|---|", *rows]


#: The targets of a true Morse graph: cells per axis by d, non-trivial Morse sets, coverage, basin-only F1.
TRUTH_TARGETS = {"cells": {2: 256, 3: 64}, "nontrivial": 6, "coverage": 0.9,
                 "basin_only": {"pendulum": 0.95, "cartpole": 0.88}}


def _lenient(r: dict) -> str:
    m = r.get("lenient") or {}
    return "not scored" if m.get("f1") is None else f"{m['f1']:.3f} ({m['dropped']})"


def truth_section(root: Path, systems: list[str], dims: list[int], seeds: list[int]) -> list[str]:
    """What the Morse graph itself says, per run, and the targets of a true graph (median over the seeds)."""
    rows, targets = [], []
    for system in systems:
        for d in dims:
            done = []
            for s_ in seeds:
                r = model_row(root / f"{system}-s{s_}", f"vmorals-d{d}")
                if not r or not r["graph"]:
                    continue
                done.append(r)
                gr = r["graph"]
                att = ", ".join(f"{a['outcome']} ({a['size']} cells{', trivial' if a.get('trivial') else ''}"
                                f"{', closed' if a.get('closed') else ', paths leave the model'})" for a in gr.get("attractors", []))
                rows.append(
                    f"| {system} | {d} | {s_} | {r['cells_per_axis'] or '–'} | {gr.get('morse_sets')} "
                    f"| {gr.get('nontrivial_morse_sets')} | {att} | {'yes' if gr.get('outcomes_as_attractors') else '**no**'} "
                    f"| {gr.get('data_terminal_sets')} | {r['coverage']:.3f} | {r['basin_only'].get('f1') or 0:.3f} "
                    f"| {r['paper_rules'].get('f1') or 0:.3f} | {r['mg']['f1'] or 0:.3f} | {r['logistic']['f1'] or 0:.3f} "
                    f"| {r['knn']['f1'] or 0:.3f} | {_lenient(r)} |")
            if not done or system not in TRUTH_TARGETS["basin_only"]:
                continue
            med = lambda xs: statistics.median(xs)  # noqa: E731
            both = all(r["graph"].get("outcomes_as_attractors") and not r["graph"].get("data_terminal_sets")
                       for r in done)
            cells = min(r["cells_per_axis"] or 0 for r in done)
            nontriv = med([r["graph"].get("nontrivial_morse_sets") or 0 for r in done])
            cov = med([r["coverage"] for r in done])
            basin = med([r["basin_only"].get("f1") or 0 for r in done])
            goal = TRUTH_TARGETS["basin_only"][system]
            vs = all((r["mg"]["f1"] or 0) >= (r["logistic"]["f1"] or 0) - 1e-12
                     and (r["mg"]["f1"] or 0) >= (r["knn"]["f1"] or 0) - 0.02 for r in done)
            yes = lambda ok: "yes" if ok else "**no**"  # noqa: E731
            name = f"{system.capitalize()} d={d} ({len(done)} seeds)"
            targets += [
                f"| {name} | both outcomes attractors on every seed, no data-held set | "
                f"{sum(bool(r['graph'].get('outcomes_as_attractors')) for r in done)}/{len(done)} | {yes(both)} |",
                f"| {name} | ≥ {TRUTH_TARGETS['cells'][d]} cells per axis | min {cells} | "
                f"{yes(cells >= TRUTH_TARGETS['cells'][d])} |",
                f"| {name} | ≤ {TRUTH_TARGETS['nontrivial']} non-trivial Morse sets (median) | {nontriv:g} | "
                f"{yes(nontriv <= TRUTH_TARGETS['nontrivial'])} |",
                f"| {name} | coverage ≥ {TRUTH_TARGETS['coverage']} (median) | {cov:.3f} | "
                f"{yes(cov >= TRUTH_TARGETS['coverage'])} |",
                f"| {name} | basin-only F1 ≥ {goal} (median) | {basin:.3f} | {yes(basin >= goal)} |",
                f"| {name} | F1 ≥ logistic and within 0.02 of k-NN (every seed) | "
                + "; ".join(f"{r['mg']['f1'] or 0:.3f} vs {r['logistic']['f1'] or 0:.3f} / {r['knn']['f1'] or 0:.3f}"
                            for r in done) + f" | {yes(vs)} |",
            ]
    if not rows:
        return []
    return [
        "", "## What the Morse graph itself says (per run)", "",
        "Morse sets all / non-trivial (Conley index test, docs/graph.md), the attractors with the outcome the "
        "training final latents give them (*closed* = F maps it into itself; else some of its paths leave the valid "
        "cells), whether both outcomes are held by "
        "non-trivial attractors, how many data-held terminal sets the chosen rule added, coverage (validation "
        "starts in a unique basin), **basin-only F1** (ambiguous and outside starts count as wrong), F1 under the "
        "paper's fixed rules on the chosen graph, and the F1 with fallbacks beside the baselines. Last column, apart "
        "from the rest: the **V-MORALS authors' lenient count** on the paper's rules (a start counts as right when "
        "its cell can reach an attractor of its *true* label; starts outside the grid dropped, their number in "
        "brackets). It reads the label it is judged on, so it is an upper bound, not a prediction: it is here only "
        "to compare with the paper's numbers like for like (docs/graph.md).", "",
        "| system | d | seed | cells/axis | Morse sets | non-trivial | attractors | both outcomes | data-held sets "
        "| coverage | basin-only F1 | paper-rules F1 | F1 | logistic F1 | k-NN F1 | authors' lenient count F1 (dropped) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "", "### Targets of a true Morse graph", "",
        "| run | target | measured | met? |", "|---|---|---|---|", *targets,
    ]


def run_projects(runs: dict[Path, list[list[str]]], root: Path, jobs: int) -> None:
    """Every project's runs in order, ``jobs`` projects at a time (each run one `vmorals run` process)."""
    from concurrent.futures import ThreadPoolExecutor

    def one(proj: Path) -> None:
        for args in runs[proj]:
            run_one(proj, args, root / "logs" / f"{proj.name}.log")

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        list(pool.map(one, runs))


def noise_runs(seeds: list[int]) -> list[tuple[float, bool, int]]:
    """(sigma, denoise, seed) of every noise run: NOISE_TARGET's on every seed, the others on the first."""
    return [(sigma, denoise, seed) for sigma in NOISE_LEVELS for denoise in (False, True) for seed in seeds
            if seed == seeds[0] or (sigma, denoise) == NOISE_TARGET[:2]]


def noise_project(root: Path, sigma: float, denoise: bool, seed: int) -> Path:
    return root / f"{NOISE_SYSTEM}-noise{int(sigma)}{'-denoise' if denoise else ''}-s{seed}"


def seed_from(base: Path, proj: Path) -> None:
    """A new noise project starts from ``base``'s collected trajectories (hard links), its data record and its stored
    split: the same trajectories and validation starts, and `vmorals run` skips collect. Nothing when ``proj``
    already exists or ``base`` has no data yet (the run then collects the same trajectories itself)."""
    if proj.exists() or not (base / "data").is_dir() or not (base / "manifest.json").exists():
        return
    manifest = json.loads((base / "manifest.json").read_text())
    if "data" not in manifest.get("stages", {}):
        return
    proj.mkdir(parents=True)
    shutil.copytree(base / "data", proj / "data", copy_function=os.link)
    if (base / "split.json").exists():
        shutil.copy2(base / "split.json", proj / "split.json")
    manifest["stages"] = {"data": manifest["stages"]["data"]}
    (proj / "manifest.json").write_text(json.dumps(manifest, indent=2))


def figure_run(root: Path, system: str, seed: int) -> tuple[int, Path] | None:
    """(d, roa folder) of the run whose pictures docs/figures shows for ``system``: seed ``seed``, d = 3, else d = 2;
    None when neither has a roa.png."""
    for d in (3, 2):
        roa_dir = root / f"{system}-s{seed}" / "models" / f"vmorals-d{d}" / "roa"
        if (roa_dir / "roa.png").exists():
            return d, roa_dir
    return None


def copy_figures(root: Path, systems: list[str], seed: int) -> None:
    FIGURES.mkdir(parents=True, exist_ok=True)
    for system in systems:
        if (found := figure_run(root, system, seed)) is None:
            continue
        d, roa_dir = found
        shutil.copy(roa_dir / "roa.png", FIGURES / f"{system}_roa_d{d}.png")
        if (roa_dir / "morse_graph.png").exists():
            shutil.copy(roa_dir / "morse_graph.png", FIGURES / f"{system}_morse_graph_d{d}.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", default="pendulum,cartpole,cartpole-vision,humanoid,acrobot,idp",
                    help="comma-separated; acrobot-swingup (the chaotic case, its own table) is not in the default")
    ap.add_argument("--dims", default="2,3")
    ap.add_argument("--seeds", default="1,2", help="seed 0 is the development/tuning seed, not reported")
    ap.add_argument("--root", default=str(ROOT / "runs"))
    ap.add_argument("--no-morals", action="store_true", help="leave out the MORALS state reference")
    ap.add_argument("--noise", action="store_true", help="also the Humanoid noise-robustness rows (after the "
                    "humanoid runs: they reuse its trajectories)")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--jobs", type=int, default=1, help="projects run at a time (each `vmorals run` one process; on 2 "
                    "cores 2 jobs of one torch thread each)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads per training (0 = auto)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results.md"))
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.FIELD=VALUE",
                    help="passed on to every `vmorals run` (e.g. train.max_minutes=0)")
    a = ap.parse_args()
    systems = a.systems.split(",")
    dims = [int(x) for x in a.dims.split(",")]
    seeds = [int(x) for x in a.seeds.split(",")]
    root = Path(a.root).resolve()
    extra = ["--set", f"train.threads={a.threads}"] if a.threads else []
    for assignment in a.set:
        extra += ["--set", assignment]
    if not a.report_only:
        base = {}  # project -> its runs, in order (the models of one project share its trajectories: never two at once)
        for system in systems:
            for seed in seeds:
                proj = root / f"{system}-s{seed}"
                base[proj] = [[*preset_args(system), "--latent-dim", str(d), "--seed", str(seed), "--model",
                               f"vmorals-d{d}", *extra] for d in dims]
                if not a.no_morals:
                    base[proj].append([*preset_args(system), "--observations", "state", "--latent-dim", "2",
                                       "--seed", str(seed), "--model", "morals-d2", *extra])
        run_projects(base, root, a.jobs)
        if a.noise:  # after the runs whose trajectories they reuse
            noise = {}
            for sigma, denoise, seed in noise_runs(seeds):
                proj = noise_project(root, sigma, denoise, seed)
                seed_from(root / f"{NOISE_SYSTEM}-s{seed}", proj)
                sets = ["--set", f"mask.noise={sigma}", "--set", f"mask.denoise={'true' if denoise else 'false'}"]
                noise[proj] = [[*preset_args(NOISE_SYSTEM), "--latent-dim", "3", "--seed", str(seed), "--model",
                                "vmorals-d3", *sets, *extra]]
            run_projects(noise, root, a.jobs)
    copy_figures(root, systems, seeds[0])  # the figures of the runs the tables are made from
    print(write_report(root, systems, dims, seeds, Path(a.out)))


if __name__ == "__main__":
    main()

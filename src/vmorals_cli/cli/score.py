"""`vmorals score`: precision/recall/F1 of the Morse graph's prediction, beside the baselines."""

from __future__ import annotations

import typer

from ..score import ScoreConfig
from ..success import phase_hint
from .common import callbacks_of, console, err_console, project_of
from .options import config_command


def _f(v) -> str:
    return "-" if v is None else f"{v:.3f}"


@config_command(ScoreConfig)
def score(ctx: typer.Context, cfg: ScoreConfig) -> None:
    """Score the outcome prediction from each trajectory's initial latent (positive = success)."""
    from ..score import run

    report(project_of(ctx), run(project_of(ctx), cfg, callbacks_of(ctx)))


def interval_table(sc: dict, title: str):
    """F1 with its 95 % bootstrap interval per method, and the graph's F1 minus the method's (paired): a table
    that fits 80 columns."""
    from rich import box
    from rich.table import Table

    iv = sc["intervals"]
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    for col in ("method", "F1", "95 % int.", "graph − it", "", "acc."):
        table.add_column(col, justify="left" if col in ("method", "") else "right", no_wrap=True)
    for name, m in sc["methods"].items():
        ci, diff = iv["f1"].get(name), iv["difference"].get(name)
        d = "" if diff is None or diff["interval"] is None else f"{diff['interval'][0]:+.3f}..{diff['interval'][1]:+.3f}"
        table.add_row(name, _f(m["f1"]), "-" if ci is None else f"{ci[0]:.3f}-{ci[1]:.3f}", d,
                      "" if diff is None else (diff["verdict"] or ""), _f(m["accuracy"]))
    return table


def confidence_line(conf: dict) -> str:
    """One line of the confidence measures (calibration.confidence_measures)."""
    line = (f"confidence: ECE {conf['ece']:.3f}, Brier {conf['brier']:.3f} (logistic on z0: ECE "
            f"{conf['logistic']['ece']:.3f}, Brier {conf['logistic']['brier']:.3f}); {1 - conf.get('alpha', 0.1):.0%} "
            f"conformal sets cover {conf['coverage']:.3f} (success {_f(conf['coverage_success'])}, failure "
            f"{_f(conf['coverage_failure'])}), one outcome in {conf['set_single']:.3f}")
    pm = conf.get("precision_mode")
    if pm:
        line += f"; precision mode: {_f(pm['precision'])} on {pm['decided']:.3f} of the starts decided"
    return line


def report(project, rec: dict) -> None:
    """Print the score table (Morse graph beside the baselines) of a score record."""
    from rich.table import Table

    res = rec["result"]
    model, split = rec["params"]["model"], rec["params"]["split"]
    rule = rec.get("result", {}).get("rule", {})
    ambiguous, outside = rule.get("ambiguous", rec["params"]["ambiguous"]), rec["params"]["outside"]
    table = Table(title=f"Score of model '{model}' on split '{split}' ({res['trajectories']} trajectories, "
                  f"{res['successes']} successes)", title_justify="left")
    table.add_column("method", justify="left", no_wrap=True, min_width=max(len(k) for k in res["methods"]))
    for col in ("prec.", "rec.", "F1", "acc.", "TP", "FP", "FN", "TN"):
        table.add_column(col, justify="right")
    for name, m in res["methods"].items():
        c = m["confusion"]
        table.add_row(name, _f(m["precision"]), _f(m["recall"]), _f(m["f1"]), _f(m["accuracy"]),
                      str(c["tp"]), str(c["fp"]), str(c["fn"]), str(c["tn"]))
    console.print(table)
    cs = res["cases"]
    console.print(f"coverage {res['coverage']:.3f} (z0 in a unique basin: {cs['basin']}, ambiguous: "
                  f"{cs['ambiguous']}, outside the valid cells or reaching no attractor: {cs['outside']})")
    console.print(f"rule: terminal sets {rule.get('terminals', 'attractors')}, ambiguous cells {ambiguous}, "
                  f"outside cells {outside} (see docs/graph.md)")
    lenient = res["methods"].get("authors_lenient_count")
    if lenient is not None:
        console.print(f"authors_lenient_count: the V-MORALS authors' count, not a prediction: a start is right when "
                      f"its cell can reach an attractor of its true label ({lenient['dropped']} starts outside the "
                      "grid dropped); an upper bound, only for comparing with the paper's numbers", highlight=False)
    g = res.get("graph")
    if g:
        atts = ", ".join(f"M{a['id']} {a['outcome']} ({a['size']} cells{', trivial' if a.get('trivial') else ''}"
                         f"{', paths leave the model' if a.get('closed') is False else ''}"
                         f"{', no trajectory ends here: labelled by those passing' if a.get('labelled_by') else ''})"
                         for a in g["attractors"]) or "none"
        nontrivial = g["nontrivial_morse_sets"] if g["nontrivial_morse_sets"] is not None else "?"
        verdict = ("both outcomes are attractors" if g["outcomes_as_attractors"] else
                   "the graph alone does not separate the outcomes (not both are attractors)" + phase_hint(g))
        console.print(f"Morse graph: {g['morse_sets']} Morse sets ({nontrivial} non-trivial); attractors: {atts}; "
                      f"{verdict}" + (f"; {g['data_terminal_sets']} data-held terminal set(s) used"
                                      if g["data_terminal_sets"] else "")
                      + (f"; {g['trivial_attractors']} trivial leaf/leaves (paths leave the model) end no path"
                         if g.get("trivial_attractors") else ""))
    if res.get("intervals"):
        console.print(interval_table(res, "F1 with 95 % bootstrap intervals; graph − it: the paired difference "
                                          "(at / over / under)"))
    if res.get("confidence"):
        console.print(confidence_line(res["confidence"]) + " (cross-fitted on this split)", highlight=False)
    if res.get("failures_ended_in_first_stack") is not None:
        console.print(f"failures ended by the first stack's last frame: {res['failures_ended_in_first_stack']:.3f}",
                      highlight=False)
    if res["methods"]["morse_graph"]["precision"] is None:
        err_console.print("note: the Morse graph predicted no success, so its precision is undefined (-)")

"""`vmorals predict SOURCE`: the model's answer for new image sequences (reads the project, writes --out)."""

from __future__ import annotations

import typer

from ..predict import PredictConfig
from .common import callbacks_of, console, err_console, project_of
from .collect import PROGRESS
from .options import config_command
from .score import confidence_line, interval_table


@config_command(PredictConfig, extra=(PROGRESS,), lock=False)
def predict(ctx: typer.Context, cfg: PredictConfig, progress: bool) -> None:
    """Answer for new image sequences (another project's data, frame folders, videos) with a trained model: success,
    failure or undetermined, the basin, a calibrated probability and the conformal set; scored when labelled."""
    from ..predict import run

    report(run(project_of(ctx), cfg, callbacks_of(ctx, progress=progress)))


def report(summary: dict) -> None:
    """Print the counts, the score beside the baselines (with labels) and the files written."""
    pred = summary["predictor"]
    cal = pred["calibration"]
    oc, bs = summary["outcomes"], summary["basins"]
    console.print(f"model '{pred['model']}' of {pred['project']}: {summary['sequences']} sequences "
                  f"({summary['source_kind']}); success {oc['success']}, failure {oc['failure']}, undetermined "
                  f"{oc['undetermined']}; basins: unique {bs['unique']}, ambiguous {bs['ambiguous']}, outside "
                  f"{bs['outside']}", highlight=False)
    masked = ", ".join(f"{k} {v}" for k, v in summary.get("masked_by", {}).items())
    console.print(f"masks: {masked} (the model was trained on {pred.get('trained_on_masks')} masks)", highlight=False)
    if cal is None:
        err_console.print("note: the model's project has no validation split of both outcomes: no calibrated "
                          "probability or conformal set (the outcome is the graph's call)")
    else:
        mode = (f"precision mode P = {cal['precision_thresholds']['precision']}" if cal["precision_thresholds"]
                else f"{1 - cal['alpha']:.0%} conformal sets")
        where = cal.get("calibrated_on", "validation split")
        console.print(f"outcome: {mode}, calibrated on {cal['calibration_starts']} starts "
                      + ("of the model's validation split" if where == "validation split" else f"of {where}"),
                      highlight=False)
    sc = summary.get("score")
    if sc:
        console.print(interval_table(sc, f"Score of the answers ({sc['trajectories']} labelled, "
                                         f"{sc['successes']} successes)"))
        conf = sc.get("confidence")
        if conf:
            console.print(confidence_line({**conf, "alpha": cal["alpha"]}), highlight=False)
        if sc.get("failures_ended_in_first_stack") is not None:
            console.print("failures ended by the first stack's last frame: "
                          f"{sc['failures_ended_in_first_stack']:.3f}", highlight=False)
    on = summary.get("online")
    if on and "accuracy" in on:
        acc = on["accuracy"]
        console.print(f"online: accuracy {acc[0]:.3f} at frame {on['first_frame']}, lowest {min(acc):.3f}, last "
                      f"{acc[-1]:.3f}; failures called {on['failures_called']} of {on['failures']}, median lead "
                      f"{'-' if on['median_lead_frames'] is None else on['median_lead_frames']} frames",
                      highlight=False)
    for f in summary["files"]:
        console.print(f"wrote {f}", highlight=False)

"""`vmorals report`: one self-contained HTML page per model (models/<model>/report.html).

What a researcher opens first, on one page: the score table with the baselines and what the Morse graph itself
says (Morse sets, attractors and their outcomes, coverage, basin-only F1), the Morse graph and the ROA picture,
the loss curve, the reconstruction preview and the mask preview, and the settings and state of every stage. The
images are embedded (data: URIs), so the file can be mailed or archived alone. It reads what the stages wrote and
writes nothing else; a part whose stage has not run is named, with the command that makes it.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

from .artifacts import load_score
from .fileio import atomic_write_text, open_regular, remove_temp_files
from .project import DEFAULT_MODEL, Project
from .success import phase_hint

__all__ = ["write_report", "render_report"]

#: (file name in project.FILES, caption, the command that makes it)
IMAGES = (
    ("morse_graph_png", "Morse graph (trivial Morse sets hidden; H = homology of each set's index pair)", "vmorals roa"),
    ("roa_plot", "Regions of attraction", "vmorals roa"),
    ("loss_curve", "Training losses per epoch", "vmorals train"),
    ("recon_preview", "Validation stacks: input, reconstruction, next stack, decoded prediction", "vmorals train"),
    ("mask_preview", "Frames and their masks", "vmorals mask"),
)

STYLE = """
body { font-family: Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
td:first-child, th:first-child { text-align: left; }
figure { margin: 1em 0; } img { max-width: 100%; border: 1px solid #eee; }
.missing { color: #a33; } .note { color: #555; font-size: 0.9em; }
"""

#: Counts the images the browser decoded (the report test reads it back from the rendered page).
CHECK_SCRIPT = """<script>
window.addEventListener('load', function () {
  var im = Array.prototype.slice.call(document.images);
  var ok = im.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute('data-images-ok', ok + '/' + im.length);
});
</script>"""


def _e(v: Any) -> str:
    return html.escape(str(v))


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return _e(v)


def _image(path: Path) -> str:
    with open_regular(path, "figure") as fh:  # a FIFO there is one line, not a report waiting forever
        data = base64.b64encode(fh.read()).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{_e(path.name)}">'


def _score_section(result: dict[str, Any] | None, split: str) -> list[str]:
    if result is None:
        return [f'<p class="missing">No score on the {_e(split)} split yet: run <code>vmorals score --split '
                f'{_e(split)}</code>.</p>']
    out = [f"<p>{result['trajectories']} trajectories of the {_e(split)} split, {result['successes']} successes; "
           f"coverage {result['coverage']:.3f} (initial latents in a unique basin).</p>",
           "<table><tr><th>method</th><th>precision</th><th>recall</th><th>F1</th><th>accuracy</th>"
           "<th>TP</th><th>FP</th><th>FN</th><th>TN</th></tr>"]
    for name, m in result["methods"].items():
        c = m["confusion"]
        out.append(f"<tr><td>{_e(name)}</td><td>{_fmt(m['precision'])}</td><td>{_fmt(m['recall'])}</td>"
                   f"<td>{_fmt(m['f1'])}</td><td>{_fmt(m['accuracy'])}</td><td>{c['tp']}</td><td>{c['fp']}</td>"
                   f"<td>{c['fn']}</td><td>{c['tn']}</td></tr>")
    out.append("</table>")
    rule = result.get("rule", {})
    out.append(f'<p class="note">Rule: terminal sets {_e(rule.get("terminals", "attractors"))}, ambiguous cells '
               f'{_e(rule.get("ambiguous"))}, outside cells {_e(rule.get("outside"))}. basin_only counts ambiguous '
               "and outside starts as wrong; paper_rules is the same graph with attractors and the strict rule; "
               "authors_lenient_count is the V-MORALS authors' count, not a prediction: a start is right when its "
               "cell can reach an attractor of its true label, starts outside the grid dropped (an upper bound, for "
               "comparing with the paper's numbers).</p>")
    g = result.get("graph")
    if g:
        atts = "; ".join(f"M{a['id']}: {a['outcome']}, {a['size']} cells"
                         + (", trivial index" if a.get("trivial") else "")
                         + (", paths leave the model" if a.get("closed") is False else "") for a in g["attractors"])
        verdict = ("Both outcomes are attractors of the Morse graph itself." if g["outcomes_as_attractors"] else
                   "The Morse graph alone does not separate the outcomes: not both are (non-trivial) attractors"
                   + phase_hint(g) + ".")
        out.append(f"<p><b>{_e(verdict)}</b> {g['morse_sets']} Morse sets, "
                   f"{_fmt(g['nontrivial_morse_sets'])} non-trivial. Attractors: {_e(atts) or 'none'}."
                   + (f" {g['data_terminal_sets']} data-held terminal set(s) used." if g["data_terminal_sets"] else "")
                   + (f" {g['trivial_attractors']} leaf/leaves with a trivial index (paths leave the model) end no "
                      "path and are not drawn." if g.get("trivial_attractors") else "")
                   + "</p>")
    return out


def _reliability_svg(rows: list[dict[str, Any]], size: int = 220) -> str:
    """The reliability diagram as inline SVG: per bin of the probability, the observed frequency of success (dot
    area ~ count) against the diagonal of perfect calibration."""
    pad, w = 30, size - 40
    xy = lambda p, f: (pad + p * w, 10 + (1 - f) * w)  # noqa: E731
    n = max(1, sum(r["count"] for r in rows))
    dots = "".join(f'<circle cx="{xy(r["mean_p"], r["frequency"])[0]:.1f}" cy="{xy(r["mean_p"], r["frequency"])[1]:.1f}" '
                   f'r="{2 + 10 * (r["count"] / n) ** 0.5:.1f}" fill="#1f77b4" fill-opacity="0.7"/>' for r in rows)
    x0, y0 = xy(0, 0)
    x1, y1 = xy(1, 1)
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" role="img" '
            'aria-label="reliability diagram">'
            f'<rect x="{x0}" y="{y1}" width="{w}" height="{w}" fill="none" stroke="#999"/>'
            f'<line x1="{x0}" y1="{y0}" x2="{x1}" y2="{y1}" stroke="#999" stroke-dasharray="4 3"/>{dots}'
            f'<text x="{pad + w / 2}" y="{size - 4}" font-size="10" text-anchor="middle">P(success)</text>'
            f'<text x="10" y="{10 + w / 2}" font-size="10" text-anchor="middle" transform="rotate(-90 10 '
            f'{10 + w / 2})">observed success</text></svg>')


def _confidence_section(result: dict[str, Any] | None) -> list[str]:
    """F1 intervals, paired differences and the confidence measures of a score (absent in older score files)."""
    if not result or not result.get("intervals"):
        return []
    iv = result["intervals"]
    out = ["<p><b>F1 with its 95 % bootstrap interval</b>, and the Morse graph's F1 minus each method's on the same "
           "starts (paired): <i>at</i> when that interval holds 0.</p>",
           "<table><tr><th>method</th><th>F1 interval</th><th>graph − method</th><th></th></tr>"]
    for name, ci in iv["f1"].items():
        d = iv["difference"].get(name)
        dtxt = "" if d is None or d["interval"] is None else f"{d['interval'][0]:+.3f} .. {d['interval'][1]:+.3f}"
        out.append(f"<tr><td>{_e(name)}</td><td>{'-' if ci is None else f'{ci[0]:.3f} - {ci[1]:.3f}'}</td>"
                   f"<td>{dtxt}</td><td>{_e('' if d is None else d['verdict'] or '')}</td></tr>")
    out.append("</table>")
    c = result.get("confidence")
    if c:
        out.append(f"<p><b>Confidence</b> (cross-fitted on this split): ECE {c['ece']:.3f}, Brier {c['brier']:.3f} "
                   f"(the logistic baseline's probability: ECE {c['logistic']['ece']:.3f}, Brier "
                   f"{c['logistic']['brier']:.3f}); the {1 - c['alpha']:.0%} conformal sets cover {c['coverage']:.3f} "
                   f"of the starts (success {_fmt(c['coverage_success'])}, failure {_fmt(c['coverage_failure'])}), "
                   f"one outcome in {c['set_single']:.3f} (docs/predict.md).</p>")
        out.append(f"<figure>{_reliability_svg(c['reliability'])}<figcaption>Reliability: observed frequency of "
                   "success per bin of the calibrated probability (dot area: starts in the bin)</figcaption></figure>")
    return out


def _stages_section(project: Project, model: str) -> list[str]:
    from . import stages

    out = ["<table><tr><th>stage</th><th>state</th><th>headline</th><th>settings</th></tr>"]
    manifest = project.load_manifest()["stages"]
    for st in stages.STAGES:
        key = st.manifest_key(model)
        rec = manifest.get(key)
        state = project.state_of(key, manifest)
        head = ", ".join(f"{k}={_fmt(v)}" for k, v in list((rec or {}).get("figures", {}).items())[:6])
        params = ", ".join(f"{k}={_fmt(v)}" for k, v in ((rec or {}).get("params") or {}).items())
        out.append(f"<tr><td>{_e(key)}</td><td>{_e(state)}</td><td>{head or _e('run `' + st.command + '`')}</td>"
                   f'<td class="note">{params}</td></tr>')
    out.append("</table>")
    return out


def render_report(project: Project, model: str = DEFAULT_MODEL) -> str:
    """The report page of ``model`` as HTML text."""
    project.require("train", model)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>vmorals report: {_e(model)}</title>"
             f"<style>{STYLE}</style></head><body>",
             f"<h1>vmorals: model '{_e(model)}'</h1><p class='note'>project {_e(project.root)}</p>"]
    for split in ("val", "train"):
        result = load_score(project, model, split)
        if split == "val" or result is not None:
            parts.append(f"<h2>Score on the {_e(split)} split</h2>")
            parts += _score_section(result, split)
            parts += _confidence_section(result)
    parts.append("<h2>Figures</h2>")
    for name, caption, command in IMAGES:
        path = project.path(name, model)
        if path.exists():
            parts.append(f"<figure>{_image(path)}<figcaption>{_e(caption)}</figcaption></figure>")
        else:
            parts.append(f'<p class="missing">{_e(caption)}: not made yet (run <code>{_e(command)}</code>).</p>')
    parts.append("<h2>Stages</h2>")
    parts += _stages_section(project, model)
    parts.append(CHECK_SCRIPT + "</body></html>")
    return "\n".join(parts) + "\n"


def write_report(project: Project, model: str = DEFAULT_MODEL) -> Path:
    """Write models/<model>/report.html (atomically) and return its path."""
    path = project.path("report", model)
    remove_temp_files(path.parent, (path.name,))  # a killed report's temporary
    return atomic_write_text(path, render_report(project, model))

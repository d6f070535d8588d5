"""The Morse graph as Graphviz DOT text, in the colours of the ROA plot (no file I/O here)."""

from __future__ import annotations

from typing import Any

__all__ = ["PALETTE", "AMBIGUOUS_COLOUR", "NONE_COLOUR", "MORSE_COLOUR", "attractor_colours", "morse_graph_dot"]

#: Attractor colours (matplotlib's tab10 without its grey), in attractor order; shared with the ROA plot.
PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf"]
AMBIGUOUS_COLOUR = "#c7c7c7"
NONE_COLOUR = "#7f7f7f"
MORSE_COLOUR = "#ffffff"  # fill of Morse sets that are not attractors


def attractor_colours(attractors: list[int]) -> dict[int, str]:
    """Morse set id -> colour for each attractor (cycling through PALETTE)."""
    return {int(a): PALETTE[i % len(PALETTE)] for i, a in enumerate(attractors)}


def morse_graph_dot(
    morse_graph: dict[str, Any],
    success: dict[int, bool] | None = None,
    name: str = "MorseGraph",
    terminals: list[int] | None = None,
) -> str:
    """DOT text: one node per Morse set (id, size in cells, attractor / success / failure), the reduced edges.

    ``terminals`` (default: the attractors) are the Morse sets coloured as in the ROA plot; a terminal set that is
    not an attractor (`roa --terminals data`) is marked "terminal"."""
    atts = [int(a) for a in morse_graph.get("attractors", [])]
    colours = attractor_colours(atts if terminals is None else [int(t) for t in terminals])
    lines = [f"digraph {name} {{", '  node [shape=ellipse, style=filled, fontname="Helvetica"];']
    for ms in morse_graph.get("morse_sets", []):
        i, size = int(ms["id"]), int(ms["size"])
        label = f"M{i}\\n{size} cell{'s' if size != 1 else ''}"
        attrs = {"fillcolor": MORSE_COLOUR}
        if i in colours:
            attrs["fillcolor"] = colours[i]
            attrs["shape"] = "doublecircle" if success is None else "box"
            kind = "attractor" if i in atts else "terminal"
            if success is None:
                label += f"\\n{kind}"
            else:
                label += f"\\n{kind}: " + ("success" if success.get(i, False) else "failure")
                attrs["peripheries"] = "2" if success.get(i, False) else "1"
        attrs["label"] = label
        body = ", ".join(f'{k}="{v}"' for k, v in attrs.items())
        lines.append(f"  {i} [{body}];")
    for a, b in morse_graph.get("edges", []):
        lines.append(f"  {int(a)} -> {int(b)};")
    lines.append("}")
    return "\n".join(lines) + "\n"

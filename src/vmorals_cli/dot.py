"""The Morse graph as Graphviz DOT text, in the colours of the ROA plot (no file I/O here)."""

from __future__ import annotations

from typing import Any

from .labelling import map_attractors, trivial_sets

__all__ = ["PALETTE", "SUCCESS_PALETTE", "FAILURE_PALETTE", "AMBIGUOUS_COLOUR", "NONE_COLOUR", "MORSE_COLOUR", "attractor_colours", "shown_morse_sets",
           "morse_graph_dot"]

#: Attractor colours (matplotlib's tab10 without its grey), in attractor order; shared with the ROA plot.
PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf"]
AMBIGUOUS_COLOUR = "#c7c7c7"
NONE_COLOUR = "#7f7f7f"
MORSE_COLOUR = "#ffffff"  # fill of Morse sets that are not attractors


#: With outcomes known, success attractors take blues and failure attractors oranges/browns (in attractor order),
#: so that one outcome has one colour family in every run's pictures (the starts are drawn green / red on them).
SUCCESS_PALETTE = ["#1f77b4", "#17becf", "#9467bd"]
FAILURE_PALETTE = ["#ff7f0e", "#8c564b", "#e377c2", "#bcbd22"]


def attractor_colours(attractors: list[int], success: dict[int, bool] | None = None) -> dict[int, str]:
    """Morse set id -> colour for each attractor: by outcome when ``success`` is given (SUCCESS_PALETTE /
    FAILURE_PALETTE), else cycling through PALETTE."""
    if success is None:
        return {int(a): PALETTE[i % len(PALETTE)] for i, a in enumerate(attractors)}
    out, counts = {}, {True: 0, False: 0}
    for a in attractors:
        won = bool(success.get(int(a), False))
        palette = SUCCESS_PALETTE if won else FAILURE_PALETTE
        out[int(a)] = palette[counts[won] % len(palette)]
        counts[won] += 1
    return out


def shown_morse_sets(morse_graph: dict[str, Any], terminals: list[int] | None = None,
                     full: bool = False) -> tuple[list[int], list[tuple[int, int]]]:
    """(the Morse sets to draw, the edges between them): all of them with ``full``, else the non-trivial ones and
    the data-held terminal sets (a trivial Morse set, vmorals_cli.morse.conley, isolates nothing), with i -> j
    wherever j was reachable from i through the hidden ones. A Morse graph without the index (older files) is drawn
    whole."""
    from .morse.morse import collapsed_edges

    sets = morse_graph.get("morse_sets", [])
    edges = [(int(a), int(b)) for a, b in morse_graph.get("edges", [])]
    # a terminal set stays drawn (a data-held one: the chosen rule ends paths there); a trivial attractor is a leaf
    # whose paths all leave the model, not an attractor of the map (it ends no path, labelling.map_attractors):
    # hidden like the other trivial sets
    keep_always = {int(t) for t in terminals or []}
    keep = [int(m["id"]) for m in sets if full or not m.get("trivial", False) or int(m["id"]) in keep_always]
    if len(keep) == len(sets):
        return keep, edges
    return keep, collapsed_edges(edges, set(keep))


def morse_graph_dot(
    morse_graph: dict[str, Any],
    success: dict[int, bool] | None = None,
    name: str = "MorseGraph",
    terminals: list[int] | None = None,
    full: bool = False,
    passing: set[int] | frozenset[int] = frozenset(),
) -> str:
    """DOT text: one node per Morse set (id, size in cells, attractor / success / failure), the reduced edges.

    ``terminals`` (default: the attractors that end paths, labelling.map_attractors) are the Morse sets coloured as in the ROA plot; a terminal set that is
    not an attractor (`roa --terminals data`) is marked "terminal". Trivial Morse sets are hidden unless ``full``
    (:func:`shown_morse_sets`); the graph's label says how many. ``passing``: the terminal sets that no final latent
    reaches, labelled by the trajectories passing through them (labelling.py), marked "(passing)"."""
    atts = [int(a) for a in morse_graph.get("attractors", [])]
    ends = map_attractors(atts, trivial_sets(morse_graph))[0] if terminals is None else [int(t) for t in terminals]
    colours = attractor_colours(ends, success)
    keep, edges = shown_morse_sets(morse_graph, terminals, full)
    hidden = len(morse_graph.get("morse_sets", [])) - len(keep)
    lines = [f"digraph {name} {{", '  node [shape=ellipse, style=filled, fontname="Helvetica"];']
    if hidden:
        lines.append(f'  label="{hidden} trivial Morse set{"s" if hidden != 1 else ""} hidden (export-dot --full '
                     'shows all)"; labelloc=b; fontname="Helvetica"; fontsize=10;')
    shown = set(keep)
    for ms in morse_graph.get("morse_sets", []):
        i, size = int(ms["id"]), int(ms["size"])
        if i not in shown:
            continue
        label = f"M{i}\\n{size} cell{'s' if size != 1 else ''}"
        if ms.get("betti") is not None:  # the index pair's homology, H_0 .. H_d (morse.conley)
            label += "\\nH: " + " ".join(str(int(x)) for x in ms["betti"])
        attrs = {"fillcolor": MORSE_COLOUR}
        if i in colours:
            attrs["fillcolor"] = colours[i]
            attrs["shape"] = "doublecircle" if success is None else "box"
            kind = "attractor" if i in atts else "terminal"
            if success is None:
                label += f"\\n{kind}"
            else:
                label += f"\\n{kind}: " + ("success" if success.get(i, False) else "failure")
                if i in passing:  # no trajectory ends here: the label is the passing trajectories' (labelling.py)
                    label += "\\n(passing)"
                attrs["peripheries"] = "2" if success.get(i, False) else "1"
        elif i in atts and ms.get("trivial", False):  # shown by --full only: a leaf that ends no path
            label += "\\nleaf, trivial index"
        attrs["label"] = label
        body = ", ".join(f'{k}="{v}"' for k, v in attrs.items())
        lines.append(f"  {i} [{body}];")
    for a, b in edges:
        lines.append(f"  {int(a)} -> {int(b)};")
    lines.append("}")
    return "\n".join(lines) + "\n"

"""The graph, roa, score and export-dot stages on a tiny fixture project (no images: latents written directly)."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from vmorals_cli import artifacts
from vmorals_cli.callbacks import Callbacks
from vmorals_cli.errors import UsageError
from vmorals_cli.fileio import atomic_save_npz, atomic_write_json
from vmorals_cli.project import Project

torch = pytest.importorskip("torch")


class Bistable(torch.nn.Module):
    """x -> x + 0.3 x (1 - x^2), y -> 0.5 y: attractors at (+-1, 0)."""

    def forward(self, z):
        x, y = z[:, :1], z[:, 1:]
        return torch.cat([x + 0.3 * x * (1 - x**2), 0.5 * y], dim=1)


def _step(z):
    return Bistable()(torch.as_tensor(z, dtype=torch.float32)).numpy()


def make_project(root, n=24, val_labels=None, seed=0):
    """split.json, models/vmorals/latents.npz and a train:vmorals record, as the train stage writes them."""
    proj = Project(root).ensure()
    rng = np.random.default_rng(seed)
    z_all, traj, ks, z0, zT, lab = [], [], [], [], [], []
    for i in range(n):
        z = np.array([[rng.uniform(-0.9, 0.9), rng.uniform(-0.5, 0.5)]], dtype=np.float32)
        z = z if abs(z[0, 0]) > 0.05 else z + np.float32(0.1)
        seq = [z]
        for _ in range(12):
            seq.append(_step(seq[-1]))
        seq = np.concatenate(seq)
        z_all.append(seq)
        traj.append(np.full(len(seq), i))
        ks.append(np.arange(len(seq)))
        z0.append(seq[0])
        zT.append(seq[-1])
        lab.append(int(seq[-1, 0] > 0))
    ids = list(range(n))
    val = ids[::4]
    train = [i for i in ids if i not in val]
    labels = np.array(lab)
    if val_labels is not None:
        labels[val] = val_labels
    split = {"seed": seed, "val_fraction": 0.25, "train": train, "val": val,
             "labels": {str(i): int(labels[i]) for i in ids}}
    atomic_write_json(proj.split_path, split)
    lat = proj.model_dir("vmorals") / "latents.npz"
    atomic_save_npz(lat, z=np.concatenate(z_all), traj=np.concatenate(traj).astype(np.int64),
                    k=np.concatenate(ks).astype(np.int64), z0=np.stack(z0), zT=np.stack(zT),
                    traj_index=np.arange(n, dtype=np.int64), traj_label=labels.astype(np.int64))
    proj.start("train", "vmorals", params={"latent_dim": 2}).finish(outputs=[lat, proj.split_path])
    return proj


@pytest.fixture
def patched(monkeypatch):
    import vmorals_cli.graph as graph_mod

    monkeypatch.setattr(graph_mod, "_load_dynamics", lambda project, model, device: Bistable())


def test_stages_end_to_end_and_dot_is_valid(cli, patched):
    make_project(cli.project)
    r = cli("graph", "--subdiv", "4", "--steps", "3", "--delta", "0.01")
    assert r.exit_code == 0, r.output
    assert "Morse sets" in r.output and "attractors" in r.output
    mg = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())
    assert len(mg["attractors"]) == 2 and mg["delta"] == 0.01
    r = cli("roa")
    assert r.exit_code == 0, r.output
    roa_dir = cli.project / "models/vmorals/roa"
    info = json.loads((roa_dir / "roa.json").read_text())
    assert len(info["success_attractors"]) == 1
    assert (roa_dir / "roa.png").stat().st_size > 1000
    r = cli("score", "--split", "val")
    assert r.exit_code == 0, r.output
    for name in ("morse_graph", "majority", "logistic", "knn_5"):
        assert name in r.output
    score = json.loads((cli.project / "models/vmorals/score/score_val.json").read_text())
    # The fixture's map is the true dynamics: only starts in ambiguous cells near x = 0 can be missed.
    assert score["methods"]["morse_graph"]["f1"] >= 0.8 and score["rule"]["ambiguous"] == "strict"
    assert score["coverage"] > 0.5
    # what the graph itself says: both outcomes are attractors (the true bistable map), and the stricter figures
    g = score["graph"]
    assert g["outcomes_as_attractors"] and g["success_attractors"] == g["failure_attractors"] == 1
    assert g["data_terminal_sets"] == 0 and g["morse_sets"] == 3 and g["nontrivial_morse_sets"] == 3
    basin = score["methods"]["morse_graph_basin_only"]["confusion"]
    assert basin["tp"] + basin["tn"] <= score["cases"]["basin"]  # only unique-basin starts can be right
    full = score["methods"]["morse_graph"]["confusion"]
    assert basin["tp"] + basin["tn"] <= full["tp"] + full["tn"]
    # the fixture's rules are the paper's (attractors, strict): the same prediction
    assert score["methods"]["morse_graph_paper_rules"] == score["methods"]["morse_graph"]
    rec = Project(cli.project).record("score:vmorals")
    assert rec["figures"]["f1_basin_only"] == score["methods"]["morse_graph_basin_only"]["f1"]
    assert rec["figures"]["outcomes_as_attractors"] is True
    assert "both outcomes are attractors" in r.output
    r = cli("export-dot")
    assert r.exit_code == 0
    assert r.stdout.startswith("digraph") and "success" in r.stdout and "failure" in r.stdout
    if shutil.which("dot"):
        proc = subprocess.run(["dot", "-Tsvg"], input=r.stdout.encode(), capture_output=True, timeout=60)
        assert proc.returncode == 0 and b"<svg" in proc.stdout
    rec = Project(cli.project).record("score:vmorals")
    assert rec["upstream"]["roa:vmorals"] == Project(cli.project).record("roa:vmorals")["run_id"]
    # a later split replaces the headline figures but keeps the val split's under "splits"
    assert cli("score", "--split", "train").exit_code == 0
    rec = Project(cli.project).record("score:vmorals")
    assert rec["params"]["split"] == "train" and set(rec["splits"]) == {"val", "train"}
    assert rec["splits"]["val"]["f1"] == score["methods"]["morse_graph"]["f1"]
    assert cli("score", "--split", "val", "--outside", "failure").exit_code == 0  # another rule: the others go
    assert set(Project(cli.project).record("score:vmorals")["splits"]) == {"val"}


def test_cmgdb_engine_matches(tmp_path, patched):
    pytest.importorskip("CMGDB")
    from vmorals_cli.graph import GraphConfig, run

    a = make_project(tmp_path / "a")
    b = make_project(tmp_path / "b")
    ra = run(a, GraphConfig(subdiv=4, steps=3, delta=0.01))
    rb = run(b, GraphConfig(subdiv=4, steps=3, delta=0.01, engine="cmgdb"))
    assert ra["figures"]["morse_sets"] == rb["figures"]["morse_sets"]
    ja = json.loads((a.stage_dir("graph") / "morse_graph.json").read_text())
    jb = json.loads((b.stage_dir("graph") / "morse_graph.json").read_text())
    assert ja["morse_sets"] == jb["morse_sets"] and ja["attractors"] == jb["attractors"]


def test_stage_before_its_inputs(cli):
    r = cli("graph")
    assert r.exit_code != 0 and "vmorals train" in r.output
    make_project(cli.project)
    r = cli("roa")
    assert r.exit_code != 0 and "vmorals graph" in r.output and "Traceback" not in r.output
    r = cli("score")
    assert r.exit_code != 0 and "vmorals roa" in r.output
    r = cli("export-dot")
    assert r.exit_code != 0 and "vmorals graph" in r.output


def test_bad_options_and_too_big_grid(cli, patched):
    make_project(cli.project)
    r = cli("graph", "--steps", "0")
    assert r.exit_code == 2 and "--steps" in r.output
    r = cli("graph", "--subdiv", "8", "--max-memory-gb", "0.001")
    assert r.exit_code != 0 and "GB" in r.output and "--subdiv" in r.output
    assert Project(cli.project).record("graph:vmorals") is None


def test_no_attractor_and_one_class_split(cli, monkeypatch):
    import vmorals_cli.graph as graph_mod

    monkeypatch.setattr(graph_mod, "_load_dynamics", lambda p, m, d: (lambda z: z + 5.0))
    make_project(cli.project)
    assert cli("graph", "--subdiv", "3", "--steps", "1", "--delta", "0.01").exit_code == 0
    r = cli("roa")
    assert r.exit_code != 0 and "no attractor" in r.output
    monkeypatch.setattr(graph_mod, "_load_dynamics", lambda p, m, d: Bistable())
    make_project(cli.project, val_labels=0)
    assert cli("graph", "--subdiv", "4", "--steps", "3", "--delta", "0.01").exit_code == 0
    assert cli("roa", "--no-plot").exit_code == 0
    r = cli("score", "--split", "val")
    assert r.exit_code != 0 and "undefined" in r.output and "0.0" not in r.output
    assert not (cli.project / "models/vmorals/score/score_val.json").exists()


def test_render_dot_writes_a_png_through_graphviz_and_says_when_dot_is_missing(tmp_path, monkeypatch):
    from vmorals_cli.errors import DataError
    from vmorals_cli.roa import render_dot

    out = tmp_path / "mg.png"
    if shutil.which("dot"):
        assert render_dot("digraph { 0 -> 1; }", out)
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        with pytest.raises(DataError, match="graphviz `dot` failed"):
            render_dot("digraph { 0 -> }", tmp_path / "bad.png")
        assert not (tmp_path / "bad.png").exists()
    monkeypatch.setenv("PATH", str(tmp_path))  # no `dot` on PATH: nothing written, no error
    assert render_dot("digraph { 0 -> 1; }", tmp_path / "none.png") is False
    assert not (tmp_path / "none.png").exists()


def test_start_radius_is_the_leave_one_trajectory_out_distance():
    from vmorals_cli.graph import radius_cells, start_radius
    from vmorals_cli.morse.grid import unit_grid, valid_cells

    # three trajectories on a line; their starts are 0.2 / 0.1 / 0.3 from the nearest latent of another one
    z = np.array([[0.0, 0], [0.05, 0], [0.1, 0],      # traj 0: starts at 0.0
                  [0.2, 0], [0.25, 0],                # traj 1: starts at 0.2, 0.1 from traj 0's last latent
                  [0.55, 0], [0.6, 0]])               # traj 2: starts at 0.55, 0.3 from traj 1's last
    lat = {"z": z, "traj": np.array([0, 0, 0, 1, 1, 2, 2]), "z0": z[[0, 3, 5]], "traj_index": np.arange(3)}
    # traj 0's start is 0.2 from traj 1's start (its own latents at 0.05 and 0.1 do not count)
    assert start_radius(lat, np.arange(3), quantile=1.0) == pytest.approx(0.3)
    assert start_radius(lat, np.arange(3), quantile=0.0) == pytest.approx(0.1)
    assert start_radius(lat, np.array([0, 1]), quantile=1.0) == pytest.approx(0.2)  # traj 2 is not training
    grid = unit_grid(2, 4)  # cells 0.125 wide
    assert radius_cells(grid, 0.0) == 1 and radius_cells(grid, 0.125) == 1 and radius_cells(grid, 0.13) == 2
    one, two = valid_cells(grid, np.array([[0.01, 0.01]])), valid_cells(grid, np.array([[0.01, 0.01]]), radius=2)
    assert one.size == 9 and two.size == 25 and set(one) <= set(two)


def test_valid_radius_widens_the_valid_cells_and_is_recorded(tmp_path):
    from vmorals_cli import graph

    proj = make_project(tmp_path / "p")
    narrow = graph.run(proj, graph.GraphConfig(subdiv=5, steps=2, delta=0.0, valid_radius="0"), dynamics=Bistable())
    wide = graph.run(proj, graph.GraphConfig(subdiv=5, steps=2, delta=0.0, valid_radius="0.2"), dynamics=Bistable())
    assert narrow["figures"]["valid_radius_cells"] == 1 and wide["figures"]["valid_radius_cells"] == 4
    assert wide["figures"]["valid_cells"] > narrow["figures"]["valid_cells"]
    auto = graph.run(proj, graph.GraphConfig(subdiv=5, steps=2, delta=0.0, valid_radius="auto"), dynamics=Bistable())
    assert auto["figures"]["valid_radius"] > 0
    with pytest.raises(Exception, match="--valid-radius"):
        graph.GraphConfig(valid_radius="wide").check()
    # auto is the --valid-quantile quantile of the training starts' distances (0.99 by default), as the record says
    lat, split = artifacts.load_latents(proj, "vmorals", "test")
    train_ids = np.asarray(split["train"], dtype=np.int64)
    assert auto["params"]["valid_quantile"] == 0.99
    assert auto["figures"]["valid_radius"] == pytest.approx(graph.start_radius(lat, train_ids, 0.99), abs=1e-6)
    low = graph.run(proj, graph.GraphConfig(subdiv=5, steps=2, delta=0.0, valid_quantile=0.5), dynamics=Bistable())
    assert low["figures"]["valid_radius"] == pytest.approx(graph.start_radius(lat, train_ids, 0.5), abs=1e-6)
    assert low["figures"]["valid_radius"] <= auto["figures"]["valid_radius"]
    mg = json.loads((proj.model_dir("vmorals") / "graph" / "morse_graph.json").read_text())
    assert "the 0.5 quantile of the training starts' distances" in mg["valid_rule"]
    for bad in (0.0, 1.5):
        with pytest.raises(UsageError, match=f"--valid-quantile must be in \\(0, 1\\] \\(got {bad}\\)"):
            graph.GraphConfig(valid_quantile=bad).check()


def test_select_candidates_share_ld_evaluations_and_get_the_same_images():
    from vmorals_cli.graph import VertexImages, latent_map, vertex_images
    from vmorals_cli.morse.grid import unit_grid, valid_cells

    grid = unit_grid(2, 4)
    cells = valid_cells(grid, np.array([[0.3, 0.1], [-0.5, 0.2]]))
    shared = VertexImages(Bistable())
    for r in (1, 2, 3, 6, 12):  # 12 applications in all: each R continues from the last
        verts, corners, images, _ = shared.get(grid, cells, r)
        ref_verts, ref_corners, ref = vertex_images(grid, cells, latent_map(Bistable(), r))
        assert np.array_equal(verts, ref_verts) and np.array_equal(corners, ref_corners)
        assert np.array_equal(images, ref)
    assert shared.applications == 12
    shared.get(grid, cells, 6)  # cached: nothing more is evaluated
    assert shared.applications == 12


def test_select_records_the_shared_evaluations(tmp_path):
    from vmorals_cli import graph

    proj = make_project(tmp_path / "p")
    rec = graph.run(proj, graph.GraphConfig(subdiv=4, steps=4, select=True, select_subdiv="4,3",
                                            select_steps="1,2,4"), dynamics=Bistable())
    mg = json.loads((proj.model_dir("vmorals") / "graph" / "morse_graph.json").read_text())
    # per grid: LD^4 for the configured candidate first (4), then steps 1, 2 (cached 4): 4 + 1 + 1 on grid 4,
    # 1 + 1 + 2 on grid 3; without sharing it would be (4 + 1 + 2 + 4) x 2 deltas per grid
    assert mg["selection"]["ld_applications_per_vertex"] == 10
    assert rec["figures"]["selected_subdiv"] in (3, 4)


def test_a_preset_graph_table_per_latent_dimension():
    from vmorals_cli.pipeline import resolve_preset

    d3, _, _ = resolve_preset("pendulum")
    d2, _, _ = resolve_preset("pendulum", latent_dim=2)
    assert d3["graph"]["subdiv"] == 7 and d3["graph"]["select_subdiv"] == "7,6"
    assert d2["graph"]["subdiv"] == 9 and d2["graph"]["select_subdiv"] == "9,8"
    by_set, _, _ = resolve_preset("pendulum", overrides=["train.latent_dim=2"])
    assert by_set["graph"]["subdiv"] == 9
    by_hand, _, _ = resolve_preset("pendulum", latent_dim=2, overrides=["graph.subdiv=5"])
    assert by_hand["graph"]["subdiv"] == 5 and by_hand["graph"]["select_subdiv"] == "9,8"
    # any stage's [<stage>_d<d>] table: the pendulum preset's longer refit at d = 2, a --set still wins
    assert d3["train"]["dyn_refit"] == 10 and d2["train"]["dyn_refit"] == 40
    assert resolve_preset("pendulum", latent_dim=2, overrides=["train.dyn_refit=3"])[0]["train"]["dyn_refit"] == 3


def test_the_roa_plot_draws_trivial_morse_sets_as_their_basin():
    from vmorals_cli.labelling import drawn_morse_sets

    mg = {"morse_sets": [{"trivial": False}, {"trivial": True}, {"trivial": True}]}
    moc = np.array([0, 1, 1, -1, 2])
    # set 1 is trivial and not terminal: its cells are not drawn as a Morse set; set 2 is a terminal set
    assert drawn_morse_sets(mg, moc, terminals=[0, 2]).tolist() == [0, -1, -1, -1, 2]


class Leaky(torch.nn.Module):
    """Bistable, except below y = -0.3: a slow drift down (one-cell Morse sets), then out of the valid cells. The
    last slow cells are leaves of the Morse graph whose paths leave the model: trivial attractors."""

    def forward(self, z):
        x, y = z[:, :1], z[:, 1:]
        y2 = torch.where(y < -0.3, torch.where(y < -0.45, y - 1.0, y - 0.02), 0.5 * y)
        return torch.cat([x + 0.3 * x * (1 - x**2), y2], dim=1)


def test_a_trivial_attractor_ends_no_path_takes_no_basin_and_is_drawn_nowhere(cli, monkeypatch):
    import vmorals_cli.graph as graph_mod
    from vmorals_cli.dot import morse_graph_dot

    monkeypatch.setattr(graph_mod, "_load_dynamics", lambda project, model, device: Leaky())
    make_project(cli.project)
    assert cli("graph", "--subdiv", "4", "--steps", "1", "--delta", "0").exit_code == 0
    mg = json.loads((cli.project / "models/vmorals/graph/morse_graph.json").read_text())
    sets = mg["morse_sets"]
    trivial = [a for a in mg["attractors"] if sets[a]["trivial"]]
    kept = [a for a in mg["attractors"] if not sets[a]["trivial"]]
    assert len(trivial) == 2 and len(kept) == 2 and all(sets[a]["exit_cells"] > 0 for a in trivial)
    r = cli("roa")
    assert r.exit_code == 0, r.output
    info = json.loads((cli.project / "models/vmorals/roa/roa.json").read_text())
    assert info["terminals"] == kept and info["trivial_attractors"] == trivial and not info["all_attractors_trivial"]
    assert set(info["final_latent_counts"]) == {str(a) for a in kept}
    roa_arrs = np.load(cli.project / "models/vmorals/roa/roa.npz")
    arrs = np.load(cli.project / "models/vmorals/graph/graph.npz")
    basin = roa_arrs["basin"]
    assert not np.isin(basin, trivial).any()
    # the band below y = -0.3 leads only to the trivial leaves: no attractor (it was their basin before)
    for a in trivial:
        assert (basin[arrs["morse_of_cell"] == a] == -2).all()
    assert info["cells"]["none"] > 0
    r = cli("score", "--split", "val")
    assert r.exit_code == 0 and "2 trivial leaf/leaves (paths leave the model) end no path" in " ".join(r.output.split())
    g = json.loads((cli.project / "models/vmorals/score/score_val.json").read_text())["graph"]
    assert g["trivial_attractors"] == 2 and g["outcomes_as_attractors"]
    assert sorted(a["id"] for a in g["attractors"]) == kept  # outcomes only for the attractors that end paths
    dot = cli("export-dot").stdout
    assert all(f"  {a} [" not in dot for a in trivial) and all(f"  {a} [" in dot for a in kept)
    full = cli("export-dot", "--full").stdout
    assert all(f"  {a} [" in full for a in trivial) and full.count("leaf, trivial index") == 2
    assert morse_graph_dot(mg, full=True).count("leaf, trivial index") == 2


def test_map_attractors_keeps_every_attractor_only_when_all_are_trivial(cli, monkeypatch):
    from vmorals_cli.labelling import map_attractors

    assert map_attractors([0, 3, 5], {0, 1}) == ([3, 5], [0])
    assert map_attractors([0, 3], set()) == ([0, 3], [])
    assert map_attractors([0, 3], {0, 3, 4}) == ([0, 3], [])  # all trivial: all kept, and roa says so
    import vmorals_cli.graph as graph_mod

    monkeypatch.setattr(graph_mod, "_load_dynamics", lambda project, model, device: Bistable())
    make_project(cli.project)
    assert cli("graph", "--subdiv", "4", "--steps", "3", "--delta", "0.01").exit_code == 0
    path = cli.project / "models/vmorals/graph/morse_graph.json"
    mg = json.loads(path.read_text())
    for m in mg["morse_sets"]:
        m["trivial"] = m["attractor"]
    atomic_write_json(path, mg)
    from tiny_project import rehash

    rehash(cli.project)
    r = cli("roa")
    assert r.exit_code == 0, r.output
    assert "every attractor of the Morse graph has a trivial Conley index" in " ".join(r.output.split())
    info = json.loads((cli.project / "models/vmorals/roa/roa.json").read_text())
    assert info["all_attractors_trivial"] and info["terminals"] == mg["attractors"]


class Spread(torch.nn.Module):
    """Every point to a far corner and back: each cell's image box spans the whole grid (n^d targets per cell)."""

    def forward(self, z):
        return torch.where(torch.arange(z.shape[0])[:, None] % 2 == 0, torch.ones_like(z), -torch.ones_like(z))


def test_a_cell_graph_with_more_edges_than_the_memory_allows_is_refused_in_one_line(tmp_path):
    from vmorals_cli import graph
    from vmorals_cli.errors import ResourceError
    from vmorals_cli.morse import cellgraph as cg
    from vmorals_cli.morse.grid import cell_vertices, unit_grid

    grid = unit_grid(2, 4)
    cells = np.arange(grid.num_cells)
    verts, corners = cell_vertices(grid, cells)
    images = Spread()(torch.as_tensor(grid.vertex_coords(verts), dtype=torch.float32)).numpy()
    full = cg.build_cell_graph(grid, cells, corners, images, 0.0)
    assert full.num_edges == grid.num_cells ** 2  # every cell reaches every cell
    with pytest.raises(cg.TooManyEdges) as exc:
        cg.build_cell_graph(grid, cells, corners, images, 0.0, max_pairs=full.num_edges - 1)
    assert exc.value.pairs == full.num_edges
    cg.build_cell_graph(grid, cells, corners, images, 0.0, max_pairs=full.num_edges)  # at the limit: built
    # the stage: the grid's estimate passes, the edges do not; nothing is recorded
    proj = make_project(tmp_path / "p")
    cfg = graph.GraphConfig(subdiv=5, steps=1, delta=0.0, valid_radius="0.3", max_memory_gb=0.002)
    with pytest.raises(ResourceError, match=r"edges \(about .* GB\), more than the 0.00 GB allowed: use fewer --steps"):
        graph.run(proj, cfg, dynamics=Spread())
    assert proj.record("graph:vmorals") is None


class Tent(torch.nn.Module):
    """A tent map z -> 1 - 1.9 |z| on each axis (a slope of 2 would send the grid's dyadic vertices to -1): LD^R's
    boxes are about 1.9^R cells wide, so a long R has many more edges per cell."""

    def forward(self, z):
        return 1.0 - 1.9 * z.abs()


def test_select_skips_a_candidate_whose_edges_do_not_fit_and_says_so(tmp_path):
    from vmorals_cli import graph

    proj = make_project(tmp_path / "p")
    notes = []

    class Notes(Callbacks):
        def note(self, text):
            notes.append(text)

    cfg = graph.GraphConfig(subdiv=5, steps=1, delta=0.0, select=True, select_subdiv="5", select_steps="1,8",
                            max_memory_gb=0.002)
    graph.run(proj, cfg, callbacks=Notes(), dynamics=Tent())
    sel = json.loads((proj.model_dir("vmorals") / "graph" / "morse_graph.json").read_text())["selection"]
    assert {c["steps"] for c in sel["candidates"]} == {1}
    assert sel["skipped"] and all(s["steps"] == 8 and "edges" in s["reason"] for s in sel["skipped"])
    assert any("steps 8 skipped" in n and "--select-steps" in n for n in notes)


class SpuriousSink(torch.nn.Module):
    """Bistable's flow, but with an extra stable point at x = 0.5 (unstable one at 0.25) that the data only pass:
    x -> x + 0.3 x (1 - x^2) (x - 0.25)(x - 0.5) / 0.1 on x > 0 (the fixture's trajectories come from Bistable)."""

    def forward(self, z):
        x, y = z[:, :1], z[:, 1:]
        f = x * (1 - x**2)
        f = torch.where(x > 0, f * (x - 0.25) * (x - 0.5) / 0.1, f)
        return torch.cat([x + 0.3 * f, 0.5 * y], dim=1)


def test_an_attractor_where_no_trajectory_ends_is_labelled_by_the_trajectories_passing_it(cli, monkeypatch):
    import vmorals_cli.graph as graph_mod

    monkeypatch.setattr(graph_mod, "_load_dynamics", lambda project, model, device: SpuriousSink())
    make_project(cli.project, n=40)
    assert cli("graph", "--subdiv", "5", "--steps", "1", "--delta", "0").exit_code == 0
    r = cli("roa")
    assert r.exit_code == 0, r.output
    info = json.loads((cli.project / "models/vmorals/roa/roa.json").read_text())
    passing = info["labelled_by_passing"]
    assert len(passing) == 1, info
    (sink, votes), = passing.items()
    # the sink near x = 0.5: no final latent there (every one is at x = +-1), but successes pass it on their way
    assert info["final_latent_counts"][sink] == {"success": 0, "failure": 0}
    assert votes["success"] > 0 and votes["failure"] == 0 and int(sink) in info["success_terminals"]
    assert "labelled success by the" in " ".join(r.output.split())
    r = cli("score", "--split", "train")
    assert r.exit_code == 0, r.output
    g = json.loads((cli.project / "models/vmorals/score/score_train.json").read_text())["graph"]
    att = {a["id"]: a for a in g["attractors"]}
    assert att[int(sink)]["outcome"] == "success" and att[int(sink)]["labelled_by"] == "passing trajectories"
    assert g["outcomes_as_attractors"]  # the x = +-1 attractors, which the final latents label
    assert "(passing)" in cli("export-dot").stdout


def test_the_vision_cartpole_preset_trains_as_the_cartpole_preset():
    """The same system and frames under another controller: the training chosen on CartPole seed 0 (the wider
    stack, the refit with the hold term) applies to both, and MORALS' state stacks stay 1 apart in both."""
    from vmorals_cli.pipeline import resolve_preset

    for d in (2, 3):
        lqr, vision = resolve_preset("cartpole", latent_dim=d)[0], resolve_preset("cartpole-vision", latent_dim=d)[0]
        assert vision["train"] == lqr["train"] and vision["train"]["history_stride"] == 2
        assert vision["train"]["dyn_refit"] == 20 and vision["train"]["w_hold"] == 1.0
        assert vision["train_state"]["history_stride"] == lqr["train_state"]["history_stride"] == 1
    assert resolve_preset("humanoid")[0]["train"]["dyn_refit"] == 20

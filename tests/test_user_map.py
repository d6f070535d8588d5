"""`vmorals graph --map`: the Morse graph of a map the user gives (a module:fn, or a state-dict file with a named
architecture), then roa and export-dot on it; TorchScript and pickles refused unread; bad input in one line."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from test_import import one_line_error

from vmorals_cli.fileio import file_hash
from vmorals_cli.project import Project

BOX = ["--domain-box", "-2,2;-2,2"]


def bistable(x: np.ndarray) -> np.ndarray:
    """x -> x + 0.3 x (1 - x^2) (stable at x = -1 and 1, unstable at 0), y -> 0.5 y."""
    return np.stack([x[:, 0] + 0.3 * x[:, 0] * (1 - x[:, 0] ** 2), 0.5 * x[:, 1]], axis=1)


def one_column(x: np.ndarray) -> np.ndarray:
    return x[:, :1]


def raises(x: np.ndarray) -> np.ndarray:
    raise ZeroDivisionError("boom")


def halving_net() -> torch.nn.Sequential:
    """f(x) = 0.5 x exactly, as the mlp:2,4,1 architecture (0.5 (relu(x) - relu(-x)) per axis)."""
    net = torch.nn.Sequential(torch.nn.Linear(2, 4), torch.nn.ReLU(), torch.nn.Linear(4, 2))
    with torch.no_grad():
        net[0].weight.copy_(torch.tensor([[1.0, 0], [-1, 0], [0, 1], [0, -1]]))
        net[0].bias.zero_()
        net[2].weight.copy_(torch.tensor([[0.5, -0.5, 0, 0], [0, 0, 0.5, -0.5]]))
        net[2].bias.zero_()
    return net


def stages(cli) -> dict:
    return json.loads((cli.project / "manifest.json").read_text())["stages"]


def test_bistable_map_gives_two_attractors_then_roa_and_dot_without_outcomes(cli):
    res = cli("graph", "--map", "test_user_map:bistable", *BOX, "--model", "mymap", "--subdiv", "5")
    assert res.exit_code == 0, res.output
    rec = stages(cli)["graph:mymap"]
    assert rec["figures"]["attractors"] == 2 and rec["figures"]["morse_sets"] == 3, rec["figures"]
    assert rec["figures"]["valid_cells"] == 32 * 32  # no --points: the whole grid
    assert rec["params"]["map"] == "test_user_map:bistable" and rec["upstream"] == {}
    assert rec["params"]["map_sha256"] == file_hash(Path(__file__))  # the module's source file
    assert list(rec["sources"].values()) == [file_hash(Path(__file__))]
    mg = json.loads((cli.project / "models/mymap/graph/morse_graph.json").read_text())
    assert mg["lower"] == [-2.0, -2.0] and mg["upper"] == [2.0, 2.0] and mg["map"]["labels"] is False
    # the two attractors hold x = -1 and x = 1, the third set (the saddle at 0) leads to both
    assert sorted(map(tuple, mg["edges"])) == [(1, 0), (1, 2)] and mg["attractors"] == [0, 2]

    roa = cli("roa", "--model", "mymap")
    assert roa.exit_code == 0, roa.output
    info = json.loads((cli.project / "models/mymap/roa/roa.json").read_text())
    assert info["outcomes"] is False and info["success_attractors"] == [] and info["attractors"] == [0, 2]
    assert info["cells"]["basin_0"] == info["cells"]["basin_2"] > 400  # symmetric basins, left and right
    assert (cli.project / "models/mymap/roa/roa.png").is_file()
    dot = cli("export-dot", "--model", "mymap")
    assert dot.exit_code == 0 and dot.stdout.count("\\nattractor") == 2, dot.output
    assert "success" not in dot.stdout and "failure" not in dot.stdout
    assert cli("status").exit_code == 0
    one_line_error(cli("score", "--model", "mymap"), "graph of your own map", "no trajectories")


def test_labels_mark_the_attractors_and_points_choose_the_valid_cells(cli, tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2, 2, (300, 2))
    np.savez(tmp_path / "labels.npz", points=pts, labels=(pts[:, 0] > 0).astype(np.int64))
    near = np.c_[rng.uniform(-1.8, 1.8, 400), rng.normal(0, 0.05, 400)]  # a band around the x axis
    np.save(tmp_path / "band.npy", near)
    res = cli("graph", "--map", "test_user_map:bistable", *BOX, "--model", "lab", "--subdiv", "5",
              "--labels", str(tmp_path / "labels.npz"), "--points", str(tmp_path / "band.npy"))
    assert res.exit_code == 0, res.output
    rec = stages(cli)["graph:lab"]
    assert rec["figures"]["attractors"] == 2 and 32 * 3 <= rec["figures"]["valid_cells"] < 32 * 32 / 2
    assert {"points_sha256", "labels_sha256", "map_sha256"} <= set(rec["params"])
    assert cli("roa", "--model", "lab").exit_code == 0
    info = json.loads((cli.project / "models/lab/roa/roa.json").read_text())
    assert info["outcomes"] is True and info["success_attractors"] == [2]  # the attractor at x = +1
    dot = cli("export-dot", "--model", "lab").stdout
    assert "attractor: success" in dot and "attractor: failure" in dot


def test_a_state_dict_through_map_arch(cli, tmp_path):
    path = tmp_path / "half.pt"
    torch.save(halving_net().state_dict(), path)
    args = ["graph", "--map", str(path), "--map-arch", "mlp:2,4,1", "--domain-box", "-1,1.2;-1.1,1", "--model",
            "half", "--subdiv", "4", "--steps", "1"]
    res = cli(*args)
    assert res.exit_code == 0, res.output
    rec = stages(cli)["graph:half"]
    assert rec["figures"]["attractors"] == 1 and rec["figures"]["nontrivial_morse_sets"] == 1
    assert rec["params"]["map_arch"] == "mlp:2,4,1" and rec["params"]["map_sha256"] == file_hash(path)
    assert cli("roa", "--model", "half").exit_code == 0
    # another file under the same name: the graph and its roa are stale
    torch.save({k: v * 1.01 for k, v in halving_net().state_dict().items()}, path)
    states = {r["stage"]: r["state"] for r in Project(cli.project).status()}
    assert states["graph:half"] == "stale" and states["roa:half"] == "stale"


def bad_files(tmp: Path) -> dict[str, Path]:
    net = halving_net()
    out = {"torchscript": tmp / "ts.pt", "model": tmp / "whole.pt", "pickle": tmp / "raw.pt"}
    torch.jit.script(net).save(str(out["torchscript"]))
    torch.save(net, out["model"])  # the whole module: a pickle of its class
    out["pickle"].write_bytes(pickle.dumps({"a": 1}))
    torch.save(net.state_dict(), tmp / "half.pt")
    return out


@pytest.mark.parametrize("args, needles", [
    (["--map", "{torchscript}", "--map-arch", "mlp:2,4,1"], ["TorchScript archive, which is code", "state_dict"]),
    (["--map", "{model}", "--map-arch", "mlp:2,4,1"], ["objects other than tensors", "not loaded"]),
    (["--map", "{pickle}", "--map-arch", "mlp:2,4,1"], ["objects other than tensors"]),
    (["--map", "{tmp}/half.pt", "--map-arch", "mlp:2,8,1"], ["do not fit --map-arch mlp:2,8,1", "0.weight"]),
    (["--map", "{tmp}/half.pt"], ["name its architecture with --map-arch"]),
    (["--map", "{tmp}/half.pt", "--map-arch", "mlp:2"], ["must be mlp:d,hidden,layers"]),
    (["--map", "{tmp}/missing.pt", "--map-arch", "mlp:2,4,1"], ["not found"]),
    (["--map", "test_user_map:one_column"], ["returned shape (3, 1) for a (3, 2) batch", "(B, d)"]),
    (["--map", "test_user_map:raises"], ["failed on a (3, 2) batch: ZeroDivisionError: boom"]),
    (["--map", "test_user_map:nothing"], ["has no attribute 'nothing'"]),
    (["--map", "no_such_module_x:f"], ["failed to import"]),
    (["--map", "test_user_map"], ["must be package.module:fn or a state-dict file"]),
    (["--map-arch", "mlp:2,4,1"], ["only go with --map"]),
    (["--map", "test_user_map:bistable", "--select"], ["does not go with --map"]),
])
def test_bad_maps_are_one_line_and_write_nothing(cli, tmp_path, args, needles):
    files = bad_files(tmp_path)
    args = [a.format(tmp=tmp_path, **files) for a in args]
    one_line_error(cli("graph", *args, *BOX, "--model", "x"), *needles)
    assert not (cli.project / "models" / "x").exists()


@pytest.mark.parametrize("extra, needles", [
    (["--domain-box", "2,-2;0,1"], ["finite lo < hi"]),
    (["--domain-box", "a,b"], ["one lo,hi pair per axis"]),
    ([], ["--map needs a box"]),
])
def test_bad_boxes_are_one_line(cli, extra, needles):
    one_line_error(cli("graph", "--map", "test_user_map:bistable", *extra, "--model", "x"), *needles)


def test_a_trained_models_name_is_refused(cli):
    Project(cli.project).start("train", "vmorals", params={}).finish(outputs=[])
    one_line_error(cli("graph", "--map", "test_user_map:bistable", *BOX), "is a trained model", "--model")

"""Policies shipped with vmorals (``sb3:@NAME``): the files are the ones shipped.toml names, they load through the
weights-only path, and a missing or altered file is one line naming the command that rebuilds it."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from vmorals_cli import collect, policies
from vmorals_cli.cli.app import app
from vmorals_cli.controllers import sb3
from vmorals_cli.errors import DataError, UsageError
from vmorals_cli.fileio import file_hash

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "inverted_double_pendulum"
SHIPPED = policies.shipped()


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_every_shipped_policy_is_the_file_its_entry_names_and_acts(name):
    entry = SHIPPED[name]
    assert file_hash(entry.path) == entry.sha256 and file_hash(entry.sidecar) == entry.sidecar_sha256
    assert 0.0 <= entry.success_rate <= 1.0 and entry.eval_episodes > 0
    assert f"--name {name}" in entry.command and f"--seed {entry.seed}" in entry.command
    assert f"--timesteps {entry.timesteps}" in entry.command and "policy train" in entry.command
    # the sources of sb3:@NAME are the shipped files (their hashes go into the dataset's identity)
    assert collect.controller_sources(f"sb3:@{name}", {}) == [entry.path, entry.sidecar]
    env = collect.make_env(entry.env, 32)
    try:
        ctrl = collect.make_controller(f"sb3:@{name}", entry.env, env)
        obs, _ = env.reset(seed=0)
        a = ctrl.act(np.asarray(obs), env.render() if ctrl.uses_frames else None)
        space = env.action_space
        assert a.shape == space.shape and np.all(a >= space.low) and np.all(a <= space.high)
    finally:
        env.close()


def _manifest(folder: Path) -> Path:
    """A shipped.toml in ``folder`` naming a copy of the worked example's policy as ``idp``."""
    for f in ("idp_sac.zip", "idp_sac.vmorals.json"):
        shutil.copy(EXAMPLE / f, folder / f.replace("idp_sac", "idp"))
    manifest = folder / "shipped.toml"
    manifest.write_text(
        '[idp]\nenv = "gym:InvertedDoublePendulum-v5"\n'
        f'sha256 = "{file_hash(folder / "idp.zip")}"\nsidecar_sha256 = "{file_hash(folder / "idp.vmorals.json")}"\n'
        'command = "vmorals -p idp policy train --env gym:InvertedDoublePendulum-v5 --seed 0 --timesteps 40000 '
        '--name idp"\nseed = 0\ntimesteps = 40000\nsuccess_rate = 0.55\neval_episodes = 100\n')
    return manifest


def test_a_missing_or_altered_shipped_file_is_one_line_with_the_rebuild_command(tmp_path):
    manifest = _manifest(tmp_path)
    assert policies.resolve("@idp", manifest) == tmp_path / "idp.zip"
    data = bytearray((tmp_path / "idp.zip").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "idp.zip").write_bytes(bytes(data))
    with pytest.raises(DataError) as exc:
        policies.resolve("@idp", manifest)
    msg = str(exc.value)
    assert "\n" not in msg and "idp.zip is altered" in msg and "policy train --env gym:InvertedDoublePendulum-v5" in msg
    (tmp_path / "idp.vmorals.json").unlink()
    shutil.copy(EXAMPLE / "idp_sac.zip", tmp_path / "idp.zip")
    with pytest.raises(DataError, match=r"idp.vmorals.json is missing: reinstall vmorals, or rebuild it with `vmorals"):
        policies.resolve("@idp", manifest)
    with pytest.raises(UsageError, match=r"no shipped policy 'other': the shipped ones are @idp"):
        policies.resolve("@other", manifest)


def test_an_unknown_shipped_name_stops_collect_in_one_line(tmp_path):
    res = cli("-p", tmp_path, "collect", "--env", "acrobot", "--controller", "sb3:@no-such-policy", "-n", "2")
    assert res.exit_code != 0 and "no shipped policy 'no-such-policy'" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "data").exists()
    assert sb3.policy_path("some/where.zip") == Path("some/where.zip")


def test_the_shipped_acrobot_policy_succeeds_by_passes_not_by_balance(monkeypatch):
    """policy train's evaluation (the rollout collect does) on the shipped acrobot SAC from its own starts: a third of
    the starts end near upright, but the policy swings over the top again and again, so almost none of those
    successes stays in the goal (docs/environments.md): success_held catches what the success rate and a k-NN
    cannot."""
    from vmorals_cli import policy_train

    monkeypatch.syspath_prepend(str(EXAMPLE.parent / "acrobot_policy"))
    cfg = policy_train.PolicyTrainConfig(env="acrobot", steps=100, init="acro_starts:rest03", seed=1).resolved()
    rate, held = policy_train.evaluate(cfg, SHIPPED["acrobot_sac"].path, 40)
    assert 0.15 <= rate <= 0.6
    assert held is not None and held < 0.2


def test_the_shipped_acrobot_balance_policy_catches_part_of_its_starts_and_holds_them():
    """The acrobot preset's policy on acrobot-balance's own starts: part of them are caught and every caught one is
    still up over its last states (a balance, not a pass), the rest fall (docs/environments.md)."""
    from vmorals_cli import policy_train

    entry = SHIPPED["acrobot_balance_sac"]
    assert entry.env == "acrobot-balance"
    cfg = policy_train.PolicyTrainConfig(env="acrobot-balance", steps=100, seed=1).resolved()
    rate, held = policy_train.evaluate(cfg, entry.path, 40)
    assert 0.2 <= rate <= 0.8
    assert held == 1.0

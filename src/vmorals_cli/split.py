"""The split of a project's trajectories into training and validation, made once by the first `train`.

:func:`make_split` draws it (by trajectory, seeded, stratified by label); :func:`resolve_split` reuses the stored
``split.json`` (read and written through :mod:`vmorals_cli.artifacts`; format in docs/dev/CONTRACTS.md) or makes
and stores a new one. Every later train, graph and score reads the stored one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .artifacts import load_split, save_split
from .errors import DataError, UsageError, VmoralsError
from .project import Project

__all__ = ["DEFAULT_VAL_FRACTION", "make_split", "resolve_split"]

#: Validation share of a new split when none is given.
DEFAULT_VAL_FRACTION = 0.2


def make_split(labels: dict[int, int], val_fraction: float, seed: int) -> dict[str, Any]:
    """Split trajectory indices by label: within each class a seeded permutation, ``round(frac*n)`` to validation
    (at least one when the class has two or more trajectories and frac > 0)."""
    rng = np.random.default_rng(seed)
    train: list[int] = []
    val: list[int] = []
    for cls in (0, 1):
        members = np.array(sorted(i for i, y in labels.items() if y == cls), dtype=np.int64)
        if members.size == 0:
            continue
        perm = rng.permutation(members)
        n_val = int(round(val_fraction * members.size))
        if val_fraction > 0 and members.size >= 2:
            n_val = min(max(n_val, 1), members.size - 1)
        val += perm[:n_val].tolist()
        train += perm[n_val:].tolist()
    return {
        "seed": int(seed),
        "val_fraction": float(val_fraction),
        "train": sorted(int(i) for i in train),
        "val": sorted(int(i) for i in val),
        "labels": {str(i): int(y) for i, y in sorted(labels.items())},
    }


def resolve_split(
    project: Project,
    labels: dict[int, int],
    *,
    val_fraction: float | None = None,
    split_seed: int | None = None,
    seed: int = 0,
    resplit: bool = False,
) -> tuple[dict[str, Any], bool]:
    """The split to use and whether it was made now.

    The stored split is reused unless ``resplit``; a ``val_fraction`` or ``split_seed`` that is given must match
    it, and it must cover exactly the trajectories of ``labels``. A new split uses ``val_fraction`` (default
    :data:`DEFAULT_VAL_FRACTION`, in [0, 1): ``TrainConfig.check`` says so) and ``split_seed`` (default ``seed``).
    """
    frac = DEFAULT_VAL_FRACTION if val_fraction is None else val_fraction
    new_seed = seed if split_seed is None else split_seed
    if project.split_path.exists() and not resplit:
        split = load_split(project)
        if val_fraction is not None and not math.isclose(float(split.get("val_fraction", -1)), frac):
            raise UsageError(
                f"the stored split has val_fraction {split.get('val_fraction')}, not {frac}: "
                "drop --val-fraction to reuse it, or pass --resplit (other models must then be retrained)"
            )
        if split_seed is not None and int(split.get("seed", -1)) != new_seed:
            raise UsageError(
                f"the stored split has seed {split.get('seed')}, not {new_seed}: "
                "drop --split-seed to reuse it, or pass --resplit (other models must then be retrained)"
            )
        stored = {int(i) for i in split["train"]} | {int(i) for i in split["val"]}
        if stored != set(labels):
            raise _split_mismatch(project, stored, set(labels))
        return split, False
    split = make_split(labels, frac, new_seed)
    save_split(project, split)
    return split, True


def _split_mismatch(project: Project, stored: set[int], present: set[int]) -> VmoralsError:
    """Why the stored split does not cover the trajectories at hand, and what to run: masks missing for some
    trajectories (an unfinished `vmorals mask`) or trajectory files missing (DataError), or a dataset that changed
    (UsageError: --resplit)."""
    missing, extra = sorted(stored - present), sorted(present - stored)
    shown = ", ".join(str(i) for i in missing[:5]) + (" ..." if len(missing) > 5 else "")
    if missing and not extra:
        if set(missing) <= set(project.trajectory_indices()):
            return DataError(
                f"the masks are incomplete: {len(missing)} of the {len(stored)} trajectories of the stored split "
                f"have no mask file (trajectories {shown}): run `vmorals mask` to complete them"
            )
        return DataError(
            f"{len(missing)} of the {len(stored)} trajectories of the stored split are missing from "
            f"{project.data_dir} (trajectories {shown}): run `vmorals collect` (or `vmorals import`) again to "
            "complete them, or pass --resplit to train on what is there"
        )
    return UsageError(
        f"the stored split covers {len(stored)} trajectories but the data has {len(present)} other ones "
        f"({len(extra)} new, {len(missing)} gone): the data changed since the split was made; pass --resplit "
        "(other models must then be retrained)"
    )

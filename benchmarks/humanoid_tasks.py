"""Which Humanoid start distribution has an outcome the true start predicts and the frames can show? (physics only)

For each variant of the built-in ``humanoid`` task (the settled standing posture tipped rigidly by a tilt toward a
random heading, perhaps pushed; the ``balance`` controller with some options), roll out N starts without rendering
and report: the success fraction (still standing after ``--steps`` control steps: head above 1 m), the F1 of a
k-NN (k=5) on the standardised true initial state (trained on the first starts, tested on the last ``--test``), the
F1 of predicting success everywhere, the fraction of outcomes that flip when every start coordinate moves by 1e-3
(quaternion re-normalised), and how different the two outcomes look early: the median angle (degrees) between the
torso's up axis and the vertical over the successes / failures at frames 0, 10 and 20 (0, 0.25 and 0.5 s), and the
gap in the final head height (the highest failure, the lowest success).

    PYTHONPATH=src python benchmarks/humanoid_tasks.py [-n 600] [--only NAME]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

#: name, tilt range (rad), push range (rad/s), balance controller options
VARIANTS = [
    ("tilt U(0, 0.2), ankle_y term (DESIGN.md)", (0.0, 0.2), (0.0, 0.0), {}),
    ("tilt U(0, 0.2), ankle_y + ankle_x terms", (0.0, 0.2), (0.0, 0.0), {"lateral": True}),
    ("tilt U(0, 0.15), ankle_y + ankle_x terms", (0.0, 0.15), (0.0, 0.0), {"lateral": True}),
    ("tilt U(0, 0.25), ankle_y + ankle_x terms", (0.0, 0.25), (0.0, 0.0), {"lateral": True}),
    ("tilt U(0, 0.3), ankle_y + ankle_x terms", (0.0, 0.3), (0.0, 0.0), {"lateral": True}),
    ("tilt U(0, 0.1), push U(0, 0.5) rad/s, ankle_y + ankle_x", (0.0, 0.1), (0.0, 0.5), {"lateral": True}),
]
FRAMES = (0, 10, 20)


def outcome(env, ctrl, s0: np.ndarray, steps: int) -> tuple[bool, np.ndarray, float]:
    """(success, up angle (rad) at FRAMES, final head height) of a rollout from ``s0`` without frames."""
    obs, _ = env.reset(seed=0, options={"state": s0})
    ctrl.reset(obs)
    ups = {0: env.up_angle(obs)}
    for t in range(1, steps + 1):
        obs = env.step(ctrl.act(obs))[0]
        if t in FRAMES:
            ups[t] = env.up_angle(obs)
    return bool(env.is_success(obs)), np.array([ups.get(k, np.nan) for k in FRAMES]), env.head_height(obs)


def main() -> None:
    from vmorals_cli.controllers.humanoid import HumanoidBalance
    from vmorals_cli.dataset import angle_features
    from vmorals_cli.envs.humanoid import HumanoidEnv
    from vmorals_cli.metrics import binary_metrics, knn_baseline

    from predictability import moved, quaternion_columns  # benchmarks/, the script's own folder

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=600, help="starts per variant")
    ap.add_argument("--test", type=int, default=150, help="the last starts, held out for the k-NN")
    ap.add_argument("--flip-n", type=int, default=200)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--only", default="")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()

    env = HumanoidEnv(render_mode=None, size=HumanoidEnv.min_size)
    quats = quaternion_columns(env)
    print(f"humanoid variants, {a.n} starts each (seed {a.seed}), {a.steps} steps, {platform.node()}")
    print("| variant | success | k-NN F1 | always | flips 1e-3 | up angle (deg) success / failure at frames "
          f"{', '.join(map(str, FRAMES))} | final head height: highest failure / lowest success |")
    for name, tilt, push, options in VARIANTS:
        if a.only and a.only not in name:
            continue
        t0 = time.perf_counter()
        env.tilt_range, env.push_range = tilt, push
        ctrl = HumanoidBalance(env, **options)
        rng = np.random.default_rng(a.seed)
        S = np.array([env.sample_initial_state(rng) for _ in range(a.n)])
        runs = [outcome(env, ctrl, s, a.steps) for s in S]
        y = np.array([r[0] for r in runs])
        ups = np.degrees(np.array([r[1] for r in runs]))
        heads = np.array([r[2] for r in runs])
        X = angle_features(S, env.angle_mask())
        X = (X - X.mean(0)) / (X.std(0) + 1e-12)
        test = np.arange(a.n - a.test, a.n)
        ntr = a.n - a.test
        knn = binary_metrics(y[test], knn_baseline(X[:ntr], y[:ntr], X[test], k=5))["f1"]
        always = binary_metrics(y[test], np.ones(test.size, dtype=bool))["f1"]
        m = min(a.flip_n, a.n)
        flips = np.mean([outcome(env, ctrl, moved(S[i], 1e-3, quats), a.steps)[0] != y[i] for i in range(m)])
        f = (lambda v: "–" if v is None else f"{v:.3f}")
        med = (lambda sel: "/".join("–" if not sel.any() else f"{np.median(ups[sel, k]):.1f}" for k in range(len(FRAMES))))
        gap = (f"{heads[~y].max():.2f} / {heads[y].min():.2f}" if y.any() and (~y).any() else "–")
        print(f"| {name} | {y.mean():.3f} | {f(knn)} ({ntr}) | {f(always)} | {flips:.3f} ({m}) | {med(y)} / {med(~y)} "
              f"| {gap} |   ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()

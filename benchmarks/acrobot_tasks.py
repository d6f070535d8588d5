"""Is there an Acrobot task with a basin structure an image model could learn? (physics only, no rendering)

The built-in task (energy-shaping swing-up from anywhere around the shoulder, 150 steps) is close to chaotic in
its outcome (docs/environments.md). This script measures the alternatives tried instead, each on the same
physics: the success fraction, the F1 of a k-NN (k=5) on the standardised true initial state (held-out starts),
the F1 of predicting success everywhere, and the fraction of outcomes that flip when every start coordinate moves
by 1e-3. A task is usable when the success fraction is neither tiny nor huge, the k-NN is well above "always
success" and few outcomes flip; and its boundary must be wide enough to be seen in 32-pixel masks (the frame
spans 4.4 m, about 0.14 m a pixel, so about 0.1 rad at the tip of the 2 m arm).

    python benchmarks/acrobot_tasks.py [-n 1200] [--only NAME]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def main() -> None:
    from vmorals_cli.controllers.acrobot import AcrobotSwingUp
    from vmorals_cli.controllers.lqr import LQRController
    from vmorals_cli.envs.acrobot import AcrobotEnv
    from vmorals_cli.metrics import binary_metrics, knn_baseline
    from vmorals_cli.dataset import angle_features

    from predictability import final_success  # benchmarks/, the script's own folder

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=1200, help="starts per task (the last 240 are held out)")
    ap.add_argument("--flip-n", type=int, default=200)
    ap.add_argument("--only", default="")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()

    class BalanceLQR(LQRController):  # torque-limited LQR at upright, gives up past 1.2 rad of shoulder
        q_diag = (10.0, 10.0, 1.0, 1.0)
        r_diag = (1.0,)
        cutoff = (0, 1.2)

    def box(centre: tuple[float, ...], half: tuple[float, ...]):
        return lambda rng: np.array([rng.uniform(c - h, c + h) for c, h in zip(centre, half)])

    top, bottom = (0.0, 0.0, 0.0, 0.0), (np.pi, 0.0, 0.0, 0.0)
    tasks = [  # name, controller class, start sampler, steps
        ("balance-lqr, starts +-0.6 rad, +-1 rad/s", BalanceLQR, box(top, (0.6, 0.6, 1.0, 1.0)), 100),
        ("balance-lqr, starts +-0.3 rad, +-0.5 rad/s", BalanceLQR, box(top, (0.3, 0.3, 0.5, 0.5)), 100),
        ("balance-lqr, starts +-0.05 rad, +-0.1 rad/s", BalanceLQR, box(top, (0.05, 0.05, 0.1, 0.1)), 100),
        ("swingup from hanging, +-0.3 rad, +-0.3 rad/s", AcrobotSwingUp, box(bottom, (0.3, 0.3, 0.3, 0.3)), 250),
        ("swingup from hanging, +-1 rad, +-1 rad/s", AcrobotSwingUp, box(bottom, (1.0, 1.0, 1.0, 1.0)), 250),
        ("swingup, the built-in distribution", AcrobotSwingUp, None, 150),
    ]
    env = AcrobotEnv(render_mode=None, size=16)
    hinge = np.array([True, True, False, False])
    print(f"acrobot tasks, {a.n} starts each (seed {a.seed}), {platform.node()}")
    print(f"{'task':48s} {'success':>7s} {'k-NN F1':>7s} {'always':>7s} {'flips':>6s}")
    for name, cls, sampler, steps in tasks:
        if a.only and a.only not in name:
            continue
        t0 = time.perf_counter()
        ctrl = cls(env)

        def outcome(s0: np.ndarray) -> bool:
            return final_success(env, ctrl, s0, steps)

        rng = np.random.default_rng(a.seed)
        S = np.array([(sampler or env.sample_initial_state)(rng) for _ in range(a.n)])
        y = np.array([outcome(s) for s in S])
        X = angle_features(S, hinge)
        X = (X - X.mean(0)) / (X.std(0) + 1e-12)
        test = np.arange(a.n - 240, a.n)
        knn = binary_metrics(y[test], knn_baseline(X[: a.n - 240], y[: a.n - 240], X[test], k=5))["f1"]
        always = binary_metrics(y[test], np.ones(test.size, dtype=bool))["f1"]
        m = min(a.flip_n, a.n)
        flips = np.mean([outcome(S[i] + 1e-3) != y[i] for i in range(m)])
        f = (lambda v: "   –   " if v is None else f"{v:7.3f}")
        print(f"{name:48s} {y.mean():7.3f} {f(knn)} {f(always)} {flips:6.3f}   ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

"""How predictable is a task's outcome from its TRUE initial state at all? (physics only, no rendering)

For an env + controller: roll out N starts from the env's initial distribution, then report
- the success fraction,
- the F1 of a k-NN (k=5) on the standardised true initial state (angles as cos/sin), trained on the first
  trajectories and tested on the last ``--test`` ones, for several training sizes,
- the fraction of outcomes that flip when every start coordinate is moved by +eps (sensitivity to the start).
No image method can be expected to beat the k-NN on the true state by much: it bounds what the results table can
reach on that task.

    python benchmarks/predictability.py --env cartpole                 # the built-in controller
    python benchmarks/predictability.py --env cartpole --no-cutoff     # the same LQR without its cut-off
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def final_success(env, ctrl, s0: np.ndarray, steps: int) -> bool:
    """Roll the controller out from the state s0 for ``steps`` control steps (no frames); the final label."""
    obs, _ = env.reset(seed=0, options={"state": s0})
    ctrl.reset(np.array(obs))
    for _ in range(steps):
        obs, *_ = env.step(ctrl.act(np.array(obs), None))
    return bool(env.is_success(env.get_state()))


def main() -> None:
    from vmorals_cli import registry
    from vmorals_cli.collect import make_controller
    from vmorals_cli.metrics import binary_metrics, knn_baseline
    from vmorals_cli.dataset import angle_features

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="cartpole")
    ap.add_argument("--controller", default=None, help="default: the env's default controller")
    ap.add_argument("--steps", type=int, default=None, help="default: the env's default horizon")
    ap.add_argument("-n", type=int, default=1200, help="starts in all")
    ap.add_argument("--test", type=int, default=240, help="the last starts, held out for the k-NN")
    ap.add_argument("--eps", type=float, nargs="+", default=[1e-4, 1e-3])
    ap.add_argument("--flip-n", type=int, default=300, help="starts re-run per eps")
    ap.add_argument("--no-cutoff", action="store_true", help="disable the controller's give-up cut-off")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()

    cls = registry.load(registry.ENV_GROUP, a.env)
    env = cls(render_mode=None, size=16)
    name = a.controller or cls.default_controller
    steps = a.steps or cls.default_steps
    ctrl = make_controller(name, a.env, env)
    if a.no_cutoff:
        ctrl.cutoff = None

    def outcome(s0: np.ndarray) -> bool:
        return final_success(env, ctrl, s0, steps)

    t0 = time.perf_counter()
    rng = np.random.default_rng(a.seed)
    S = np.array([env.sample_initial_state(rng) for _ in range(a.n)])
    y = np.array([outcome(s) for s in S])
    X = angle_features(S, env.angle_mask())
    X = (X - X.mean(0)) / (X.std(0) + 1e-12)
    test = np.arange(a.n - a.test, a.n)
    cut = "no cut-off" if a.no_cutoff else f"cut-off {getattr(ctrl, 'cutoff', None)}"
    print(f"{a.env} / {name} ({cut}), {steps} steps, {a.n} starts (seed {a.seed}): success {y.mean():.3f}")
    for ntr in sorted({min(n, a.n - a.test) for n in (a.n // 3, (a.n - a.test) // 2, a.n - a.test)}):
        m = binary_metrics(y[test], knn_baseline(X[:ntr], y[:ntr], X[test], k=5))
        f1 = float("nan") if m["f1"] is None else m["f1"]
        print(f"  k-NN (k=5) on the true initial state, {ntr} training starts: F1 {f1:.3f}, accuracy "
              f"{m['accuracy']:.3f}")
    for eps in a.eps:
        m = min(a.flip_n, a.n)
        flips = np.mean([outcome(S[i] + eps) != y[i] for i in range(m)])
        print(f"  outcomes that flip when the start moves by {eps:g}: {flips:.3f} ({m} starts)")
    print(f"  ({time.perf_counter() - t0:.0f} s on {platform.node()})")


if __name__ == "__main__":
    main()

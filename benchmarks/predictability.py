"""How predictable is a task's outcome from its TRUE initial state at all? (physics only)

For an env + controller: roll out N starts exactly as ``vmorals collect --seed SEED`` does (``collect.rollout``:
trajectory i's seed, ``--init``, ``--success``, the early-termination rule), then report
- the success fraction,
- the F1 of a k-NN (k=5) on the standardised true initial state (angles as cos/sin), trained on the first
  trajectories and tested on the last ``--test`` ones, for several training sizes,
- the fraction of outcomes that flip when every start coordinate is moved by +eps (sensitivity to the start),
- how many of the successes are held: meet a final-state success predicate on each of their last states too
  (vmorals_cli.success.held_fraction; collect records the same as ``success_held``). Under 0.9 the label is likely
  the phase of a motion that passes the goal, not an attractor (docs/environments.md, held successes).
No image method can be expected to beat the k-NN on the true state by much: it bounds what the results table can
reach on that task. A controller that does not act from frames gets a blank frame instead of a render (the outcomes
are the same, the run faster: the humanoid renders at a few ms a frame); the env is built at 16 px or its own
``min_size``. A controller that acts from them (``uses_frames``, e.g. ``vision-lqr``) gets them rendered at 64 px,
collect's default; ``--size`` sets it. A flipped start of an env with a free joint (the humanoid's root) keeps its
quaternion of unit norm.

    python benchmarks/predictability.py --env cartpole                 # the built-in controller
    python benchmarks/predictability.py --env cartpole --no-cutoff     # the same LQR without its cut-off
    python benchmarks/predictability.py --env humanoid -n 800 --test 200 --eps 1e-4 1e-3 --flip-n 200
    PYTHONPATH=examples/inverted_double_pendulum python benchmarks/predictability.py \
        --env gym:InvertedDoublePendulum-v5 --controller sb3:idp/policies/idp_sac.zip \
        --init idp_starts:wide --success alive --steps 100                  # the worked example (docs/your_env.md)
    python benchmarks/predictability.py --env cartpole --controller vision-lqr   # LQR on a state seen in the frames
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def final_success(env, ctrl, s0: np.ndarray, steps: int) -> bool:
    """Roll the controller out from the state s0 for ``steps`` control steps (no frames); the final label
    (benchmarks/acrobot_tasks.py)."""
    obs, _ = env.reset(seed=0, options={"state": s0})
    ctrl.reset(np.array(obs))
    for _ in range(steps):
        obs, *_ = env.step(ctrl.act(np.array(obs), None))
    return bool(env.is_success(env.get_state()))


def quaternion_columns(env) -> np.ndarray:
    """bool over the state: the qpos entries of free and ball joints' quaternions (none without a MuJoCo model)."""
    import mujoco

    n = len(env.get_state())
    out = np.zeros(n, dtype=bool)
    model = getattr(env, "model", None)
    for j in range(getattr(model, "njnt", 0)):
        kind, adr = int(model.jnt_type[j]), int(model.jnt_qposadr[j])
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            out[adr + 3:adr + 7] = True
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            out[adr:adr + 4] = True
    return out


def moved(s: np.ndarray, eps: float, quats: np.ndarray) -> np.ndarray:
    """Every coordinate of s plus eps, each quaternion (4 consecutive True columns of ``quats``) re-normalised."""
    out = s + eps
    idx = np.flatnonzero(quats)
    for k in range(0, idx.size, 4):
        q = idx[k:k + 4]
        out[q] /= np.linalg.norm(out[q])
    return out


def main() -> None:
    from vmorals_cli import registry
    from vmorals_cli.collect import (env_scope, load_init, make_controller, make_env, parse_controller_options, rollout,
                                     trajectory_seed)
    from vmorals_cli.success import held_fraction, held_steps, make_predicate, state_predicate
    from vmorals_cli.metrics import binary_metrics, knn_baseline
    from vmorals_cli.dataset import angle_features

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="cartpole")
    ap.add_argument("--controller", default=None, help="as collect's (sb3:PATH.zip too); default: the env's default")
    ap.add_argument("--controller-option", action="append", default=[], metavar="KEY=VALUE", help="as collect's")
    ap.add_argument("--steps", type=int, default=None, help="default: the env's default horizon")
    ap.add_argument("--size", type=int, default=None, help="frame size; default 16 (or the env's min_size), or 64 "
                    "for a frames controller")
    ap.add_argument("-n", type=int, default=1200, help="starts in all")
    ap.add_argument("--test", type=int, default=240, help="the last starts, held out for the k-NN")
    ap.add_argument("--eps", type=float, nargs="+", default=[1e-4, 1e-3])
    ap.add_argument("--flip-n", type=int, default=300, help="starts re-run per eps")
    ap.add_argument("--no-cutoff", action="store_true", help="disable the controller's give-up cut-off")
    ap.add_argument("--seed", type=int, default=1, help="collect's --seed: trajectory i starts where it would")
    ap.add_argument("--init", default=None, help="collect's --init package.module:fn")
    ap.add_argument("--success", default=None, help="collect's --success (required for gym:/dmc: envs)")
    a = ap.parse_args()

    cls = registry.load(registry.ENV_GROUP, a.env)
    name = a.controller or cls.default_controller
    steps = a.steps or cls.default_steps
    options = parse_controller_options(a.controller_option)
    factory = None if name.startswith("sb3:") else registry.load(registry.CONTROLLER_GROUP, name, env_scope(a.env))
    frames = bool(getattr(factory, "uses_frames", False))  # it reads the frames: render them as collect does
    env = make_env(a.env, a.size or (64 if frames else max(16, int(getattr(cls, "min_size", 16)))))
    ctrl = make_controller(name, a.env, env, options)
    if a.size is None and not frames and getattr(ctrl, "uses_frames", False):  # an image policy (sb3:)
        env.close()
        env = make_env(a.env, 64)
        ctrl = make_controller(name, a.env, env, options)
    if a.no_cutoff:
        ctrl.cutoff = None
    if not getattr(ctrl, "uses_frames", False):  # physics only: the outcome does not depend on the frames
        blank = np.zeros((env.size, env.size, 3), dtype=np.uint8)
        env.render = lambda: blank
    quats = quaternion_columns(env)
    success = make_predicate(a.success, env)
    init = load_init(a.init) if a.init else None

    def run(i: int, start: np.ndarray | None = None):
        """Trajectory i as collect rolls it out, or from the state ``start`` (the same seed otherwise)."""
        fn = init if start is None else (lambda rng, env: start)
        return rollout(env, ctrl, name, steps, trajectory_seed(a.seed, i), i, success=success, init=fn,
                       init_spec=a.init or "")

    t0 = time.perf_counter()
    trajs = [run(i) for i in range(a.n)]
    S = np.array([t.states[0] for t in trajs])
    y = np.array([bool(t.label) for t in trajs])
    X = angle_features(S, env.angle_mask())
    X = (X - X.mean(0)) / (X.std(0) + 1e-12)
    test = np.arange(a.n - a.test, a.n)
    cut = "no cut-off" if a.no_cutoff else f"cut-off {getattr(ctrl, 'cutoff', None)}"
    extra = "".join(f", {k} {v}" for k, v in (("init", a.init), ("success", a.success), ("options", options)) if v)
    print(f"{a.env} / {name} ({cut}{extra}), {steps} steps, {env.size} px frames, {a.n} starts (seed {a.seed}): "
          f"success {y.mean():.3f}")
    held_of = state_predicate(success, env)
    if held_of is not None:
        held = held_fraction([t.states for t in trajs], [int(v) for v in y], held_of, steps)
        print(f"  successes held (success.held_fraction; last {held_steps(steps)} states): "
              + ("- (no success)" if held is None else f"{held:.3f}"))
    for ntr in sorted({min(n, a.n - a.test) for n in (a.n // 3, (a.n - a.test) // 2, a.n - a.test)}):
        m = binary_metrics(y[test], knn_baseline(X[:ntr], y[:ntr], X[test], k=5))
        f1 = float("nan") if m["f1"] is None else m["f1"]
        print(f"  k-NN (k=5) on the true initial state, {ntr} training starts: F1 {f1:.3f}, accuracy "
              f"{m['accuracy']:.3f}")
    for eps in a.eps:
        m = min(a.flip_n, a.n)
        flips = np.mean([bool(run(i, moved(S[i], eps, quats)).label) != y[i] for i in range(m)])
        print(f"  outcomes that flip when the start moves by {eps:g}: {flips:.3f} ({m} starts)")
    print(f"  ({time.perf_counter() - t0:.0f} s on {platform.node()})")


if __name__ == "__main__":
    main()

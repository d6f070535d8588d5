"""How well does ``cartpole.vision-lqr`` see the state, and what does it cost per step? (physics + rendering)

Rolls out N trajectories of the cart-pole exactly as ``vmorals collect --controller vision-lqr --seed SEED`` does
(``collect.rollout``, frames at ``--size``), then replays each trajectory's frames through a fresh controller's
``estimate`` (deterministic: the estimates ``act`` saw) and reports, against the true states,
- the RMS (and largest) error of x, theta and of the finite-difference rates x_dot, theta_dot, over all frames and
  over the frames while the pole is within the 0.8 rad cut-off (where the estimate drives the LQR), frame 0 left
  out (its rates are 0 by construction), and the rates' RMS over steps 1-3 and after;
- the time of one ``act`` (estimate + LQR) on one frame, and of building the controller (its calibration).

    python benchmarks/vision_estimate.py -n 20                     # collect's 64 px frames
    python benchmarks/vision_estimate.py -n 20 --size 128          # finer frames
    python benchmarks/vision_estimate.py -n 20 --controller-option smoothing=0.5
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def main() -> None:
    from vmorals_cli.collect import make_controller, make_env, parse_controller_options, rollout, trajectory_seed
    from vmorals_cli.envs.base import wrap_angle

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=20, help="trajectories")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--controller-option", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args()

    options = parse_controller_options(a.controller_option)
    env = make_env("cartpole", a.size)
    t0 = time.perf_counter()
    ctrl = make_controller("vision-lqr", "cartpole", env, options)
    t_build = time.perf_counter() - t0
    steps = env.default_steps
    err, inside, labels = [], [], []
    t_act, n_act = 0.0, 0
    for i in range(a.n):
        traj = rollout(env, ctrl, "vision-lqr", steps, trajectory_seed(a.seed, i), i)
        labels.append(traj.label)
        replay = make_controller("vision-lqr", "cartpole", env, options)
        replay.reset(None)
        est = np.array([replay.estimate(f) for f in traj.frames])
        e = est - traj.states
        e[:, 1] = wrap_angle(e[:, 1])
        err.append(e[1:])  # the rates of frame 0 are 0 by construction: left out
        inside.append(np.abs(wrap_angle(traj.states[1:, 1])) < 0.8)
        replay.reset(None)
        t1 = time.perf_counter()
        for f in traj.frames:
            replay.act(None, f)
        t_act += time.perf_counter() - t1
        n_act += len(traj.frames)
    e, m = np.concatenate(err), np.concatenate(inside)
    names = ("x (m)", "theta (rad)", "x_dot (m/s)", "theta_dot (rad/s)")
    opts = f" {options}" if options else ""
    print(f"cartpole / vision-lqr{opts}, {a.size} px frames, {a.n} trajectories of {steps} steps (seed "
          f"{a.seed}), success {np.mean(labels):.2f}; error of the estimate against the true state:")
    for j, name in enumerate(names):
        worst = int(np.argmax(np.abs(e[:, j])))
        print(f"  {name:18s} RMS {np.sqrt(np.mean(e[:, j] ** 2)):.4f}, largest {np.abs(e[:, j]).max():.4f} (step "
              f"{worst % steps + 1});  |theta| < 0.8: RMS {np.sqrt(np.mean(e[m, j] ** 2)):.4f} ({m.sum()} frames)")
    early = np.concatenate([x[:3] for x in err])
    print(f"  steps 1-3 only: rates RMS {np.sqrt(np.mean(early[:, 2] ** 2)):.4f} m/s, "
          f"{np.sqrt(np.mean(early[:, 3] ** 2)):.4f} rad/s; from step 4 on: "
          + ", ".join(f"{np.sqrt(np.mean(np.concatenate([x[3:] for x in err])[:, j] ** 2)):.4f}" for j in (2, 3)))
    print(f"  act (estimate + LQR): {1e3 * t_act / n_act:.3f} ms per step; building (calibration): "
          f"{1e3 * t_build:.0f} ms  (on {platform.node()})")


if __name__ == "__main__":
    main()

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

``--max-tilt`` measures instead, per balance controller variant (``CONTROLLERS``), the largest tilt it recovers
from in 8 headings (bisection to 0.4 degrees between 0 and 0.8 rad, 200 steps; -1 when even the untilted body
falls) and the controller's and the physics' cost per control step. ``--render`` measures the ms a 64 px frame
takes (RGB and segmentation) with the env's view and with dm_control's default look of the same camera (floor and
skybox drawn, multisampling on; shadows and reflections off as every dmc: env has them).
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

#: name, tilt range (rad), push range (rad/s), balance controller options (the settled posture is always the
#: default controller's)
VARIANTS = [
    ("tilt U(0, 0.2), ankle_y term (DESIGN.md)", (0.0, 0.2), (0.0, 0.0), {"lateral": False}),
    ("tilt U(0, 0.2), ankle_y + ankle_x terms", (0.0, 0.2), (0.0, 0.0), {}),
    ("tilt U(0, 0.15), ankle_y + ankle_x terms", (0.0, 0.15), (0.0, 0.0), {}),
    ("tilt U(0, 0.25), ankle_y + ankle_x terms (the built-in)", (0.0, 0.25), (0.0, 0.0), {}),
    ("tilt U(0, 0.3), ankle_y + ankle_x terms", (0.0, 0.3), (0.0, 0.0), {}),
    ("tilt U(0, 0.1), push U(0, 0.5) rad/s, ankle_y + ankle_x", (0.0, 0.1), (0.0, 0.5), {}),
]
FRAMES = (0, 10, 20)
#: balance controller variants of --max-tilt: name, options
CONTROLLERS = [
    ("ankle_y term", {"lateral": False}),
    ("ankle_y + ankle_x terms (the default)", {}),
    ("ankle terms at twice the gains", {"com_kp": 1600.0, "com_kd": 400.0}),
    ("PD gains x2", {"gain_scale": 2.0}),
    ("PD gains x0.5", {"gain_scale": 0.5}),
    ("hip term 400 / 100", {"hip_kp": 400.0, "hip_kd": 100.0}),
    ("hip term -400 / -100", {"hip_kp": -400.0, "hip_kd": -100.0}),
    ("hip term 3000 / 600", {"hip_kp": 3000.0, "hip_kd": 600.0}),
    ("hip term -3000 / -600", {"hip_kp": -3000.0, "hip_kd": -600.0}),
    ("hip term 0 / -400", {"hip_kp": 0.0, "hip_kd": -400.0}),
]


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


def max_tilts(env, ctrl, steps: int) -> list[float]:
    """The largest tilt (rad) recovered from per heading (8 headings from -pi), -1 if the untilted body falls."""
    def standing(tilt: float, heading: float) -> bool:
        return outcome(env, ctrl, env.tilted(tilt, heading), steps)[0]

    out = []
    for heading in np.linspace(-np.pi, np.pi, 8, endpoint=False):
        if not standing(0.0, heading):
            out.append(-1.0)
            continue
        lo, hi = 0.0, 0.8
        for _ in range(11):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if standing(mid, heading) else (lo, mid)
        out.append(lo)
    return out


def render_cost(size: int = 64, frames: int = 200) -> None:
    from vmorals_cli.envs.humanoid import HumanoidEnv

    class DefaultLook(HumanoidEnv):  # the same tracking camera, dm_control's own look
        render_flags = {"shadow": False, "reflection": False}

    print(f"humanoid frames at {size} px, {frames} each, {platform.node()}")
    for name, cls in (("the env's view (no floor, skybox, multisampling)", HumanoidEnv),
                      ("floor and skybox drawn, multisampling 4", DefaultLook)):
        env = cls(render_mode="rgb_array", size=size)
        if cls is DefaultLook:
            env.model.geom_rgba[:, 3] = 1.0
            env.model.vis.quality.offsamples = 4
        env.reset(seed=0)
        env.render(), env.render_segmentation()
        t0 = time.perf_counter()
        for _ in range(frames):
            env.render()
        t1 = time.perf_counter()
        for _ in range(frames):
            env.render_segmentation()
        t2 = time.perf_counter()
        print(f"| {name} | RGB {(t1 - t0) / frames * 1e3:.1f} ms | segmentation {(t2 - t1) / frames * 1e3:.1f} ms |")
        env.close()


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
    ap.add_argument("--max-tilt", action="store_true", help="the largest recovered tilt per controller variant")
    ap.add_argument("--render", action="store_true", help="ms a frame, the env's view and dm_control's default look")
    a = ap.parse_args()
    if a.render:
        render_cost()
        return

    env = HumanoidEnv(render_mode=None, size=HumanoidEnv.min_size)
    quats = quaternion_columns(env)
    if a.max_tilt:
        print(f"humanoid balance variants: largest tilt recovered (degrees) in headings -180, -135, .., 135; "
              f"{a.steps} steps, {platform.node()}")
        for name, options in CONTROLLERS:
            if a.only and a.only not in name:
                continue
            ctrl = HumanoidBalance(env, **options)
            tilts = max_tilts(env, ctrl, a.steps)
            print(f"| {name} | {' | '.join('falls' if t < 0 else f'{np.degrees(t):.1f}' for t in tilts)} |", flush=True)
        ctrl = HumanoidBalance(env)
        obs, _ = env.reset(options={"state": env.tilted(0.1, 0.0)})
        t0 = time.perf_counter()
        for _ in range(400):
            act = ctrl.act(obs)
        t1 = time.perf_counter()
        for _ in range(400):
            env.step(act)
        t2 = time.perf_counter()
        print(f"controller {(t1 - t0) / 400 * 1e3:.3f} ms a control step, physics (env.step, 5 substeps) "
              f"{(t2 - t1) / 400 * 1e3:.3f} ms")
        return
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

"""A trained model as a runtime monitor: inside the control loop, one step at a time, on frames the env renders.

    python examples/predict_in_the_loop/monitor.py demo-pendulum [--starts 5] [--model vmorals]

The project must hold a trained model of a built-in env (`make demo` makes demo-pendulum). For each start the loop
renders a frame, keeps the latest (h - 1)s + 1 of them (the model's stack), asks the Predictor, then lets the
project's own controller act. It prints the answer at the first step and whenever it changes, and at the end the
true outcome. The frames are masked by the model's recorded colour rule (no segmentation is passed), as a camera's
frames would be.
"""

from __future__ import annotations

import argparse
import collections
import json
import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    ap = argparse.ArgumentParser(description="the Predictor inside a control loop")
    ap.add_argument("project")
    ap.add_argument("--model", default="vmorals")
    ap.add_argument("--starts", type=int, default=5)
    ap.add_argument("--seed", type=int, default=2024)
    args = ap.parse_args()

    from vmorals_cli import Predictor
    from vmorals_cli.collect import make_controller, make_env

    predictor = Predictor.load(args.project, args.model)
    params = json.load(open(os.path.join(args.project, "manifest.json")))["stages"]["data"]["params"]
    env = make_env(params["env"], params["size"])
    ctrl = make_controller(params["controller"], params["env"], env, params.get("controller_options") or {})
    for k in range(args.starts):
        obs, _ = env.reset(seed=args.seed + k)
        if hasattr(ctrl, "reset"):
            ctrl.reset(np.array(obs))
        window: collections.deque = collections.deque(maxlen=predictor.span)
        last = None
        for t in range(params["steps"] + 1):
            frame = env.render()
            window.append(frame)
            if len(window) == predictor.span:
                ans = predictor.predict(np.stack(window))  # the latest frames: the answer from here on
                said = (ans.outcome, ans.basin)
                if said != last:
                    p = "-" if ans.p_success is None else f"{ans.p_success:.2f}"
                    print(f"start {k} step {t:3d}: {ans.outcome:12s} (graph: {'success' if ans.success else 'failure'}, "
                          f"{ans.basin} basin, P(success) {p}, set {'+'.join(ans.prediction_set) or 'none'})")
                    last = said
            if t == params["steps"]:
                break
            a = ctrl.act(np.array(obs), frame if getattr(ctrl, "uses_frames", False) else None)
            obs, *_ = env.step(np.asarray(a, dtype=env.action_space.dtype))
        print(f"start {k}: true outcome {'success' if env.is_success(env.get_state()) else 'failure'}")


if __name__ == "__main__":
    main()

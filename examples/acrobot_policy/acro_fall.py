"""The acrobot balance task with a fall: the episode ends once the tip drops below FALL_HEIGHT above the shoulder
(docs/environments.md, "Learned Acrobot balance policies tried"). With termination a policy is trained to stay up
(SAC on the shaped reward, ``--success alive``), and a failure's frames freeze where it fell, as in the
InvertedDoublePendulum example.

    PYTHONPATH=examples/acrobot_policy vmorals -p af policy train --env acro_fall:AcrobotFall --algo sac \\
        --timesteps 150000 --steps 100 --net-arch 64,64 --init acro_fall:rest01 --success alive --eval-episodes 100
"""
import numpy as np

from vmorals_cli.envs.acrobot import AcrobotBalanceEnv, AcrobotEnv, tip_height

#: The tip's height above the shoulder (m; upright 2) under which the acrobot has fallen: the built-in balance task's.
FALL_HEIGHT = AcrobotBalanceEnv.fall_height


class AcrobotFall(AcrobotEnv):
    default_steps = 100

    def sample_initial_state(self, rng):
        return rest(rng, self, 0.3)

    def step(self, action):
        s, r, _, truncated, info = super().step(action)
        return s, r, bool(tip_height(s) < FALL_HEIGHT), truncated, info


def rest(rng, env, width):
    """At rest, shoulder and elbow ~ U[-width, width] rad."""
    return np.array([rng.uniform(-width, width), rng.uniform(-width, width), 0.0, 0.0])


def rest005(rng, env):
    return rest(rng, env, 0.05)


def rest01(rng, env):
    return rest(rng, env, 0.1)

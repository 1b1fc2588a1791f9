"""Gymnasium environments of the faulty arm (``pip install 'ppgeneric[gym]'``; training: ``[rl]``).

``import ppgeneric.envs`` registers ``ppgeneric/FaultyArm-v0`` in Gymnasium's registry
(entry point :class:`ppgeneric.envs.faulty_arm.FaultyArmEnv`)::

    import gymnasium as gym
    import ppgeneric.envs  # noqa: F401  (registers the environment)

    env = gym.make("ppgeneric/FaultyArm-v0", faults=ppgeneric.envs.PAPER_FAULTS, base="rl_ppftc", action_every=10)

(``gym.make("ppgeneric.envs:ppgeneric/FaultyArm-v0")`` imports the module itself.)
:func:`evaluate` runs a policy and the baselines on the same held-out cases, with the
metrics of a run. Observation, action and reward: :mod:`ppgeneric.envs.faulty_arm`;
docs/rl.md.
"""

from __future__ import annotations

import gymnasium as gym

from .evaluate import case_table, evaluate, summary_table
from .faulty_arm import ENV_ID, PAPER_FAULTS, PAPER_RANDOM, Case, FaultyArmEnv, RandomDraws, RewardWeights

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="ppgeneric.envs.faulty_arm:FaultyArmEnv")

__all__ = ["ENV_ID", "PAPER_FAULTS", "PAPER_RANDOM", "Case", "FaultyArmEnv", "RandomDraws", "RewardWeights", "case_table", "evaluate", "summary_table"]

"""SAC-R's environment: randomized frame-skipping, each action held for a number of steps drawn anew per decision."""

from stable_baselines3.common.vec_env import VecEnv

from sb3_srl.common.utils import check_positive_int
from sb3_srl.fas.sequence_wrapper import SequenceVecWrapper, uniform_steps


class RandomFrameSkip(SequenceVecWrapper):
    """
    Randomized frame-skipping (the paper's SAC-R baseline, its appendix A.12): every action the agent takes is held
    for k primitive steps, k drawn uniformly from 1..``max_steps`` per env and decision. SB3 SAC trained on it is
    SAC-R-J with J = ``max_steps``; the reward of a decision is the sum of its primitive rewards, as for SAC-J.
    Its arguments are plain numbers, so the RL Zoo's ``vec_env_wrapper`` can build it from a YAML file.

    :param venv: The vectorized environment (DummyVecEnv or SubprocVecEnv)
    :param max_steps: J, the largest number of primitive steps an action is held
    :param seed: Seed of the draws
    """

    def __init__(self, venv: VecEnv, max_steps: int, seed: int | None = None):
        check_positive_int("max_steps", max_steps)
        super().__init__(venv, mode="repeat", step_sampler=uniform_steps(1, int(max_steps)), seed=seed)

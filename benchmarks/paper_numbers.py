"""The paper's tasks: its budgets, env arguments and published FAS (5 seeds, mean; reference sections 6 and 8)."""

#: The paper's tasks in its order, with its training budget in primitive steps
PAPER_BUDGETS = {
    "Pendulum-v1": 30_000,
    "LunarLanderContinuous-v3": 500_000,
    "Hopper-v5": 1_000_000,
    "Walker2d-v5": 1_000_000,
    "Ant-v5": 5_000_000,
    "HalfCheetah-v5": 5_000_000,
    "Humanoid-v5": 10_000_000,
    "InvertedPendulum-v5": 1_000_000,
    "InvertedDoublePendulum-v5": 1_000_000,
    "Reacher-v5": 500_000,
    "Swimmer-v5": 1_000_000,
}
#: The env arguments of the paper's tasks where they differ from Gymnasium's defaults (Ant's 27-d observation)
PAPER_ENV_KWARGS = {"Ant-v5": {"include_cfrc_ext_in_observation": False}}


_SAC_J = {  # J = 1, 2, 4, 8, 16
    "Pendulum-v1": (0.44, 0.42, 0.50, 0.49, 0.33),
    "LunarLanderContinuous-v3": (0.18, 0.23, 0.33, 0.45, 0.56),
    "Hopper-v5": (0.05, 0.09, 0.14, 0.14, 0.26),
    "Walker2d-v5": (0.07, 0.08, 0.14, 0.23, 0.15),
    "Ant-v5": (-0.05, 0.11, 0.16, 0.16, 0.13),
    "HalfCheetah-v5": (0.01, 0.04, 0.03, 0.02, 0.01),
    "Humanoid-v5": (0.06, 0.06, 0.08, 0.17, 0.18),
    "InvertedPendulum-v5": (0.05, 0.07, 0.14, 0.31, 0.34),
    "InvertedDoublePendulum-v5": (0.02, 0.07, 0.09, 0.01, 0.01),
    "Reacher-v5": (0.72, 0.78, 0.84, 0.86, 0.87),
    "Swimmer-v5": (0.08, 0.28, 0.46, 0.53, 0.54),
}
_SRL_J = {  # J = 2, 4, 8, 16
    "Pendulum-v1": (0.49, 0.68, 0.78, 0.88),
    "LunarLanderContinuous-v3": (0.14, 0.52, 0.73, 0.84),
    "Hopper-v5": (0.10, 0.23, 0.42, 0.57),
    "Walker2d-v5": (0.12, 0.25, 0.28, 0.24),
    "Ant-v5": (0.04, 0.29, 0.45, 0.54),
    "HalfCheetah-v5": (0.06, 0.13, 0.22, 0.28),
    "Humanoid-v5": (0.07, 0.18, 0.37, 0.46),
    "InvertedPendulum-v5": (0.09, 0.16, 0.27, 0.44),
    "InvertedDoublePendulum-v5": (0.07, 0.13, 0.03, 0.02),
    "Reacher-v5": (0.90, 0.93, 0.95, 0.96),
    "Swimmer-v5": (0.32, 0.38, 0.31, 0.42),
}
#: Online planning with SRL's model (the paper does not say which J; listed at J = 16)
_PLANNING = {
    "LunarLanderContinuous-v3": 0.79,
    "Hopper-v5": 0.59,
    "Walker2d-v5": 0.20,
    "Ant-v5": 0.34,
    "HalfCheetah-v5": 0.19,
    "Humanoid-v5": 0.18,
    "InvertedPendulum-v5": 0.63,
    "InvertedDoublePendulum-v5": 0.10,
    "Reacher-v5": 0.95,
    "Swimmer-v5": 0.43,
}

PAPER_FAS: dict[str, dict[tuple[str, int], float]] = {}
for env_id, values in _SAC_J.items():
    PAPER_FAS.setdefault(env_id, {}).update({("sac", j): v for j, v in zip((1, 2, 4, 8, 16), values)})
for env_id, values in _SRL_J.items():
    PAPER_FAS[env_id].update({("srl", j): v for j, v in zip((2, 4, 8, 16), values)})
for env_id, value in _PLANNING.items():
    PAPER_FAS[env_id][("planning", 16)] = value

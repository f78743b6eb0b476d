"""SRL's Optuna search space for ``python -m rl_zoo3.train --algo srl -optimize``: SAC's space plus SRL's own."""

from typing import Any

import optuna
from rl_zoo3.hyperparams_opt import convert_offpolicy_params, sample_sac_params

SEQ_LENS = [2, 4, 8, 16]
POLICY_DELAYS = [1, 2, 4, 8]
DYNAMICS_NET_ARCHS = {"small": (256, 256), "big": (400, 300)}
SRL_KEYS = ("seq_len", "policy_delay", "dynamics_learning_rate", "dynamics_net_arch")


def convert_srl_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Raw Optuna parameters -> SRL keyword arguments (also used to load a finished trial).

    :param sampled_params: The trial's parameters
    :return: Keyword arguments for SRL
    """
    srl_params = {key: sampled_params[key] for key in SRL_KEYS if key in sampled_params}
    hyperparams = convert_offpolicy_params({k: v for k, v in sampled_params.items() if k not in SRL_KEYS})
    if "dynamics_net_arch" in srl_params:
        srl_params["dynamics_net_arch"] = DYNAMICS_NET_ARCHS[srl_params["dynamics_net_arch"]]
    return {**hyperparams, **srl_params}


def sample_srl_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for SRL hyperparameters: the zoo's SAC space, plus the sequence length, the policy delay and
    the dynamics model's learning rate and size.

    :param trial: The Optuna trial
    :param n_actions: Action dimension
    :param n_envs: Number of envs
    :param additional_args: The zoo's extra arguments
    :return: Keyword arguments for SRL
    """
    hyperparams = sample_sac_params(trial, n_actions, n_envs, additional_args)
    hyperparams["seq_len"] = trial.suggest_categorical("seq_len", SEQ_LENS)
    hyperparams["policy_delay"] = trial.suggest_categorical("policy_delay", POLICY_DELAYS)
    hyperparams["dynamics_learning_rate"] = trial.suggest_float("dynamics_learning_rate", 1e-4, 1e-3, log=True)
    arch = trial.suggest_categorical("dynamics_net_arch", list(DYNAMICS_NET_ARCHS))
    hyperparams["dynamics_net_arch"] = DYNAMICS_NET_ARCHS[arch]
    return hyperparams

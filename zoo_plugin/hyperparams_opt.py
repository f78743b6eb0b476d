"""
The Optuna search spaces of ``python -m rl_zoo3.train --algo {srl,temporl,gpm} -optimize``: SAC's space (the zoo's
``sample_sac_params``) plus each algorithm's own parameters.
"""

from typing import Any

import optuna
from rl_zoo3.hyperparams_opt import convert_offpolicy_params, sample_sac_params

SEQ_LENS = [2, 4, 8, 16]
POLICY_DELAYS = [1, 2, 4, 8]
DYNAMICS_NET_ARCHS = {"small": (256, 256), "big": (400, 300)}
SRL_KEYS = ("seq_len", "policy_delay", "dynamics_learning_rate", "dynamics_net_arch")
# TempoRL's longest repeat: the SRL paper's table A.13 uses 6 to 10
MAX_SKIPS = [2, 4, 6, 8, 10, 16]
# GPM's plan length: the authors' configurations use 3; every one of these admits the default target commitment 1.5
PLAN_LENGTHS = [2, 3, 4, 8]


def _convert(sampled_params: dict[str, Any], own_keys: tuple[str, ...]) -> dict[str, Any]:
    """:return: SAC's keyword arguments converted by the zoo's converter, the algorithm's own keys as sampled"""
    own = {key: sampled_params[key] for key in own_keys if key in sampled_params}
    return {**convert_offpolicy_params({k: v for k, v in sampled_params.items() if k not in own_keys}), **own}


def convert_srl_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Raw Optuna parameters -> SRL keyword arguments (also used to load a finished trial).

    :param sampled_params: The trial's parameters
    :return: Keyword arguments for SRL
    """
    hyperparams = _convert(sampled_params, SRL_KEYS)
    if "dynamics_net_arch" in hyperparams:
        hyperparams["dynamics_net_arch"] = DYNAMICS_NET_ARCHS[hyperparams["dynamics_net_arch"]]
    return hyperparams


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


def convert_temporl_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Raw Optuna parameters -> TempoRL keyword arguments (also used to load a finished trial).

    :param sampled_params: The trial's parameters
    :return: Keyword arguments for TempoRL
    """
    return _convert(sampled_params, ("max_skip",))


def sample_temporl_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for TempoRL hyperparameters: the zoo's SAC space plus the longest repeat (the repeat exploration stays
    the YAML's, the authors' 0.1).

    :param trial: The Optuna trial
    :param n_actions: Action dimension
    :param n_envs: Number of envs
    :param additional_args: The zoo's extra arguments
    :return: Keyword arguments for TempoRL
    """
    hyperparams = sample_sac_params(trial, n_actions, n_envs, additional_args)
    hyperparams["max_skip"] = trial.suggest_categorical("max_skip", MAX_SKIPS)
    return hyperparams


def convert_gpm_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Raw Optuna parameters -> GPM keyword arguments (also used to load a finished trial).

    :param sampled_params: The trial's parameters
    :return: Keyword arguments for GPM
    """
    return _convert(sampled_params, ("plan_length",))


def sample_gpm_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """
    Sampler for GPM hyperparameters: the zoo's SAC space plus the plan length (the target commitment stays the
    YAML's, 1.5 steps).

    :param trial: The Optuna trial
    :param n_actions: Action dimension
    :param n_envs: Number of envs
    :param additional_args: The zoo's extra arguments
    :return: Keyword arguments for GPM
    """
    hyperparams = sample_sac_params(trial, n_actions, n_envs, additional_args)
    hyperparams["plan_length"] = trial.suggest_categorical("plan_length", PLAN_LENGTHS)
    return hyperparams

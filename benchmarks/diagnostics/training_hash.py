"""
A short seeded run per algorithm, configuration and seed, and the SHA-256 of everything it trained (every network the
model saves, the policy's first, and its learned scalars: the entropy coefficient, GPM's switching epsilon): a change
that must not change training prints the same hashes before and after (run it on both commits). SRL's rows hash what
they always hashed (policy, dynamics model and its target, termination model, entropy coefficient), so they compare
with hashes recorded by earlier versions.

    python benchmarks/diagnostics/training_hash.py                   # every algorithm
    python benchmarks/diagnostics/training_hash.py --algos gpm temporl
"""

import argparse
import hashlib
from typing import Any

import torch as th

from sb3_srl import GPM, SRL, TempoRL

SMALL_SRL = dict(
    learning_starts=150,
    batch_size=64,
    policy_kwargs=dict(net_arch=dict(pi=[64], qf=[64, 64]), gru_hidden_size=64),
    dynamics_net_arch=(64, 64),
)
SMALL_SAC = dict(learning_starts=150, batch_size=64, policy_kwargs=dict(net_arch=[64, 64]))

#: (algorithm, its class, policy, env, its own arguments shown in the row, the run's size)
CONFIGS: list[tuple[str, Any, str, str, dict[str, Any], dict[str, Any]]] = [
    ("srl", SRL, "MlpSequencePolicy", "Pendulum-v1", {}, SMALL_SRL),
    ("srl", SRL, "MlpSequencePolicy", "Pendulum-v1", dict(termination_model=False), SMALL_SRL),
    ("srl", SRL, "MlpSequencePolicy", "InvertedPendulum-v5", dict(backprop_through_model=True), SMALL_SRL),
    ("srl", SRL, "MlpSequencePolicy", "Hopper-v5", dict(seq_len=8), SMALL_SRL),
    ("latent", SRL, "LatentMlpSequencePolicy", "Pendulum-v1", {}, SMALL_SRL),
    ("latent", SRL, "LatentMlpSequencePolicy", "Hopper-v5", dict(seq_len=8), SMALL_SRL),
    ("temporl", TempoRL, "MlpPolicy", "Pendulum-v1", dict(max_skip=4), SMALL_SAC),
    ("temporl", TempoRL, "MlpPolicy", "Hopper-v5", dict(max_skip=10), SMALL_SAC),
    ("gpm", GPM, "MlpPolicy", "Pendulum-v1", {}, SMALL_SAC),
    ("gpm", GPM, "MlpPolicy", "Hopper-v5", dict(plan_length=5), SMALL_SAC),
]
ALGOS = sorted({config[0] for config in CONFIGS})


def trained_digest(model: Any) -> str:
    """
    :param model: A trained model
    :return: The SHA-256 of its networks' weights (the policy first, then the others it saves, optimizers left out)
        and of its learned scalars, each by name
    """
    parameters = model.get_parameters()
    names = ["policy"] + [name for name in parameters if name != "policy" and not name.endswith("optimizer")]
    digest = hashlib.sha256()
    for name in names:
        for key, value in sorted(parameters[name].items()):
            digest.update(key.encode())
            digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    for name in model._get_torch_save_params()[1]:
        digest.update(getattr(model, name).detach().cpu().numpy().tobytes())
    return digest.hexdigest()[:16]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", choices=ALGOS, default=ALGOS, help="(default: all)")
    args = parser.parse_args()
    th.set_num_threads(1)
    for algo, cls, policy, env_id, kwargs, size in CONFIGS:
        if algo not in args.algos:
            continue
        for seed in (0, 1, 2):
            defaults = {"seq_len": 4} if cls is SRL else {}
            model = cls(policy, env_id, **{**defaults, **kwargs}, seed=seed, **size)
            model.learn(400)
            options = ", ".join(f"{k}={v}" for k, v in kwargs.items()) or "the default"
            print(f"{algo:8s} {env_id:20s} seed {seed} ({options}): {trained_digest(model)}", flush=True)


if __name__ == "__main__":
    main()

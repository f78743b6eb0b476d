"""
A short seeded SRL run per configuration and seed, and the SHA-256 of everything it trained (policy, dynamics
model and its target, termination model, entropy coefficient): a change that must not change training prints the
same hashes before and after (run it on both commits; on versions that still had the C++ training kernels it runs
their PyTorch path, ``training_kernels="torch"``).

    python benchmarks/diagnostics/training_hash.py
"""

import hashlib
import inspect

import torch as th

from sb3_srl import SRL

CONFIGS = [
    ("Pendulum-v1", {}),
    ("Pendulum-v1", dict(termination_model=False)),
    ("InvertedPendulum-v5", dict(backprop_through_model=True)),
    ("Hopper-v5", dict(seq_len=8)),
]


def main() -> None:
    th.set_num_threads(1)
    torch_path = {"training_kernels": "torch"} if "training_kernels" in inspect.signature(SRL).parameters else {}
    for env_id, kwargs in CONFIGS:
        for seed in (0, 1, 2):
            model = SRL(
                "MlpSequencePolicy",
                env_id,
                **{"seq_len": 4, **kwargs},
                learning_starts=150,
                batch_size=64,
                seed=seed,
                policy_kwargs=dict(net_arch=dict(pi=[64], qf=[64, 64]), gru_hidden_size=64),
                dynamics_net_arch=(64, 64),
                **torch_path,
            )
            model.learn(400)
            digest = hashlib.sha256()
            trainer = model.dynamics_trainer
            modules = [model.policy, trainer.dynamics, trainer.dynamics_target]
            if trainer.termination is not None:
                modules.append(trainer.termination)
            for module in modules:
                for name, value in sorted(module.state_dict().items()):
                    digest.update(name.encode())
                    digest.update(value.detach().cpu().contiguous().numpy().tobytes())
            digest.update(model.log_ent_coef.detach().numpy().tobytes())
            options = ", ".join(f"{k}={v}" for k, v in kwargs.items()) or "the default"
            print(f"{env_id:20s} seed {seed} ({options}): {digest.hexdigest()[:16]}", flush=True)


if __name__ == "__main__":
    main()

"""
Where SRL's training time goes: milliseconds per critic, model and actor update, against one SAC update;
the GRU rollout node against the plain ``nn.GRUCell`` loop it replaces; and the floor the matrix products
alone set: the FLOPs of one gradient step (counted by a torch dispatch mode, per input dtype) at the best
matrix-product rate measured on this machine in that dtype; last, the actor update's time by kind of work
(matrix products, the rollout node, ReLU passes, copies and casts, the rest)
and its products' GFLOP/s.

    python benchmarks/profile_step.py --threads 1 --seq-len 16
    python benchmarks/profile_step.py --threads 1 --seq-len 16 --precision bf16   # SRL and SAC in bf16
    python benchmarks/profile_step.py --threads 1 --seq-len 16 --precision bf16 --compile   # + torch.compile timings
"""

import argparse
import time

import torch as th
from malloc_tuning import malloc_setting
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode

#: The kinds of work a profiled call's self time is split into, by operator name (the rest is "other")
KINDS = {
    "matrix products": ("aten::mm", "aten::addmm", "aten::addmm_", "aten::bmm", "aten::baddbmm"),
    "rollout node (its Python, outside the products)": ("GRURolloutFunction", "GRURolloutFunctionBackward"),
    "ReLU forward and backward": ("aten::clamp_min", "aten::relu", "aten::relu_", "aten::threshold_backward"),
    "copies and casts": ("aten::copy_", "aten::_to_copy", "aten::cat", "aten::clone"),
}


def timeit(call, n: int = 10, rounds: int = 5) -> float:
    """Milliseconds per call: the best of ``rounds`` means over ``n`` calls (the least disturbed round, as timeit does)."""
    call()
    means = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(n):
            call()
        means.append((time.perf_counter() - start) / n * 1000)
    return min(means)


class MatmulCounter(TorchDispatchMode):
    """Counts the FLOPs of the matrix products that run under it, forward and backward (2 per multiply-add), by input dtype."""

    def __init__(self) -> None:
        super().__init__()
        self.flops: dict[th.dtype, int] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # type: ignore[no-untyped-def]
        # Every overload (out=, in-place addmm_ of the hand-written backward passes) of the products; autocast has
        # cast the inputs before they get here, so bf16 products are seen as such
        packet = func.overloadpacket
        if packet in (th.ops.aten.mm, th.ops.aten.bmm):
            a, b = args[0], args[1]
        elif packet in (th.ops.aten.addmm, th.ops.aten.addmm_, th.ops.aten.baddbmm, th.ops.aten.baddbmm_):
            a, b = args[1], args[2]
        else:
            return func(*args, **(kwargs or {}))
        flops = 2 * a.shape[:-1].numel() * a.shape[-1] * b.shape[-1]
        self.flops[a.dtype] = self.flops.get(a.dtype, 0) + flops
        return func(*args, **(kwargs or {}))


def matmul_gflop(call) -> dict[th.dtype, float]:
    """GFLOP of the matrix products (forward and backward) one call runs, by input dtype."""
    with MatmulCounter() as counter:
        call()
    return {dtype: flops / 1e9 for dtype, flops in counter.flops.items()}


def time_by_kind(call, n: int = 10) -> tuple[dict[str, float], float]:
    """
    :param call: What to time, called with no arguments
    :param n: Calls per measurement, profiled and not
    :return: Milliseconds of self time per call by kind of work (:data:`KINDS`, then "other"), under torch.profiler,
        and the milliseconds per call without it
    """
    plain_ms = timeit(call, n=n)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(n):
            call()
    kind_of = {name: kind for kind, names in KINDS.items() for name in names}
    times = dict.fromkeys([*KINDS, "other"], 0.0)
    for event in prof.key_averages():
        times[kind_of.get(event.key, "other")] += event.self_cpu_time_total / n / 1000
    return times, plain_ms


def matmul_rate(dtype: th.dtype) -> float:
    """Best GFLOP/s of this machine's matrix products in ``dtype`` at the shapes of the actor update (batch 256, width 256)."""
    rates = []
    for m, k, n in [(4096, 256, 256), (256, 256, 768), (768, 256, 256)]:
        a, b = th.randn(m, k, dtype=dtype), th.randn(k, n, dtype=dtype)
        rates.append(2 * m * k * n / timeit(lambda a=a, b=b: a @ b, n=20) / 1e6)
    return max(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seq-len", type=int, default=16)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--precision", choices=["fp32", "bf16"], default="fp32", help="of SRL and SAC (MixedPrecisionSAC)")
    parser.add_argument(
        "--compile", action="store_true", help="also time torch.compile (inductor) of the plain loop and of the actor loss"
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    from sb3_srl import SRL
    from sb3_srl.baselines import MixedPrecisionSAC

    model = SRL(
        "MlpSequencePolicy",
        args.env,
        seq_len=args.seq_len,
        learning_starts=300,
        seed=0,
        precision=args.precision,
    )
    model.learn(300)
    data = model.replay_buffer.sample(256)
    ent_coef = th.exp(model.log_ent_coef.detach())

    def critic_update() -> None:
        # train()'s critic update
        loss = model.critic_loss(data, ent_coef)
        model.critic.optimizer.zero_grad()
        loss.backward()
        model.critic.optimizer.step()

    def actor_update() -> None:
        # train()'s actor update: the actor, then the entropy coefficient
        model.actor.optimizer.zero_grad()
        loss, log_prob = model.actor_loss(data, ent_coef)
        loss.backward()
        model.actor.optimizer.step()
        ent_coef_loss = -(model.log_ent_coef * (log_prob.detach().mean(dim=1) + model.target_entropy)).mean()
        model.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        model.ent_coef_optimizer.step()

    def rollout_forward_backward() -> None:
        actions, log_prob = model._sample_sequences(data.observations, data.prev_actions, args.seq_len)
        (actions.sum() + log_prob.sum()).backward()

    def plain_rollout_loss() -> th.Tensor:
        # The loop the node replaces, in autograd (fp32): nn.GRUCell, the heads, the squashed-Gaussian log-prob
        actor = model.actor
        h, action, actions, log_probs = actor.encoder(data.observations), data.prev_actions, [], []
        for _ in range(args.seq_len):
            h = actor.gru(action, h)
            mean, log_std = actor.mu(h), actor.log_std(h).clamp(-20, 2)
            u = mean + log_std.exp() * th.randn_like(mean)
            action = th.tanh(u)
            log_probs.append(
                th.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(1) - th.log(1 - action**2 + 1e-6).sum(1)
            )
            actions.append(action)
        return th.stack(actions).sum() + th.stack(log_probs).sum()

    sac = MixedPrecisionSAC("MlpPolicy", args.env, learning_starts=300, seed=0, precision=args.precision)
    sac.learn(300)
    sac.policy.set_training_mode(True)
    print(
        f"torch threads {th.get_num_threads()}, {args.env}, batch 256, J={args.seq_len}, precision {model.precision}, "
        f"malloc: {malloc_setting()}"
    )
    print(f"SRL critic update      {timeit(critic_update):8.2f} ms")
    print(f"SRL model update       {timeit(lambda: model.dynamics_trainer.train_step(data)):8.2f} ms")
    print(f"SRL actor update       {timeit(actor_update):8.2f} ms (every policy_delay steps)")
    model.backprop_through_model = True
    through_ms = timeit(actor_update)
    print(f"  backprop_through_model {through_ms:6.2f} ms (the same update, differentiated through the model)")
    model.backprop_through_model = False
    print(f"  GRU rollout fwd+bwd  {timeit(rollout_forward_backward):8.2f} ms (the rollout node)")
    print(f"  plain GRUCell loop   {timeit(lambda: plain_rollout_loss().backward()):8.2f} ms (the same maths in autograd)")
    if args.compile:
        # Compiling takes a minute or two per function; timeit's first call does it
        compiled_loop = th.compile(plain_rollout_loss, dynamic=False)
        loop_ms = timeit(lambda: compiled_loop().backward())
        print(f"  compiled plain loop  {loop_ms:8.2f} ms (torch.compile: inductor fuses, AOTAutograd derives the backward)")
        model.actor_loss = th.compile(model.actor_loss, dynamic=False)  # type: ignore[method-assign]
        try:
            compiled_ms = timeit(actor_update)
        finally:
            del model.actor_loss  # back to the class's method
        print(f"  compiled actor loss  {compiled_ms:8.2f} ms (the actor update, torch.compile of SRL.actor_loss, node inside)")
    srl_ms = timeit(lambda: model.train(4, 256)) / 4
    sac_ms = timeit(lambda: sac.train(1, 256))
    print(f"SRL gradient step      {srl_ms:8.2f} ms (mean over policy_delay=4 steps)")
    print(f"SAC gradient step      {sac_ms:8.2f} ms")

    srl_gflop = {dtype: gflop / 4 for dtype, gflop in matmul_gflop(lambda: model.train(4, 256)).items()}
    sac_gflop = sum(matmul_gflop(lambda: sac.train(1, 256)).values())
    rates = {dtype: matmul_rate(dtype) for dtype in srl_gflop}
    floor_ms = sum(gflop / rates[dtype] for dtype, gflop in srl_gflop.items()) * 1000
    by_dtype = ", ".join(f"{gflop:.3f} in {str(dtype).removeprefix('torch.')}" for dtype, gflop in srl_gflop.items())
    total = sum(srl_gflop.values())
    print(f"\nMatrix products per gradient step: SRL {total:.3f} GFLOP ({by_dtype}), SAC {sac_gflop:.3f} GFLOP")
    for dtype, rate in rates.items():
        name = str(dtype).removeprefix("torch.")
        print(f"Best {name} matrix-product rate here {rate:8.1f} GFLOP/s ({th.get_num_threads()} thread(s))")
    print(f"SRL floor (products only, at those rates) {floor_ms:6.2f} ms per gradient step")
    print(f"Best SRL/SAC step-speed ratio with SAC as measured: {sac_ms / floor_ms:.2f} (measured: {sac_ms / srl_ms:.2f})")

    # What the actor update spends its time on, and how fast its products run against the best rate above
    times, plain_ms = time_by_kind(actor_update)
    actor_gflop = sum(matmul_gflop(actor_update).values())
    profiled_ms = sum(times.values())
    print(f"\nSRL actor update by kind of work (torch.profiler self time; {profiled_ms:.2f} ms profiled, {plain_ms:.2f} not)")
    for kind, ms in times.items():
        print(f"  {kind:44s} {ms:7.2f} ms {100 * ms / profiled_ms:5.1f}%")
    print(f"  its products: {actor_gflop:.3f} GFLOP at {actor_gflop / times['matrix products'] * 1000:.0f} GFLOP/s")


if __name__ == "__main__":
    main()

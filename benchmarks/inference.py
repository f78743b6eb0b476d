"""
Latency of the deployed actor at batch 1, one thread: per decision and per primitive action, for PyTorch
``predict_sequence``, the exported ONNX graph in onnxruntime and the TorchScript graph (K = J actions per
decision), beside SB3 SAC's per-step ``predict`` and its ONNX export (SB3's export recipe: the actor's
deterministic action). Untrained networks of the paper's sizes: latency does not depend on the weights.

    python benchmarks/inference.py --env Pendulum-v1 --js 4 16 30
"""

import argparse
import os
import sys
import tempfile

import numpy as np
import torch as th

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from throughput import _median_us as median_us


class SACActorGraph(th.nn.Module):
    """SB3's export recipe for SAC: the actor's deterministic action, rescaled to the bounds."""

    def __init__(self, sac):
        super().__init__()
        self.actor = sac.policy.actor
        self.register_buffer("low", th.as_tensor(sac.action_space.low))
        self.register_buffer("high", th.as_tensor(sac.action_space.high))

    def forward(self, observation: th.Tensor) -> th.Tensor:
        scaled = self.actor(observation, deterministic=True)
        return self.low + (scaled + 1) * (self.high - self.low) / 2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--js", type=int, nargs="+", default=[4, 16, 30])
    args = parser.parse_args()
    th.set_num_threads(1)
    import onnxruntime as ort
    from stable_baselines3 import SAC

    from sb3_srl import SRL
    from sb3_srl.export import OnnxSequenceActor, export_actor

    folder = tempfile.mkdtemp()
    rows = []
    sac = SAC("MlpPolicy", args.env, device="cpu", seed=0)
    obs = sac.observation_space.sample()[None].astype(np.float32)
    sac_path = os.path.join(folder, "sac.onnx")
    th.onnx.export(SACActorGraph(sac).eval(), (th.as_tensor(obs),), sac_path, input_names=["observation"], dynamo=False)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    sac_session = ort.InferenceSession(sac_path, options, providers=["CPUExecutionProvider"])
    rows.append(("SAC predict (PyTorch)", 1, median_us(lambda: sac.predict(obs, deterministic=True))))
    rows.append(("SAC actor (onnxruntime)", 1, median_us(lambda: sac_session.run(None, {"observation": obs}))))
    for j in args.js:
        srl = SRL("MlpSequencePolicy", args.env, seq_len=j, device="cpu", seed=0)
        onnx_path, ts_path = os.path.join(folder, f"srl{j}.onnx"), os.path.join(folder, f"srl{j}.pt")
        export_actor(srl, onnx_path)
        export_actor(srl, ts_path, fmt="torchscript")
        runner, script = OnnxSequenceActor(onnx_path), th.jit.load(ts_path)
        prev = th.zeros(1, *srl.action_space.shape)
        obs_tensor = th.as_tensor(obs)
        rows.append((f"SRL-{j} predict_sequence (PyTorch)", j, median_us(lambda srl=srl: srl.predict_sequence(obs))))
        rows.append((f"SRL-{j} exported (onnxruntime)", j, median_us(lambda runner=runner: runner(obs))))
        with th.no_grad():
            rows.append((f"SRL-{j} exported (TorchScript)", j, median_us(lambda s=script, o=obs_tensor, p=prev: s(o, p))))
    print(f"{args.env}, batch 1, 1 thread (torch and onnxruntime), median of 300 calls")
    print(f"{'':<38}{'us per decision':>16}{'us per action':>15}")
    for name, k, us in rows:
        print(f"{name:<38}{us:>16.1f}{us / k:>15.1f}")


if __name__ == "__main__":
    main()

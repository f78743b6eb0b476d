"""
``python -m sb3_srl.export MODEL.zip --out actor.onnx``: export a trained SRL model's actor alone.

The graph maps ``(observation, prev_action)`` to the decision's K actions in env units, shape
(batch, K, *action_shape), deterministic, K fixed (default: the model's seq_len), batch dynamic.
``--steps`` also writes the one-step graphs ``*_first`` and ``*_next`` for a controller that emits one
action per tick from the GRU state. Examples::

    python -m sb3_srl --save srl.zip && python -m sb3_srl.export srl.zip --out actor.onnx
    python -m sb3_srl.export srl.zip --out actor.pt --n-actions 30   # TorchScript, from the file name

K is at most 1024 (the graph holds one GRU step per action).
"""

import argparse
import os
import sys
import zipfile

from sb3_srl.common.utils import help_text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_srl.export", description=help_text(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("model", help="a saved SRL model (.zip)")
    parser.add_argument("--out", required=True, help="output file (actor.onnx, or actor.pt for TorchScript)")
    parser.add_argument("--n-actions", type=int, default=None, help="K, actions per call (default: the model's seq_len)")
    parser.add_argument(
        "--format",
        choices=["onnx", "torchscript"],
        default=None,
        help="default: from --out's name, onnx for .onnx and torchscript for any other",
    )
    parser.add_argument("--steps", action="store_true", help="also write the one-step graphs *_first and *_next")
    parser.add_argument("--vecnormalize", default=None, help="VecNormalize pickle the model was trained with, to bake in")
    args = parser.parse_args(argv)
    from sb3_srl import SRL
    from sb3_srl.export import export_actor
    from sb3_srl.export.exporter import check_export_args, resolve_format

    fmt = resolve_format(args.out, args.format)
    try:
        # The output and K first: nothing is loaded or traced for a command that cannot succeed
        check_export_args(args.out, args.n_actions, fmt, seq_len=1)
        if not os.path.exists(args.model):
            # "srl:PATH" is the FAS CLI's syntax; this CLI exports SRL models only and takes the path alone
            rest = args.model.partition(":")[2]
            hint = f" (give the path alone: {rest})" if os.path.isfile(rest) else ""
            raise FileNotFoundError(f"Model file {args.model!r} does not exist{hint}.")
        if not os.path.isfile(args.model) or not zipfile.is_zipfile(args.model):
            raise ValueError(f"{args.model} is not a saved model (.zip).")
        beside = [
            os.path.join(os.path.dirname(os.path.abspath(args.model)), *parts)
            for parts in (("vecnormalize.pkl",), (os.path.splitext(os.path.basename(args.model))[0], "vecnormalize.pkl"))
        ]
        found = [path for path in beside if os.path.isfile(path)]
        if found and args.vecnormalize is None:
            raise ValueError(
                f"{found[0]} lies beside the model: it was trained on normalised observations. Give --vecnormalize "
                f"{found[0]} to bake the statistics into the graph."
            )
        try:
            model = SRL.load(args.model, device="cpu")
        except ValueError:
            raise  # SRL.load's own message names the problem and the fix
        except Exception as error:
            raise ValueError(f"{args.model} is not an SRL model ({type(error).__name__}: {error}).") from error
        n_actions = model.seq_len if args.n_actions is None else args.n_actions
        if n_actions >= 100:
            print(f"Tracing the {n_actions}-action graph (one GRU step per action; this can take a while)...", flush=True)
        written = export_actor(model, args.out, args.n_actions, fmt, args.vecnormalize, args.steps)
    except (ValueError, TypeError, FileNotFoundError, ImportError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path} ({os.path.getsize(path) / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

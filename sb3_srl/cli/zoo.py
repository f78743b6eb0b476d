"""
``python -m sb3_srl.zoo train|enjoy [rl-zoo3 arguments]``: RL Zoo with SRL registered explicitly.

For setups where the automatic hook (``sb3_srl_zoo.pth``, see ``zoo_plugin``) is absent; with it,
``python -m rl_zoo3.train --algo srl ...`` works as is. Example::

    python -m sb3_srl.zoo train --algo srl --env Pendulum-v1
    python -m sb3_srl.zoo enjoy --algo srl --env Pendulum-v1 -f logs/ --no-render
"""

import sys

from sb3_srl.common.utils import help_text

COMMANDS = ("train", "enjoy")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        print(help_text(__doc__), file=sys.stderr)
        raise SystemExit(2)
    try:
        import rl_zoo3  # noqa: F401  (the hook's module imports it only when registering)

        from zoo_plugin.registration import register
    except ImportError as error:
        raise SystemExit(f"RL Zoo is not installed: pip install 'sb3-srl[zoo]' ({error})") from error
    register()
    command, rest = argv[0], argv[1:]
    sys.argv = [f"rl_zoo3.{command}", *rest]
    if command == "train":
        from rl_zoo3.train import train

        train()
    else:
        from rl_zoo3.enjoy import enjoy

        enjoy()


if __name__ == "__main__":
    main()

"""``python -m sb3_srl``: train SRL on an env and evaluate it (:mod:`sb3_srl.cli.train`)."""

import sys

from sb3_srl.cli.train import main

if __name__ == "__main__":
    sys.exit(main())

"""``python -m sb3_srl.export``: export a saved model's policy (:mod:`sb3_srl.cli.export`)."""

import sys

from sb3_srl.cli.export import main

if __name__ == "__main__":
    sys.exit(main())

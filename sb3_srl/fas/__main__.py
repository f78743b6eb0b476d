"""``python -m sb3_srl.fas``: the FAS CLI, which lives above the library (:mod:`sb3_srl.cli.fas`)."""

import sys

from sb3_srl.cli.fas import main

if __name__ == "__main__":
    sys.exit(main())

"""
Build the fused CPU training kernels ahead of time (``python -m sb3_srl.srl.kernels``), e.g. in a Docker image or
before a batch of runs, so that the first ``learn()`` does not: it prints where the build is cached.
"""

import argparse
import sys

from sb3_srl.srl.kernels.build import build_directory, is_built, load_kernels


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_srl.srl.kernels", description=__doc__)
    parser.add_argument("--verbose", action="store_true", help="print the compiler's output")
    args = parser.parse_args(argv)
    cached = is_built()
    try:
        load_kernels(verbose=args.verbose)
    except RuntimeError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(f"{'Loaded the cached' if cached else 'Built the'} fused CPU training kernels: {build_directory()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``python -m sb3_srl.zoo train|enjoy [rl-zoo3 arguments]``: RL Zoo with SRL registered (:mod:`sb3_srl.cli.zoo`)."""

from sb3_srl.cli.zoo import main

if __name__ == "__main__":
    main()

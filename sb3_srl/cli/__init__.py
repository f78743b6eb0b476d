"""
The command lines that load algorithms, above the libraries they use: ``python -m sb3_srl.fas`` (:mod:`.fas`) runs
here, so that :mod:`sb3_srl.fas`, the metric's library, imports no algorithm.
"""

"""
The command lines, above the libraries they use: ``python -m sb3_srl`` (:mod:`.train`), ``python -m sb3_srl.fas``
(:mod:`.fas`), ``python -m sb3_srl.export`` (:mod:`.export`) and ``python -m sb3_srl.zoo`` (:mod:`.zoo`) run here,
so that :mod:`sb3_srl.fas`, the metric's library, imports no algorithm.
"""

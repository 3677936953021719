"""The robust grid evaluation's layers below its shell (:mod:`expectjax.evaluate`):
:mod:`expectjax.evaluation.core`, the pure evaluator (jax only, no I/O), and
:mod:`expectjax.evaluation.runner`, the chunked runner (a Python loop over the core's chunk
programs, and the same slots on MuJoCo C)."""

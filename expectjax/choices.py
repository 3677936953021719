"""The value sets of the config keys that a JAX module acts on, in a module that imports nothing.

Each tuple belongs to the module that does the work with it (named beside it); it lives here so
that that module, ``expectjax.config`` and the algorithm registry (``expectjax.algos``, both
import-light: parsing a command line imports no flax) read the same tuple without the lower
module importing the upper one. The old names stay: ``config.INITS``, ``algos.BANDIT_RULES``,
``algos.SAC_LOG_PROB``, ``networks.INITS``, ``bandit.RULES``.
"""

from __future__ import annotations

__all__ = ["INITS", "BANDIT_RULES", "SAC_LOG_PROB"]

INITS = ("flax", "torch")  # init=: the initial layer weights (expectjax.networks.dense_kwargs)
BANDIT_RULES = ("paper", "top")  # bandit=: AutoExpectRL's bandit rule (expectjax.bandit.init)
SAC_LOG_PROB = ("sb3", "exact")  # sac_log_prob=: log pi's tanh correction (expectjax.algos.sac)

"""Exact tabular theory checks for expectile bootstrapping (NumPy/SciPy only).

See :mod:`expectjax.theory.tabular` for the expectile Bellman operators of the
paper's Sec. 3.1, the expectile uncertainty set of Sec. 2.3 as linear programs,
and the numerical verification of Theorems 3.1 and 3.2.
"""

from expectjax.theory.tabular import *  # noqa: F401,F403
from expectjax.theory.tabular import __all__  # noqa: F401

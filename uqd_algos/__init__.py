"""uqd_algos: reference UQD algorithms, the experiment runner and the ``uqd`` command.

Quick use::

    import jax, uqd_algos

    result = uqd_algos.run("archive-sampling", "arm-v0", sampling_size=4096, generations=100,
                           key=jax.random.key(0))
    result.final.corrected_qd_score, result.final.qd_score_loss

Public surface: :func:`run`, :class:`RunResult`, :class:`LogRow`, :func:`make_config`,
:func:`list_algorithms`, :func:`register`, :func:`runnable`, the protocol types
:class:`AlgorithmConfig`, :class:`Algorithm`, :class:`Budget`, :class:`Problem`,
:class:`Request`, the container :mod:`containers`, the algorithm modules :mod:`modules` and
their composition :mod:`compose`.
"""

from uqd_algos import compose, containers, modules
from uqd_algos.algorithms import ALGORITHMS, list_algorithms, make_config, register
from uqd_algos.core import (
    Algorithm,
    AlgorithmConfig,
    Budget,
    Problem,
    Request,
    check_int,
    runnable,
)
from uqd_algos.records import BudgetExceededError, LogRow, RunResult
from uqd_algos.runner import run

__all__ = [
    "ALGORITHMS",
    "Algorithm",
    "AlgorithmConfig",
    "Budget",
    "BudgetExceededError",
    "LogRow",
    "Problem",
    "Request",
    "RunResult",
    "check_int",
    "compose",
    "containers",
    "list_algorithms",
    "make_config",
    "modules",
    "register",
    "run",
    "runnable",
]

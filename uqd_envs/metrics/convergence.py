"""Time to convergence from a logged series (docs/methodology.md: Time to convergence).

The paper's definition: the first logged wall-clock time at which the **corrected** QD-Score
reaches 95% of its final value. Its resolution is the logging period. (The authors' code
thresholds the uncorrected QD-Score with a strict ``>``; we follow the paper.)
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["time_to_convergence"]


def time_to_convergence(times: Any, corrected_qd: Any, *, fraction: float = 0.95) -> float:
    """First logged time at which ``corrected_qd`` reaches ``fraction`` of its final value.

    The threshold is ``F - (1 - fraction) * |F|`` for the final value ``F``, which is
    ``fraction * F`` for the usual ``F > 0`` and stays below ``F`` when ``F <= 0``, so the last
    log point always qualifies.

    Args:
        times: ``(T,)`` non-decreasing wall-clock times of the log points (seconds).
        corrected_qd: ``(T,)`` corrected QD-Score at each log point.
        fraction: Fraction of the final value, in ``(0, 1]``.

    Returns:
        The time, in the unit of ``times``.

    Raises:
        ValueError: If the series are empty, of different lengths, not finite, ``times``
            decreases, or ``fraction`` is outside ``(0, 1]``.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(corrected_qd, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"times must be a non-empty 1-D series, got shape {times.shape}")
    if values.shape != times.shape:
        raise ValueError(
            f"corrected_qd must have the shape of times {times.shape}, got {values.shape}"
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(values))):
        raise ValueError("times and corrected_qd must be finite")
    if np.any(np.diff(times) < 0):
        raise ValueError("times must be non-decreasing")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    final = values[-1]
    threshold = final - (1.0 - fraction) * abs(final)
    return float(times[np.argmax(values >= threshold)])

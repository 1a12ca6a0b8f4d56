"""A run's clock: the algorithm's own seconds, and the compilation seconds apart.

See docs/methodology.md: Run loop and log points. The algorithm's time (``LogRow.time_s``)
counts neither metric computation nor XLA compilation; the paper's clock (``LogRow.wall_s``)
adds the compilation seconds of this process and, for a resumed run, those of the process it
began in.
"""

from __future__ import annotations

import dataclasses
import time

from uqd_algos.records import Checkpoint

__all__ = ["Clock", "Stopwatch"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Clock:
    """A run's seconds so far.

    Attributes:
        algorithm_s: The algorithm's own seconds (``LogRow.time_s``, ``Checkpoint.time_s``).
        compile_s: Seconds this process spent compiling the run's programs
            (``RunResult.compile_s``; 0 for a program compiled before).
        carried_compile_s: The compilation seconds of the process a resumed run began in.
    """

    algorithm_s: float = 0.0
    compile_s: float = 0.0
    carried_compile_s: float = 0.0

    @classmethod
    def resumed(cls, checkpoint: Checkpoint) -> Clock:
        """The clock of a checkpoint (its ``time_s``, and the compile seconds in its ``wall_s``)."""
        algorithm_s = float(checkpoint.time_s)
        carried = 0.0 if checkpoint.wall_s is None else float(checkpoint.wall_s) - algorithm_s
        return cls(algorithm_s=algorithm_s, carried_compile_s=carried)

    @property
    def wall_s(self) -> float:
        """The paper's clock: the algorithm's seconds with the compilation seconds so far."""
        return self.algorithm_s + self.compile_s + self.carried_compile_s

    def plus(self, algorithm_s: float, compile_s: float) -> Clock:
        """This clock after ``algorithm_s`` more seconds of the algorithm and ``compile_s``."""
        return dataclasses.replace(
            self, algorithm_s=self.algorithm_s + algorithm_s, compile_s=self.compile_s + compile_s
        )


class Stopwatch:
    """``with Stopwatch() as watch: ...``, then ``watch.seconds`` of the block (perf counter)."""

    seconds: float = 0.0

    def __enter__(self) -> Stopwatch:
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.seconds = time.perf_counter() - self._start

"""The modules every generational UQD algorithm is composed of (the Extract-QD view).

See docs/methodology.md: Composing an algorithm, and :mod:`uqd_algos.compose`.

| module | choices |
|---|---|
| :mod:`selection` | uniform filled cell, then its top slot or Deep-Grid's in-cell roulette |
| :mod:`variation` | Iso+LineDD, uniform random genotypes |
| :mod:`samples` | a fixed ``N`` per new solution, or PAS's floored median count |
| :mod:`extraction` | none, every slot, a rank-weighted share |
| :mod:`estimates` | the cumulative mean, a buffer of the last ``E`` samples |
| :mod:`insertion` | elitist, top-k depth, Deep-Grid's add-all, ME-LS's low spread |
"""

from uqd_algos.modules import estimates, extraction, insertion, samples, selection, variation

__all__ = ["estimates", "extraction", "insertion", "samples", "selection", "variation"]

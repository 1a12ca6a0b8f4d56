# configs/tradeoff.yaml at tiny scale, for a CPU: the same 9 tasks and 11 algorithm labels,
# 1 replication of 10 generations at S = 256 over 64 cells (so the Archive-sampling variants,
# C * D = 128, are defined), M = 8 re-evaluations: 84 runs (the 15 preference runs of the three
# tasks without a preference are skipped).
#   uqd sweep configs/tradeoff-smoke.yaml --out results/tradeoff-smoke --workers 2
#   uqd report results/tradeoff-smoke --out report/tradeoff-smoke
name: tradeoff-smoke
replications: 1
sampling_sizes: [256]
generations: 10
log_every: 5
num_reevals: 8
num_cells: 64
tasks:
  direct-no-trade-off-v0: {}
  direct-linear-trade-off-v0: {}
  direct-avoidable-peak-v0: {}
  direct-unavoidable-peak-v0: {}
  direct-deceptive-v0: {}
  sphere-v0: {}
  rastrigin-v0: {}
  arm-two-var-v0: {}
  arm-fitprop-desc-v0: {}
algorithms:
  - map-elites
  - map-elites-sampling            # N = 32
  - map-elites-sampling-reprod     # N = 32
  - map-elites-weighted            # N = 32
  - map-elites-delta               # N = 32
  - archive-sampling-reprod        # D = 2, N = 2
  - archive-sampling-weighted      # D = 2, N = 2
  - archive-sampling-delta         # D = 2, N = 2
  - {name: mome-r, label: mome-r}                                      # P = 50, N = 32
  - {name: mome-r, label: mome-r-fit, params: {projection: fitness}}
  - {name: mome-r, label: mome-r-reprod, params: {projection: reproducibility}}

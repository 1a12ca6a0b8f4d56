# Extract-MAP-Elites against the paper's re-evaluating algorithms on the noisy Arm at the
# paper's sampling size 4096 and 1024 cells (Archive-sampling and PAS are defined there), with
# MAP-Elites as the uncorrected baseline and ME-LS beside ME-sampling (both N = 32).
# 3 replications of 150 generations; M = 512 re-evaluations for the final corrected metrics.
#   uqd sweep configs/extract-qd.yaml --out results/extract-qd --workers 2
#   uqd report results/extract-qd --out report/extract-qd
name: extract-qd
replications: 3
sampling_sizes: [4096]
log_every: 50
num_reevals: 512
num_cells: 1024
tasks:
  arm-v0: {generations: 150}
algorithms:
  - map-elites
  - map-elites-sampling
  - archive-sampling
  - parallel-adaptive-sampling
  - extract-map-elites
  - map-elites-low-spread

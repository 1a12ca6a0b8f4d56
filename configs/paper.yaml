# The paper's comparison (docs/methodology.md: The paper's grid): 7 algorithms x 4 sampling sizes
# x 4 tasks x 10
# replications, corrected metrics (M = 512, median) every 50 generations and at the end, 1024
# CVT cells. Archive-sampling and PAS are undefined for S <= C * D = 2048 and are skipped there
# (the paper counts them nominally). A GPU or cluster job:
#   uqd sweep configs/paper.yaml --out results/paper --executor ray
name: paper
replications: 10
sampling_sizes: [256, 1024, 4096, 16384]
log_every: 50
num_reevals: 512
num_cells: 1024
tasks:
  arm-v0: {generations: 2000}
  hexapod-v0: {generations: 3000}
  walker-v0: {generations: 2000}
  ant-v0: {generations: 3000}
algorithms:
  - map-elites
  - map-elites-random
  - map-elites-sampling          # N = 32
  - deep-grid                    # D = 32
  - deep-grid-sampling           # N = 8, D = 32
  - archive-sampling             # D = 2
  - parallel-adaptive-sampling   # D = 2

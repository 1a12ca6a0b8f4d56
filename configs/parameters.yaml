# The parameter study of the paper's Appendix C (docs/methodology.md: Experimental protocol and
# statistics): 5 replications per setting, every
# task and sampling size, one variant per grid value. The chosen values (bold in the paper) are
# ME-sampling N = 32, Deep-Grid D = 32, DG-sampling N = 8 (D = 32), Archive-sampling D = 2 and
# PAS D = 2. A GPU or cluster job:
#   uqd sweep configs/parameters.yaml --out results/parameters --executor ray
name: parameters
replications: 5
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
  - {name: map-elites-sampling, grid: {num_samples: [32, 64, 128, 256]}}
  - {name: deep-grid, grid: {depth: [32, 64, 128]}}
  - {name: deep-grid-sampling, params: {depth: 32}, grid: {num_samples: [8, 32, 64]}}
  - {name: archive-sampling, grid: {depth: [1, 2, 4]}}
  - {name: parallel-adaptive-sampling, grid: {depth: [1, 2, 4]}}

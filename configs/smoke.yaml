# The paper's grid (configs/paper.yaml) at tiny scale, for a CPU: the same 4 tasks,
# 7 algorithms with their paper parameters and 4 sampling sizes in the paper's ratio to the
# number of cells (S / C = 1/4, 1, 4, 16, with C = 128, so Archive-sampling and PAS are again
# defined at the two largest sizes only), 1 replication, a few generations, 5-step episodes and
# M = 8 re-evaluations. 96 runs; measured 10.5 minutes on a 2-core CPU with --workers 2 and an
# empty compilation cache: 569 of its ~1260 worker-seconds compile the runs' stages
# (RunResult.compile_s), 70 s run the algorithms, the rest starts the workers and compiles and
# computes the metrics.
#   uqd sweep configs/smoke.yaml --out results/smoke --workers 2 && uqd report results/smoke --out report
name: smoke
replications: 1
sampling_sizes: [32, 128, 512, 2048]
log_every: 2
num_reevals: 8
num_cells: 128
tasks:
  arm-v0: {generations: 6}
  hexapod-v0: {generations: 2, options: {episode_length: 5}}
  walker-v0: {generations: 2, options: {episode_length: 5}}
  ant-v0: {generations: 2, options: {episode_length: 5}}
algorithms:
  - map-elites
  - map-elites-random
  - map-elites-sampling
  - deep-grid
  - deep-grid-sampling
  - archive-sampling
  - parallel-adaptive-sampling

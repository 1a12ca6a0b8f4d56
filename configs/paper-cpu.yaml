# The paper's grid (configs/paper.yaml) at the scale of one 2-core CPU overnight: the same 4
# tasks, 7 algorithms with their paper parameters and 4 sampling sizes in the paper's ratio to
# the number of cells (S / C = 1/4, 1, 4, 16, with C = 128: Archive-sampling and PAS are again
# defined at the two largest sizes only), 3 replications, M = 32 re-evaluations, 288 runs. The
# physics tasks run on the MuJoCo backend (MuJoCo C on the host, one thread per run: the fast
# backend on a CPU, see docs/methodology.md "Choosing a backend"), 50 generations of 100-step
# episodes (0.8 s of the Walker's time, 2 s of the Hexapod's, 5 s of the Ant's).
# Estimated 7 hours with --workers 2 on a 2-core CPU, from measured rates: each physics task is
# about 3.75 M evaluations (936,000 per replication in the generations, up to 295,000 in the
# re-evaluations), at 359 (Walker) and 377 (Ant) evaluations/s per thread for evolved
# policies (benchmarks/bench_backends.py: MAP-Elites at S = 1024 on MuJoCo C, 1 thread, 100
# steps) and 147 for the Hexapod (benchmarks/results/bench_mujoco.md), 49,000 core-seconds in
# all with about 12 s per run of starting and compiling (configs/smoke.yaml's measured
# overhead); the Arm's runs take seconds each. A timed slice, the physics tasks' MAP-Elites
# and Archive-sampling runs at S = 512 (6 of the 288 runs, --workers 2), took 5.6 min against
# the 8.4 min this estimate gives them (hexapod 161 s a run, walker 85 s, ant 75 s): 50
# generations leave the policies close to random, which fall (and stop) earlier than the evolved
# ones the rates were measured on, and Archive-sampling uses less than S while its archive
# fills. So 7 hours is an upper bound: at the slice's ratio the grid takes about 5.
#   uqd sweep configs/paper-cpu.yaml --out results/paper-cpu --workers 2
#   uqd report results/paper-cpu --out results/paper-cpu-report
name: paper-cpu
replications: 3
sampling_sizes: [32, 128, 512, 2048]
log_every: 25
num_reevals: 32
num_cells: 128
tasks:
  arm-v0: {generations: 500}
  hexapod-v0:
    generations: 50
    options: {backend: mujoco, threads: 1, episode_length: 100}
  walker-v0:
    generations: 50
    options: {backend: mujoco, threads: 1, episode_length: 100}
  ant-v0:
    generations: 50
    options: {backend: mujoco, threads: 1, episode_length: 100}
algorithms:
  - map-elites
  - map-elites-random
  - map-elites-sampling          # N = 32
  - deep-grid                    # D = 32
  - deep-grid-sampling           # N = 8, D = 32
  - archive-sampling             # D = 2
  - parallel-adaptive-sampling   # D = 2

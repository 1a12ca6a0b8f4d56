# The performance-reproducibility comparison (docs/methodology.md: Performance and
# reproducibility; MOME-R): the trade-off tasks whose true outcome is known (the five
# direct-mapping tasks, the noisy Sphere and Rastrigin, the two Arm variance tasks) with their
# declared preferences (delta_f, delta_r), and the algorithms that take one against MAP-Elites
# and MAP-Elites-sampling. MOME-R's three final archives are three labels. Skipped: the
# Archive-sampling variants for S <= C * D = 2048 (undefined), and the Weighted, Delta and
# MOME-R (preference) labels on the tasks that declare no preference (no trade-off, Sphere,
# Rastrigin).
# 10 replications, M = 512 re-evaluations. A GPU or cluster job:
#   uqd sweep configs/tradeoff.yaml --out results/tradeoff --executor ray
#   uqd report results/tradeoff --out report/tradeoff
name: tradeoff
replications: 10
sampling_sizes: [1024, 4096]
generations: 1000
log_every: 100
num_reevals: 512
num_cells: 1024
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

# The averaged recipe (results/factors/table1-coarse-near-average.yaml) with the window the validation targets chose
# in results/coarse-near-windows-5e4 (10000 iterations), for Table I and Table III. Compared beside it at the end
# (actor_average_candidates), on the validation and the held-out targets: the exponential windows either side, and
# plain means over the run's last N iterations (uniform:N), which, unlike an exponential average, keep none of the
# early weights (the 20000-iteration one still holds e^(-50000/20000) ≈ 8 % of the untrained actor).
scaling: coarse
start: near
actor_average_iterations: 10000
actor_average_candidates: [2500, 5000, 20000, uniform:10000, uniform:20000, uniform:30000, uniform:40000]

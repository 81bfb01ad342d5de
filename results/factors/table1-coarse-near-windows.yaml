# results/factors/table1-coarse-near-average.yaml, with four more averaging windows kept beside the evaluated one
# and compared at the end on the held-out and on validation targets (actor_average_candidates, validation_seed:
# learn/config.py). Training, the evaluated actor (2500 iterations) and the exported file are coarse-near-average's,
# seed for seed; the runs add what each window would have given. Why: results/factors/README.md, "Averaged actor".
scaling: coarse
start: near
actor_average_iterations: 2500
actor_average_candidates: [1000, 5000, 10000, 20000]

# The averaged recipe (results/factors/table1-coarse-near-average.yaml) with the window the validation targets chose
# in results/coarse-near-windows-5e4 (10000 iterations), for Table I and Table III; the windows either side are kept
# and compared at the end (actor_average_candidates), so each algorithm's figures at them are measured too.
scaling: coarse
start: near
actor_average_iterations: 10000
actor_average_candidates: [2500, 20000]

# results/factors/table1-coarse-near-average.yaml with 2 gradient steps per iteration, run for 2.5e4 iterations
# (`--iterations 25000`): the paper's 5e4 gradient steps (SPEC §4's "iterations") from half its 1e6 environment
# steps, so within the paper's budget on both counts. The average spans the same 2500 gradient steps (1250
# iterations of two). A probe: results/factors/README.md, "Averaged actor".
scaling: coarse
start: near
grad_steps_per_iter: 2
actor_average_iterations: 1250

# results/factors/table1-coarse-near.yaml with 2 gradient steps per iteration: at the paper's 5e4 iterations that
# is the same 1e6 environment steps and twice the gradient steps (the factor study's lever at 1e4).
scaling: coarse
start: near
grad_steps_per_iter: 2

# The factor study's one winner at 1e4 iterations (results/factors/README.md): the paper's observation
# scaling, every other key at its default. At 5e4 iterations (seed 0) it fell behind the default precision
# scaling (87.0 / 94.9 mm against 58.5 / 69.7), so the Table I grid runs with the defaults.
scaling: paper

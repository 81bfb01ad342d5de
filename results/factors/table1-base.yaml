# Base settings of the Table I grid at 5e4 iterations (issue 14 item 3), chosen by the factor study
# (results/factors/README.md): the paper's observation scaling, every other key at its default.
scaling: paper

# The centimetre observation scaling (task inputs clipped at gains 10 and 100, not 100 and 1000), every other key at
# its default: the 5e4 check of results/factors/README.md ("The floor at 5e4").
scaling: centimetre

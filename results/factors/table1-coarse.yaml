# The coarse observation scaling (task inputs clipped at gains 3 and 30), every other key at its default:
# the next step after results/centimetre-5e4 (results/factors/README.md, "The floor at 5e4").
scaling: coarse

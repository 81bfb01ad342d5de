# results/factors/table1-coarse-near.yaml, evaluated and exported as the moving average of the online actor's
# weights over about 2500 iterations (learn.config: actor_average_iterations); training is unchanged. Why and how
# 2500 was chosen: results/factors/README.md, "Averaged actor".
scaling: coarse
start: near
actor_average_iterations: 2500

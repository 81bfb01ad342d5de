# results/factors/table1-coarse-near-window10k.yaml with minibatches of 1024 instead of GOPS's 256 (the paper gives
# no batch size): the same 5e4 gradient steps and 1e6 environment steps, each gradient from 4x the samples, about
# twice the compute per run on this CPU. A probe at 2 seeds (0, 1): taken to 5 seeds only if both seeds' held-out
# ε_current are below the same seeds' at batch 256 (10.5 and 9.3 mm); the window stays the chosen 10000.
scaling: coarse
start: near
batch_size: 1024
actor_average_iterations: 10000
actor_average_candidates: [2500, 5000, 20000]

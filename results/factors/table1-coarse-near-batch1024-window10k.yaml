# results/factors/table1-coarse-near-window10k.yaml with minibatches of 1024 instead of GOPS's 256 (the paper gives
# no batch size): the same 5e4 gradient steps and 1e6 environment steps, each gradient from 4x the samples, about
# twice the compute per run on this CPU. A probe at 2 seeds (0, 1): taken to 5 seeds only if both seeds' held-out
# ε_current are below the same seeds' at batch 256 (10.5 and 9.3 mm); the window stays the chosen 10000.
# 2026-12-24, before seeds 2-4 were run: taken to 5 seeds although the 2-seed rule above was missed (by 0.1 mm on
# s0), because batch 1024 is the one lever seen that lowers both errors; the deviation is stated here and on the
# page. The 5-seed test is the must-show as written: mean held-out ε_current <= 10 mm and ε_preview <= 15 mm over
# seeds 0-4, at the 10000 window (no other window is looked at for the claim). Pass: batch 1024 becomes Table I's
# recipe and SAC, TD3, DDPG are run at it too. Fail: batch 256 stays the recipe, and the result is reported.
scaling: coarse
start: near
batch_size: 1024
actor_average_iterations: 10000
actor_average_candidates: [2500, 5000, 20000]

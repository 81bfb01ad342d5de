# A confirmation, written 2026-12-24 before any of its runs: the chosen recipe (table1-coarse-near-window10k.yaml,
# batch 256) with the actor averaged over about 20000 iterations instead of 10000, on fresh seeds 5-9.
# Why 20000, and why fresh seeds: on seeds 0-4 the validation rule (smallest ε_current + ε_preview) chose 10000 in a
# tie with 20000 (to a few hundredths), while ε_current fell with the window on both target sets, up to the longest
# tried (held-out 10.31 -> 9.90 mm), and on the four batch-1024 seeds run so far as well (their 20000 candidate:
# 8.9, 7.8, 9.3, 9.3 mm). That was seen on seeds 0-4's held-out figures, so it cannot be claimed on them: the claim
# rests on seeds these runs have not touched.
# The test, fixed here: the must-show as written, mean held-out ε_current <= 10 mm and ε_preview <= 15 mm over seeds
# 5-9 (`boomd sweep table1 --algos dsac-t --first-seed 5 --seeds 5`), at this window; no other window counts. The
# other windows are kept beside it (actor_average_candidates) and reported, not chosen from.
# Pass: 20000 becomes the recipe's window; Table I and Table III at 20000 on seeds 0-4 come from those runs' own
# 20000 candidates (already evaluated on the same targets), said to have been chosen after seeing them.
# Fail: 10000 stays, and the result is reported. This is the issue's second 5-seed test of a changed recipe (the
# first: batch 1024 at the 10000 window); both are reported.
scaling: coarse
start: near
actor_average_iterations: 20000
actor_average_candidates: [2500, 5000, 10000]

# results/factors/table1-coarse-near.yaml with DSAC-T's target entropy at -16 (2 * -dim(a); DSAC-T's and GOPS's
# default is -dim(a) = -8): a narrower exploration noise near the hole.
scaling: coarse
start: near
target_entropy: -16

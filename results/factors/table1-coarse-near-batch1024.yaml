# results/factors/table1-coarse-near.yaml with minibatches of 1024 instead of GOPS's 256 (the paper gives no batch
# size): the same 5e4 gradient steps and 1e6 environment steps, each gradient from 4x the samples (a probe).
scaling: coarse
start: near
batch_size: 1024

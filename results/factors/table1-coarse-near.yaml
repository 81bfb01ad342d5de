# The coarse observation scaling and "near" training starts (boomd.task.STARTS: half as mixed, half just off a
# posture that reaches the target), every other key at its default. The evaluation still starts from home.
scaling: coarse
start: near

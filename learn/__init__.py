"""Policy learning (torch lives only in this package): replay, networks, one training loop,
one file per algorithm under learn/algos/, the sweep."""

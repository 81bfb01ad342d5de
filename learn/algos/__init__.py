"""The algorithms, one file each. ALGOS maps the CLI name to the module that defines `Algo`;
add a line here (and nothing else) to register another one."""

from __future__ import annotations

import importlib

ALGOS = {
    "dsac-t": "learn.algos.dsac_t",
    "sac": "learn.algos.sac",
    "td3": "learn.algos.td3",
    "ddpg": "learn.algos.ddpg",
}


def make_agent(name: str, obs_dim: int, act_dim: int, cfg, device: str = "cpu"):
    if name not in ALGOS:
        raise KeyError(f"unknown algorithm {name!r}; choose from {', '.join(ALGOS)}")
    return importlib.import_module(ALGOS[name]).Algo(obs_dim, act_dim, cfg, device)

"""The figures the paper reports, the one copy in code (Yan, Xu, Gao, Ma, Li and Duan, *Integrated
Drill Boom Hole-Seeking Control via Reinforcement Learning*; docs/specification.md §11).

Only what the project compares against: tables and benchmarks print these beside their own
measurements, never in their place. No torch, no MuJoCo: the daemon's benchmarks read it too."""

from __future__ import annotations

# Table I: (mean, spread) over five seeds as the paper prints them; errors in mm.
TABLE1 = {
    "dsac-t": {"return": (-130.237, 22.083), "current_mm": (4.291, 1.882), "preview_mm": (6.263, 2.588)},
    "sac": {"return": (-328.303, 88.394), "current_mm": (31.530, 14.999), "preview_mm": (33.948, 12.892)},
    "td3": {"return": (-885.038, 149.365), "current_mm": (33.774, 17.127), "preview_mm": (40.557, 12.399)},
    "ddpg": {"return": (-1057.722, 372.203), "current_mm": (35.937, 18.997), "preview_mm": (54.441, 18.330)},
}
# Table III's ablation: the % change of (ε_current, ε_preview).
ABLATION = {"preview vs non-preview (DH)": (-22.0, -69.7), "DH vs Cartesian (preview)": (-53.1, -58.8)}
# Table II: steps per hole, (mean, spread): the integrated (DSAC) policy and the hierarchical baseline.
TABLE2_STEPS = {"integrated": (299.6, 7.4), "hierarchical": (1708.2, 37.0)}
DECISION_MS = 0.318  # the policy's decision time per step


def figure(mean_spread: tuple[float, float], decimals: int) -> str:
    """A paper figure as "mean ± spread" at `decimals` places, with a typographic minus."""
    mean, spread = mean_spread
    return f"{mean:.{decimals}f} ± {spread:.{decimals}f}".replace("-", "−")

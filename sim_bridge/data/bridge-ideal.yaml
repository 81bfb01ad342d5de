# Ideal actuators, for comparison runs: the valves pass the set-point at once and exactly (no
# dead time, deadband, gain error or lag) and the encoders have no noise. Everything else (CAN,
# the DBC's quantisation, the daemon, its limit layer, the physics) is as in bridge.yaml.
seed: 0
physics: {rate_hz: 500, gravity: true}
valve: {deadband_fraction: 0.0, deadband_spread: 0.0, lag_s: 0.0, gain_error: 0.0, dead_time_s: 0.0, saturation_fraction: 1.0}
encoder: {period_s: 0.01, revolute_counts_per_turn: 262144, linear_resolution_mm: 0.05, noise_counts: 0}
node: {comm_lost_timeout_s: 0.3}

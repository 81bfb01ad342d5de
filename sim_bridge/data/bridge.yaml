# The sim bridge's parameters (SPEC §9): the MuJoCo boom, each joint node's valve driver and
# encoder, and the node's comm-lost stop. Units: s, Hz, rad or mm as the joint has them.
boom: null                  # boom model YAML; null: the packaged boomd/data/boom.yaml
seed: 0                     # draws the per-joint gains and deadbands and the encoder noise
time_scale: 1.0             # simulated seconds per wall second; the daemon must run the same
physics:
  rate_hz: 500              # ≥ 500 Hz, a multiple of 100 Hz
  gravity: true
valve:
  deadband_fraction: 0.02   # residual deadband: |command| below 2 % of a_max gives no flow
  deadband_spread: 0.25     # ... each joint's drawn once per run in 2 % · (1 ± 0.25)
  lag_s: 0.15               # first-order lag of spool and cylinder
  gain_error: 0.05          # each joint's flow gain is drawn once in 1 ± 0.05
  dead_time_s: 0.02         # frame arrival → spool starts to move
  saturation_fraction: 1.0  # flow saturates at a_max
encoder:
  period_s: 0.01            # one feedback frame per joint every 10 ms
  revolute_counts_per_turn: 262144   # 2^18 counts per turn (SPEC §6)
  linear_resolution_mm: 0.05
  noise_counts: 1           # ± one count of noise
node:
  comm_lost_timeout_s: 0.3  # no valid command for this long: stop, report comm-lost, wait for enable 0 → 1
start_q: null               # boomd units (rad, mm); null: home
bus:                        # python-can's own arguments; `boomd sim --bus` overrides
  interface: virtual
  channel: boomd

# The packaged daemon config of version 1 (git show 8d76406:boomd/data/boomd.yaml), for tests/test_config_version.py.
# boomd daemon configuration (the packaged default; `boomd config show` prints it).
# Relative paths of model/plan/controller files are taken from this file's folder;
# logging.dir from the current working directory.

# The CAN bus, in python-can's own arguments (`can.Bus(**bus)`; `options` passes
# interface-specific ones). On the machine: {interface: socketcan, channel: can0}.
bus:
  interface: virtual
  channel: boomd
  receive_own_messages: false

model: null            # boom model YAML; null = the packaged boomd/data/boom.yaml
plan: null             # drill plan YAML; null = the packaged default plan
controller: policy:default   # the shipped policy; or resolved-rate | ik-synchronized | policy:PATH

limits:
  rate_scale: 1.0             # fraction of each joint's a_max the daemon may command
  ramp_time_s: 0.5            # slew limit: 0 → a_max in this time
  valve_lag_s: 0.15           # first-order valve lag assumed by position braking
  dead_time_s: 0.03           # node dead time + feedback age assumed by braking
  gain_margin: 0.05           # worst-case valve gain error assumed by braking
  position_margin_deg: 0.5    # braking stops revolute joints this far inside their range
  position_margin_mm: 5.0     # ... and prismatic joints

feedback:
  max_age_ms: 50              # last valid frame older than this → FAULT (stale/silent)
  max_bad_in_row: 3           # consecutive bad CRC / counter frames of one joint → FAULT
  counter_max_delta: 3        # alive counter may advance by 1…this between frames
  range_margin_deg: 2.0       # position outside range ± margin → FAULT
  range_margin_mm: 20.0
  jump_factor: 3.0            # a jump larger than factor·a_max·Δt + jump_counts counts → FAULT
  jump_counts: 4
  stale_position_ms: 300      # encoder unchanged this long while commanded to move → FAULT
  stale_position_counts: 3    # ... "unchanged" = within this many encoder counts (noise is ±1)
  stale_rate_fraction: 0.25   # ... "commanded to move" = |rate| ≥ this fraction of a_max
  comm_lost_grace_cycles: 3   # a node may report comm-lost this many cycles after enable

alignment:
  tol_mm: 10.0                # collar and toe errors both within this → aligned
  hold_cycles: 5              # ... for this many cycles → ALIGNED
  still_fraction: 0.05        # ... while every sent rate is below this fraction of a_max (settled)

timing:
  rate_hz: 10.0
  time_scale: 1.0             # > 1 runs faster than real time (tests, sim bridge)
  sched_fifo: false           # SCHED_FIFO when permitted (CAP_SYS_NICE)
  sched_priority: 50
  status_every_cycles: 1      # status heartbeat period

logging:
  enabled: true
  dir: boomd-logs
  rotate_mb: 256.0
  rotate_s: 3600.0
  chunk_kb: 64
  flush_interval_s: 0.5       # finish a chunk at least this often (SIGKILL loses at most this)
  raw_frames: true            # log every CAN frame in and out
  transforms: true            # foxglove.FrameTransforms for the 3-D panel

systemd:
  notify: true                # READY/WATCHDOG/STATUS over $NOTIFY_SOCKET when it is set

# boomd daemon configuration (the packaged default; `boomd config show` prints it).
# Relative paths of model/plan/controller files are taken from this file's folder;
# logging.dir from the current working directory.

version: 3             # the layout of these keys (boomd.config.CONFIG_VERSION); an older file is refused
                       # with one message naming what changed since (boomd.config.CONFIG_CHANGES)

# The CAN bus, in python-can's own arguments (`can.Bus(**bus)`; `options` passes
# interface-specific ones). On the machine: {interface: socketcan, channel: can0}.
bus:
  interface: virtual
  channel: boomd
  receive_own_messages: false

model: null            # boom model YAML; null = the packaged boomd/data/boom.yaml
plan: null             # drill plan YAML; null = the packaged default plan
controller: policy:default   # the shipped policy; or resolved-rate | ik-synchronized | policy:PATH
# Where the boom base sits in the tunnel's frame (surveyed when the rig parks at a face), for plans
# with `frame: tunnel`: {x_mm, y_mm, z_mm, yaw_deg, pitch_deg, roll_deg}, p_tunnel = position +
# Rz(yaw) Ry(pitch) Rx(roll) p_base. null: plans must be in the boom base frame.
rig_pose: null

limits:
  rate_scale: 1.0             # fraction of each joint's a_max the daemon may command
  ramp_time_s: 0.5            # slew limit: 0 → a_max in this time
  position_margin_deg: 0.5    # braking stops revolute joints this far inside their range
  position_margin_mm: 5.0     # ... and prismatic joints
  slew: per_joint             # per_joint: each joint's change clipped alone; direction: the whole change scaled together

# What the daemon assumes of the joint nodes' valves (the names of the bridge's `valve:` section).
# Braking uses lag, dead time + feedback age and gain error; compensation the deadband calibration.
# A HIL session warns when these assume less than the bridge it runs against.
actuator:
  lag_s: 0.15                 # first-order valve lag
  dead_time_s: 0.02           # set-point arrival → spool moves
  feedback_age_s: 0.01        # age of the newest feedback a cycle acts on (one encoder period)
  gain_error: 0.05            # worst-case flow gain error
  deadband_fraction: 0.02     # each joint's calibrated residual deadband (fraction of a_max; or a list of 8)

# The output stage, after the limits (boomd/limits.py): valve deadband compensation and the face keep-out.
output:
  deadband_compensation: true # inverse deadband: small requests lifted past the valve's deadband
  compensation_margin: 0.3    # ... to deadband · (1 + this): covers a calibration off by up to 30 %
  engage_fraction: 0.1        # ... engaged once |request| ≥ this fraction of the lifted deadband
  release_fraction: 0.05      # ... released below this fraction (hysteresis: no chatter at zero)
  keep_out: true              # while seeking, scale commands so the bit stays behind the face plane
  keep_out_until_mm: 10.0     # ... until the bit is this close to the collar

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
  bad_window_ms: 1000         # bad frames of one joint (any kind, interleaved too) counted over this window:
  max_bad_in_window: 10       # ... this many → FAULT (a second sender, a flaky node; ~100 frames a window)
  motion_window_ms: 1000      # motion judged against the rates sent over this window, allowing for the
                              # actuator: section's lag, dead time, feedback age and gain error and
                              # stale_position_counts of encoder noise → FAULT when it disagrees
  motion_min_fraction: 0.05   # ... rates steadily one way at ≥ this fraction of a_max must move the joint

alignment:
  precision_collar_mm: 0.5    # ALIGNED: collar error within this ... (sub-millimetre: what the finish
  precision_toe_mm: 0.8       # ... and toe error within this ...     stage reaches through the valves)
  hold_cycles: 5              # ... for this many cycles ...
  still_fraction: 0.05        # ... while every sent rate is below this fraction of a_max (settled)
  time_limit_s: 60.0          # a hole not at precision after this long ends (IDLE) with its residual and stalled joints

# The last millimetre (boomd/controllers/finish.py): near the hole the controller hands over to a
# fine-positioning stage that corrects with the joints whose smallest pulse through the valve
# deadband is worth sending (telescope, feed extension, feed roll: ~0.05 mm at the bit) and leaves
# the rest still. It predicts where the boom settles from the actuator: section and the rates sent.
finish:
  enabled: true
  enter_collar_mm: 20.0       # hand over once the predicted collar error is within this ...
  enter_toe_mm: 30.0          # ... and the toe error within this (back to the controller past 2×)
  gain: 0.8                   # fraction of the predicted correction sent per cycle
  blend: 0.1                  # weight of each encoder reading in the blended posture (noise vs lag)
  done_collar_mm: 0.15        # nothing is sent while the predicted errors are within these (once there,
                              # until they pass twice these)
  done_toe_mm: 0.25
  max_rate_fraction: 0.5      # the stage's rates stay within this fraction of a_max
  coarse_above_mm: 3.0        # while the predicted collar or toe error is above this the correction is
                              # shared by speed (each joint's a_max, as resolved-rate shares it); within
                              # it by fineness (each joint's motion at the bit): two swing pulses at the bit
  # Where no joint's share is worth a pulse yet the boom is outside alignment.precision_*, the stage
  # sends the combination of whole smallest pulses (-1/0/+1 per joint) that leaves the least error
  # against those tolerances (docs/precision.md).

timing:
  rate_hz: 10.0
  time_scale: 1.0             # > 1 runs faster than real time (tests, sim bridge)
  clock: monotonic            # the machine's clock; bus: follow the sim bridge's BusClock frames (simulation only)
  sched_fifo: false           # SCHED_FIFO when permitted (CAP_SYS_NICE)
  sched_priority: 50
  status_every_cycles: 1      # status heartbeat period

logging:
  enabled: true
  dir: boomd-logs
  rotate_mb: 256.0
  rotate_s: 3600.0
  keep_mb: 20000.0            # retention: the oldest logs in dir are removed past this total (0: no limit)
  keep_days: 30.0             # ... and once older than this (0: no limit); checked at start and rotation
  chunk_kb: 64
  flush_interval_s: 0.5       # finish a chunk at least this often (SIGKILL loses at most this)
  raw_frames: true            # log every CAN frame in and out
  transforms: true            # foxglove.FrameTransforms for the 3-D panel

systemd:
  notify: true                # READY/WATCHDOG/STATUS over $NOTIFY_SOCKET when it is set

# The Foxglove live view (optional; needs the `live` extra: pip install 'boomd[live]'): the cycle,
# /tf, the scene and the events on the Foxglove WebSocket protocol, off the control cycle (a
# queue drained by a thread, dropping when full). Open foxglove/boomd-layout.json in Foxglove.
foxglove:
  enabled: false
  host: 127.0.0.1             # loopback; 0.0.0.0 shows the boom to the whole network
  port: 8765
  queue: 64                   # cycles waiting to be published; more are dropped (and counted)

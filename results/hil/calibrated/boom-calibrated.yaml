# One rig's boom: the packaged structure (boomd/data/boom.yaml, copied unchanged) and the DH
# offsets measured on that rig, for the calibrated HIL run of results/hil/calibrated/.
# The boom model: the single source of truth for the boom's geometry and actuator limits.
# Standard DH, T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i). Base frame at the swing pivot:
# x toward the face along the tunnel axis, z up. For a revolute joint theta = q + theta_offset,
# for a prismatic one d = q + d_offset. Revolute q in degrees here (radians at run time),
# prismatic q in mm.
name: jumbo-boom-8dof
pivot_height_mm: 1800.0
joints:
  - {name: boom_swing,     part: installation seat, type: revolute,  theta_offset_deg: 0,  d_offset_mm: 0,    a_mm: 250, alpha_deg: 90, range: [-40, 40],   a_max: 0.08}
  - {name: boom_lift,      part: boom lift,         type: revolute,  theta_offset_deg: 90, d_offset_mm: 0,    a_mm: 0,   alpha_deg: 90, range: [-25, 50],   a_max: 0.08}
  - {name: boom_telescope, part: telescopic boom,   type: prismatic, theta_offset_deg: 0,  d_offset_mm: 3600, a_mm: 0,   alpha_deg: 0,  range: [0, 1200],   a_max: 20.0}
  - {name: boom_rotation,  part: rotary boom,       type: revolute,  theta_offset_deg: 90, d_offset_mm: 400,  a_mm: 0,   alpha_deg: 90, range: [-180, 180], a_max: 0.08}
  - {name: feed_swing,     part: slewing boom,      type: revolute,  theta_offset_deg: 90, d_offset_mm: 0,    a_mm: 250, alpha_deg: 90, range: [-45, 45],   a_max: 0.08}
  - {name: feed_tilt,      part: propulsion beam,   type: revolute,  theta_offset_deg: 90, d_offset_mm: 0,    a_mm: 0,   alpha_deg: 90, range: [-60, 40],   a_max: 0.12}
  - {name: feed_roll,      part: rock drill,        type: revolute,  theta_offset_deg: 0,  d_offset_mm: 0,    a_mm: 300, alpha_deg: 0,  range: [-180, 180], a_max: 0.08}
  - {name: feed_extension, part: drill end,         type: prismatic, theta_offset_deg: 0,  d_offset_mm: 2000, a_mm: 0,   alpha_deg: 0,  range: [0, 1400],   a_max: 20.0}
# range: degrees (revolute) or mm (prismatic). a_max: rad/s (revolute) or mm/s (prismatic),
# the paper's units.
calibration:            # measured on the machine; added to the nominal DH values above
  note: example rig survey (made-up offsets of a plausible size, inside the tolerances)
  joints:
    boom_swing:     {theta_offset_deg: 0.3, a_mm: 8.0}
    boom_lift:      {alpha_deg: -0.2}
    boom_telescope: {d_offset_mm: 12.0}
    boom_rotation:  {d_offset_mm: -6.0}
    feed_swing:     {theta_offset_deg: 0.25, a_mm: -6.0}
    feed_tilt:      {alpha_deg: 0.15}
    feed_roll:      {a_mm: 5.0}
    feed_extension: {d_offset_mm: -10.0}

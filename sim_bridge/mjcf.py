"""The MuJoCo model of the boom, generated from the boom model (never kept by hand).

Body i carries joint i. Its frame is DH frame i−1 turned by the constant θ offset and moved by
the constant d offset, so the hinge (or slide) acts about (along) its local z; the fixed part
Tx(a_i)·Rx(α_i) and the next joint's offsets place body i+1. The drill-end site sits at DH
frame 8. MuJoCo works in metres: slide joints and all lengths are in m here.
"""

from __future__ import annotations

import numpy as np

from boomd.model import BoomModel

MM = 1e-3


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rot_x(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _trans(x=0.0, z=0.0):
    t = np.eye(4)
    t[0, 3], t[2, 3] = x, z
    return t


def _quat(rotation):
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    m = rotation
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2
    y = np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2
    z = np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    return np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])


def _fmt(values):
    return " ".join(f"{v:.12g}" for v in values)


def body_offsets(model: BoomModel) -> list[np.ndarray]:
    """Placement of body i in its parent (body i−1, or the world for i = 0), in metres."""
    out = []
    fixed_prev = np.eye(4)  # Tx(a)Rx(alpha) of the previous joint
    for i in range(model.n_joints):
        own = _rot_z(model.theta_offset[i]) @ _trans(z=model.d_offset_mm[i] * MM)
        out.append(fixed_prev @ own)
        fixed_prev = _trans(x=model.a_mm[i] * MM) @ _rot_x(model.alpha[i])
    out.append(fixed_prev)  # the drill-end site in the last body
    return out


def build_mjcf(model: BoomModel, physics_hz: float = 500.0, gravity: bool = True,
               kp: float = 1.0e7) -> str:
    """MJCF text. Each joint's valve and cylinder is an integrated-velocity servo: the rate
    command (limited to a_max, SI units) integrates into a position set-point held inside the
    joint's range, which a stiff, critically damped servo follows. So a joint slows under load
    without drifting, and a cylinder at its end stop stays there (the set-point cannot pass it)."""
    offsets = body_offsets(model)
    gravity_vec = "0 0 -9.81" if gravity else "0 0 0"
    lines = [
        f'<mujoco model="{model.name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{1.0 / physics_hz:.9g}" gravity="{gravity_vec}" integrator="implicitfast"/>',
        "  <default>",
        '    <joint damping="0" armature="10" solreflimit="0.004 1" solimplimit="0.99 0.9999 0.0001"/>',
        '    <geom type="capsule" size="0.08" density="2000" contype="0" conaffinity="0" rgba="0.9 0.6 0.1 1"/>',
        "  </default>",
        "  <worldbody>",
        f'    <geom name="floor" type="plane" pos="0 0 {-model.pivot_height_mm * MM:.6g}" size="10 10 0.1" rgba="0.4 0.4 0.4 1"/>',
        '    <body name="carrier" pos="0 0 0">',
    ]
    indent = "      "
    for i in range(model.n_joints):
        t = offsets[i]
        name = model.joint_names[i]
        lines.append(f'{indent}<body name="link{i + 1}_{name}" pos="{_fmt(t[:3, 3])}" quat="{_fmt(_quat(t[:3, :3]))}">')
        kind = "slide" if model.prismatic[i] else "hinge"
        scale = MM if model.prismatic[i] else 1.0
        lo, hi = model.q_min[i] * scale, model.q_max[i] * scale
        lines.append(f'{indent}  <joint name="{name}" type="{kind}" axis="0 0 1" range="{lo:.12g} {hi:.12g}" limited="true"/>')
        # A link geom from this body's origin to the next one's, so the boom has mass and shape.
        nxt = offsets[i + 1][:3, 3]
        if np.linalg.norm(nxt) > 1e-6:
            lines.append(f'{indent}  <geom name="{name}_link" fromto="0 0 0 {_fmt(nxt)}"/>')
        else:
            lines.append(f'{indent}  <geom name="{name}_link" type="sphere" size="0.1"/>')
        indent += "  "
    t = offsets[-1]
    lines.append(f'{indent}<site name="drill_end" pos="{_fmt(t[:3, 3])}" quat="{_fmt(_quat(t[:3, :3]))}" size="0.05"/>')
    for i in range(model.n_joints, 0, -1):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ["    </body>", "  </worldbody>", "  <actuator>"]
    for i, name in enumerate(model.joint_names):
        scale = MM if model.prismatic[i] else 1.0
        limit = model.a_max[i] * scale
        lo, hi = model.q_min[i] * scale, model.q_max[i] * scale
        lines.append(f'    <intvelocity name="{name}_valve" joint="{name}" kp="{kp:.6g}" dampratio="1" '
                     f'ctrlrange="{-limit:.9g} {limit:.9g}" actrange="{lo:.12g} {hi:.12g}"/>')
    lines += ["  </actuator>", "</mujoco>"]
    return "\n".join(lines) + "\n"


def load_mujoco(model: BoomModel, **options):
    import mujoco

    return mujoco.MjModel.from_xml_string(build_mjcf(model, **options))


def joint_scale(model: BoomModel) -> np.ndarray:
    """Multiply boomd q (rad, mm) by this to get MuJoCo qpos (rad, m)."""
    return np.where(model.prismatic, MM, 1.0)

"""Forward kinematics and the task Jacobian of the boom, for one posture or a batch.

Written against a minimal array namespace (`xp`: numpy by default, torch works too) so that
training differentiates through the very same kinematics the daemon runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boomd.model import BoomModel


def dh_parameters(model: BoomModel, q, xp=np):
    """(theta, d) per joint for postures q (..., 8): the joint variable goes into theta or d."""
    prismatic = xp.asarray(model.prismatic) if xp is np else xp.as_tensor(model.prismatic, device=q.device)
    theta_off = _const(model.theta_offset, q, xp)
    d_off = _const(model.d_offset_mm, q, xp)
    zero = q * 0
    theta = theta_off + xp.where(prismatic, zero, q)
    d = d_off + xp.where(prismatic, q, zero)
    return theta, d


def _const(values, like, xp):
    if xp is np:
        return np.asarray(values, dtype=float)
    return xp.as_tensor(values, dtype=like.dtype, device=like.device)


def frames(model: BoomModel, q, xp=np):
    """Homogeneous frames 0…8 in the base frame, shape (..., 9, 4, 4); frame 8 is the drill end."""
    theta, d = dh_parameters(model, q, xp)
    a = _const(model.a_mm, q, xp) + theta * 0
    alpha = _const(model.alpha, q, xp) + theta * 0
    ct, st = xp.cos(theta), xp.sin(theta)
    ca, sa = xp.cos(alpha), xp.sin(alpha)
    zero, one = theta * 0, theta * 0 + 1
    # T_i = Rz(theta) Tz(d) Tx(a) Rx(alpha), the paper's DH matrix, for all joints at once.
    entries = [
        [ct, -st * ca, st * sa, a * ct],
        [st, ct * ca, -ct * sa, a * st],
        [zero, sa, ca, d],
        [zero, zero, zero, one],
    ]
    if xp is np:  # filling preallocated arrays is several times faster than np.stack here
        links = np.empty(theta.shape + (4, 4))
        for r, row in enumerate(entries):
            for c, value in enumerate(row):
                links[..., r, c] = value
        out = np.empty(theta.shape[:-1] + (model.n_joints + 1, 4, 4))
        out[..., 0, :, :] = np.eye(4)
        for i in range(model.n_joints):
            np.matmul(out[..., i, :, :], links[..., i, :, :], out=out[..., i + 1, :, :])
        return out
    links = xp.stack([xp.stack(row, -1) for row in entries], -2)  # (..., 8, 4, 4)
    chain = [links[..., 0, :, :] * 0 + _const(np.eye(4), q, xp)]
    for i in range(model.n_joints):
        chain.append(chain[-1] @ links[..., i, :, :])
    return xp.stack(chain, -3)


@dataclass
class Pose:
    """Drill-end pose and what the task needs of it (mm, unit vectors)."""

    frames: np.ndarray  # (..., 9, 4, 4)

    @property
    def tip_mm(self):
        return self.frames[..., 8, :3, 3]

    @property
    def direction(self):
        return self.frames[..., 8, :3, 2]

    @property
    def joint_origins_mm(self):
        """Cartesian origins of frames 1…8, shape (..., 8, 3)."""
        return self.frames[..., 1:, :3, 3]

    def preview_point_mm(self, length_mm):
        """Where the bit would be after drilling `length_mm` along the feed: p + L·z."""
        return self.tip_mm + _expand(length_mm, self.direction) * self.direction


def _expand(length, like):
    if isinstance(length, (int, float)):
        return length
    return length[..., None]


def forward(model: BoomModel, q, xp=np) -> Pose:
    return Pose(frames(model, q, xp))


def jacobian(model: BoomModel, q, length_mm) -> np.ndarray:
    """Analytic 6×8 Jacobian of (bit tip, preview point) w.r.t. q, batched (..., 6, 8)."""
    return jacobian_from_frames(model, frames(model, np.asarray(q, dtype=float)), length_mm)


def jacobian_from_frames(model: BoomModel, f: np.ndarray, length_mm) -> np.ndarray:
    """The task Jacobian from already computed frames (..., 9, 4, 4), so a caller that needs the
    pose too (IK, resolved rate) runs FK once.

    A revolute joint i turns everything after it about z_{i-1} through o_{i-1}; a prismatic one
    moves it along z_{i-1}. The preview point p + L·z moves as a point of the last body.
    """
    z = f[..., :-1, :3, 2]  # z_{i-1}, (..., 8, 3)
    o = f[..., :-1, :3, 3]
    tip = f[..., 8, :3, 3]
    preview = tip + np.asarray(length_mm, dtype=float)[..., None] * f[..., 8, :3, 2]
    jac = np.empty(f.shape[:-3] + (6, model.n_joints))
    rev = ~model.prismatic[:, None]
    jac[..., :3, :] = np.where(rev, _cross(z, tip[..., None, :] - o), z).swapaxes(-1, -2)
    jac[..., 3:, :] = np.where(rev, _cross(z, preview[..., None, :] - o), z).swapaxes(-1, -2)
    return jac


def tip_x_jacobian_from_frames(model: BoomModel, f: np.ndarray) -> np.ndarray:
    """Row 0 of `jacobian_from_frames` (∂ tip x / ∂q) for postures' frames (..., 9, 4, 4), alone and
    with the same arithmetic (the same bits): the face keep-out needs only it, every cycle, and
    the whole Jacobian cost ~6x as much."""
    z = f[..., :-1, :3, 2]
    arm = f[..., 8:9, :3, 3] - f[..., :-1, :3, 3]
    return np.where(~model.prismatic, z[..., 1] * arm[..., 2] - z[..., 2] * arm[..., 1], z[..., 0])


def _cross(a, b):
    """a × b over the last axis (np.cross is several times slower on small batches)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out

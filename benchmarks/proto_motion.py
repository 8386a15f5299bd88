"""
A small, independent human-motion generator for the h36m17 model (benchmarks only).

It exists so the benchmark does not only measure the solver on the motions of the package's
own ``synthetic.py``: joint angles follow anatomy (knees and elbows flex one way, limited hip and
shoulder ranges), the body turns and walks at 3-6 m, and the joints are seen by a pinhole camera.
"""

import numpy as np

H36M_LENGTHS = {
    'pelvis-r_hip': 0.13, 'r_hip-r_knee': 0.45, 'r_knee-r_ankle': 0.44,
    'pelvis-l_hip': 0.13, 'l_hip-l_knee': 0.45, 'l_knee-l_ankle': 0.44,
    'pelvis-spine': 0.23, 'spine-thorax': 0.25, 'thorax-neck': 0.11, 'neck-head': 0.115,
    'thorax-l_shoulder': 0.15, 'l_shoulder-l_elbow': 0.28, 'l_elbow-l_wrist': 0.25,
    'thorax-r_shoulder': 0.15, 'r_shoulder-r_elbow': 0.28, 'r_elbow-r_wrist': 0.25,
}


def _smooth(rng: np.random.Generator, t: np.ndarray, low: float, high: float,
            speed: float = 1.0) -> np.ndarray:
    """Return a smooth random signal in [low, high] over times ``t`` (a few sinusoids)."""
    value = np.zeros_like(t)
    for _ in range(3):
        freq = rng.uniform(0.1, 0.6) * speed
        value += rng.uniform(0.5, 1.0) * np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi))
    value = value / 2.5
    return low + (high - low) * (0.5 + 0.5 * np.clip(value, -1.0, 1.0))


def _rot(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Return (T, 3, 3) rotations about a fixed unit ``axis`` by ``angle`` (T,)."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def make_human_motion(lengths: dict, n_frames: int, fps: float = 30.0, motion: str = 'walk',
                      distance: float = 4.0, seed: int = 0) -> np.ndarray:
    """Return (T, 17, 3) h36m17 joints in the camera optical frame (x right, y down, z fwd)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    # Body frame: R (person's right), U (up), F (forward) = cross(U, R).
    right, up = np.eye(3)[0], np.eye(3)[1]
    fwd = np.cross(up, right)
    gait = 2 * np.pi * rng.uniform(0.8, 1.1) * t
    if motion == 'walk':
        hip_r = 0.45 * np.sin(gait)
        hip_l = 0.45 * np.sin(gait + np.pi)
        knee_r = 0.1 + 0.55 * (0.5 + 0.5 * np.sin(gait + 1.2))
        knee_l = 0.1 + 0.55 * (0.5 + 0.5 * np.sin(gait + np.pi + 1.2))
        sh_r, sh_l = 0.5 * np.sin(gait + np.pi), 0.5 * np.sin(gait)
        elb_r = 0.3 + 0.3 * (0.5 + 0.5 * np.sin(gait + np.pi + 0.8))
        elb_l = 0.3 + 0.3 * (0.5 + 0.5 * np.sin(gait + 0.8))
        abd_r = abd_l = np.full_like(t, 0.15)
        yaw = rng.uniform(0, 2 * np.pi) + 0.35 * t * rng.choice([-1, 1])
    else:
        speed = 1.5 if motion == 'mixed' else 1.0
        hip_r = _smooth(rng, t, -0.6, 1.2, speed)
        hip_l = _smooth(rng, t, -0.6, 1.2, speed)
        knee_r = _smooth(rng, t, 0.05, 1.6, speed)
        knee_l = _smooth(rng, t, 0.05, 1.6, speed)
        sh_r = _smooth(rng, t, -0.8, 2.5, speed)
        sh_l = _smooth(rng, t, -0.8, 2.5, speed)
        elb_r = _smooth(rng, t, 0.05, 2.2, speed)
        elb_l = _smooth(rng, t, 0.05, 2.2, speed)
        abd_r = _smooth(rng, t, 0.05, 1.2, speed)
        abd_l = _smooth(rng, t, 0.05, 1.2, speed)
        if motion == 'wave':
            sh_r = 2.6 + 0.2 * np.sin(gait)
            abd_r = 0.4 + 0.2 * np.sin(2 * gait)
            elb_r = 0.9 + 0.6 * np.sin(2.2 * gait)
        turn = 0.9 if motion == 'turn' else 0.25
        yaw = rng.uniform(0, 2 * np.pi) + turn * t * rng.choice([-1, 1]) + _smooth(
            rng, t, -0.5, 0.5)
    lean = _smooth(rng, t, -0.1, 0.25)
    twist = _smooth(rng, t, -0.3, 0.3)
    n = n_frames
    joints = np.zeros((n, 17, 3))
    L = lengths

    def leg(side: float, hip_flex, knee_flex, hip_joint):
        thigh = (-np.cos(hip_flex)[:, None] * up + np.sin(hip_flex)[:, None] * fwd
                 + side * 0.08 * right)
        thigh /= np.linalg.norm(thigh, axis=1, keepdims=True)
        shin_angle = hip_flex - knee_flex
        shin = (-np.cos(shin_angle)[:, None] * up + np.sin(shin_angle)[:, None] * fwd
                + side * 0.04 * right)
        shin /= np.linalg.norm(shin, axis=1, keepdims=True)
        return thigh, shin

    def arm(side: float, flex, abd, elbow):
        upper = (-np.cos(flex)[:, None] * np.cos(abd)[:, None] * up
                 + np.sin(flex)[:, None] * np.cos(abd)[:, None] * fwd
                 + side * np.sin(abd)[:, None] * right)
        upper /= np.linalg.norm(upper, axis=1, keepdims=True)
        # Elbow flexion about the lateral axis (projected normal to the upper arm): forward.
        axis = np.broadcast_to(right, upper.shape) - np.sum(upper * right, 1)[:, None] * upper
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
        perp = np.cross(axis, upper)
        fore = np.cos(elbow)[:, None] * upper + np.sin(elbow)[:, None] * perp
        return upper, fore

    th_r, sn_r = leg(1.0, hip_r, knee_r, 1)
    th_l, sn_l = leg(-1.0, hip_l, knee_l, 4)
    ua_r, fa_r = arm(1.0, sh_r, abd_r, elb_r)
    ua_l, fa_l = arm(-1.0, sh_l, abd_l, elb_l)
    lean_rot = _rot(right, lean)
    twist_rot = _rot(up, twist)
    spine_dir = (lean_rot @ up)
    joints[:, 1] = L['pelvis-r_hip'] * right
    joints[:, 2] = joints[:, 1] + L['r_hip-r_knee'] * th_r
    joints[:, 3] = joints[:, 2] + L['r_knee-r_ankle'] * sn_r
    joints[:, 4] = -L['pelvis-l_hip'] * right
    joints[:, 5] = joints[:, 4] + L['l_hip-l_knee'] * th_l
    joints[:, 6] = joints[:, 5] + L['l_knee-l_ankle'] * sn_l
    joints[:, 7] = L['pelvis-spine'] * spine_dir
    upper_rot = lean_rot @ twist_rot
    joints[:, 8] = joints[:, 7] + L['spine-thorax'] * spine_dir
    neck_dir = upper_rot @ (up + 0.25 * fwd) / np.linalg.norm(up + 0.25 * fwd)
    joints[:, 9] = joints[:, 8] + L['thorax-neck'] * neck_dir
    head_dir = upper_rot @ (up + 0.1 * fwd) / np.linalg.norm(up + 0.1 * fwd)
    joints[:, 10] = joints[:, 9] + L['neck-head'] * head_dir
    joints[:, 11] = joints[:, 8] - L['thorax-l_shoulder'] * (upper_rot @ right)
    joints[:, 12] = joints[:, 11] + L['l_shoulder-l_elbow'] * np.einsum('tij,tj->ti', upper_rot,
                                                                        ua_l)
    joints[:, 13] = joints[:, 12] + L['l_elbow-l_wrist'] * np.einsum('tij,tj->ti', upper_rot,
                                                                     fa_l)
    joints[:, 14] = joints[:, 8] + L['thorax-r_shoulder'] * (upper_rot @ right)
    joints[:, 15] = joints[:, 14] + L['r_shoulder-r_elbow'] * np.einsum('tij,tj->ti', upper_rot,
                                                                        ua_r)
    joints[:, 16] = joints[:, 15] + L['r_elbow-r_wrist'] * np.einsum('tij,tj->ti', upper_rot,
                                                                     fa_r)
    # Body -> camera: body up = camera -y; rotate by yaw about up; place at distance.
    yaw_rot = _rot(up, yaw)
    body_to_cam = np.diag([-1.0, -1.0, 1.0])  # a rotation (det +1): body up -> camera -y
    cam = np.einsum('ij,tjk,tnk->tni', body_to_cam, yaw_rot, joints)
    walk = np.zeros((n, 3))
    walk[:, 0] = _smooth(rng, t, -0.8, 0.8, 0.3)
    walk[:, 2] = distance + _smooth(rng, t, -0.4, 0.4, 0.3)
    walk[:, 1] = 0.1
    return cam + walk[:, None, :]

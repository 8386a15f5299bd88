"""Known-truth poses for the tests: exact part lengths, parts seen side-on on demand."""

import numpy as np


def perpendicular_end(start, length, sideways):
    """Return the end of a part of ``length`` from ``start`` seen side-on (paper fig. 6)."""
    start = np.asarray(start, dtype=float)
    axis = start / np.linalg.norm(start)
    sideways = np.asarray(sideways, dtype=float)
    sideways = sideways - (sideways @ axis) * axis
    sideways /= np.linalg.norm(sideways)
    ratio = length / np.linalg.norm(start)
    return start + length * (-ratio * axis + np.sqrt(1.0 - ratio ** 2) * sideways)


def random_pose(skeleton, lengths, rng, side_on=()):
    """Return a random pose with exact part lengths; the parts in ``side_on`` seen side-on."""
    joints = np.full((skeleton.num_joints, 3), np.nan)
    joints[skeleton.reference] = [0.1, -0.2, 4.0] + rng.normal(scale=0.05, size=3)
    for part in skeleton.topdown:
        start = joints[skeleton.part_start[part]]
        if part in side_on:
            end = perpendicular_end(start, lengths[part], rng.normal(size=3))
        else:
            direction = rng.normal(size=3)
            end = start + lengths[part] * direction / np.linalg.norm(direction)
        joints[skeleton.part_end[part]] = end
    return joints


def solve_seen(solver, truth, noise_px, seed, dt=1.0 / 30.0):
    """Return the (T, J, 3) joints ``solver`` gives for ``truth`` seen at ``noise_px``."""
    from jointed_motion_ros.solvers.base import FrameObservation
    from jointed_motion_ros.tools import synthetic
    _, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=noise_px, seed=seed,
                                             reference=solver.skeleton)
    out = []
    for t in range(len(depths)):
        obs = FrameObservation(*camera.rays(pixels[t], float(depths[t])), float(depths[t]),
                               conf[t], int(round(t * 1e9 * dt)))
        out.append(solver.solve(obs).joints)
    return np.array(out)

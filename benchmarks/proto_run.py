"""Prototype runner: solvers called directly on the benchmark's own motions (development aid)."""

import sys
import time

from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.solvers.seed import SeedSolver
import numpy as np

sys.path.insert(0, __file__.rsplit('/', 1)[0])

from proto_motion import H36M_LENGTHS, make_human_motion  # noqa: E402, I100

F = 1100.0
CX, CY = 640.0, 360.0
CLEAR_SINE = np.sin(np.radians(20.0))


def observe(x3d, noise, seed, occlusion=0.0):
    """Project, add pixel noise, drop joints; return normalized rays (T, J, 3)."""
    rng = np.random.default_rng(seed + 1000)
    px = F * x3d[..., :2] / x3d[..., 2:3] + np.array([CX, CY])
    px = px + rng.normal(0, noise, px.shape) if noise > 0 else px
    if occlusion > 0:
        drop = rng.random(px.shape[:2]) < occlusion
        drop[:, 0] = False
        px[drop] = np.nan
    d = np.ones(x3d.shape)
    d[..., 0] = (px[..., 0] - CX) / F
    d[..., 1] = (px[..., 1] - CY) / F
    return d


def oracle(sk, x3d, d):
    """Return (T, P) true reflections: +1 = end beyond the ray's closest point to the start."""
    s = x3d[:, sk.part_start]
    e = x3d[:, sk.part_end]
    dir_e = d[:, sk.part_end]
    tc = np.einsum('tpi,tpi->tp', s, dir_e) / np.einsum('tpi,tpi->tp', dir_e, dir_e)
    te = e[..., 2]
    return np.sign(te - tc)


def out_of_plane(sk, x3d):
    """Return (T, P) |sine| of the angle between each true part and the plane normal to its ray."""
    s = x3d[:, sk.part_start]
    e = x3d[:, sk.part_end]
    u = (e - s) / np.linalg.norm(e - s, axis=2, keepdims=True)
    r = e / np.linalg.norm(e, axis=2, keepdims=True)
    return np.abs(np.einsum('tpi,tpi->tp', u, r))


def run(solver, sk, x3d, d, use_oracle=False):
    """Run one sequence; return estimated joints (T,J,3), lengths (T,P), time per frame."""
    T = x3d.shape[0]
    truth_refl = oracle(sk, x3d, np.where(np.isfinite(d), d, 1.0))
    joints = np.full(x3d.shape, np.nan)
    lengths = np.zeros((T, sk.num_parts))
    unc = np.zeros((T, sk.num_parts))
    t0 = time.perf_counter()
    for t in range(T):
        obs = FrameObservation(origins=np.where(np.isfinite(d[t]), 0.0, np.nan),
                               directions=d[t], reference_depth=float(x3d[t, 0, 2]),
                               weights=np.ones(sk.num_joints),
                               stamp_ns=int(t * 1e9 / 30),
                               reflections=truth_refl[t] if use_oracle else None)
        sol = solver.solve(obs)
        joints[t] = sol.joints
        lengths[t] = sol.lengths
        unc[t] = sol.uncertainty
    return joints, lengths, unc, (time.perf_counter() - t0) / T


def metrics(sk, x3d, d, joints, lengths, true_l):
    """Return length error (final), MPJPE mm, root-rel MPJPE mm, wrong-reflection share."""
    lerr = np.mean(np.abs(lengths[-1] - true_l) / true_l)
    err = np.linalg.norm(joints - x3d, axis=2)
    mpjpe = np.nanmean(err[:, 1:]) * 1000
    rel = np.linalg.norm((joints - joints[:, :1]) - (x3d - x3d[:, :1]), axis=2)
    rmpjpe = np.nanmean(rel[:, 1:]) * 1000
    dd = np.where(np.isfinite(d), d, 1.0)
    t_est = oracle(sk, np.where(np.isfinite(joints), joints, x3d), dd)
    t_true = oracle(sk, x3d, dd)
    clear = out_of_plane(sk, x3d) >= CLEAR_SINE
    placed = np.isfinite(joints[:, sk.part_end, 0]) & np.isfinite(joints[:, sk.part_start, 0])
    mask = clear & placed
    wrong = np.mean(t_est[mask] != t_true[mask]) if mask.any() else np.nan
    return lerr, mpjpe, rmpjpe, wrong


def main():
    """Run a small grid and print a table."""
    sk = load_skeleton('h36m17')
    true_l = np.array([H36M_LENGTHS[n] for n in sk.part_names])
    noises = [float(a) for a in sys.argv[1:]] or [0.0, 2.0, 5.0, 10.0]
    motions = ['walk', 'wave', 'turn', 'mixed']
    for noise in noises:
        rows = {}
        for mi, motion in enumerate(motions):
            for seed in range(2):
                dist = 3.0 + 3.0 * ((mi * 2 + seed) % 4) / 3.0
                x3d = make_human_motion(H36M_LENGTHS, 300, motion=motion, distance=dist,
                                        seed=seed + 10 * mi)
                d = observe(x3d, noise, seed + 10 * mi)
                for name, maker, orc in (('seed-oracle', lambda: SeedSolver(sk), True),
                                         ('seed', lambda: SeedSolver(sk), False),
                                         ('robust', lambda: RobustSolver(sk), False),
                                         ('robust-oracle', lambda: RobustSolver(sk), True)):
                    j, lg, unc, cost = run(maker(), sk, x3d, d, orc)
                    rows.setdefault(name, []).append(metrics(sk, x3d, d, j, lg, true_l)
                                                     + (cost * 1e6,))
        for name, vals in rows.items():
            v = np.array(vals)
            print(f'sigma {noise:4.1f} {name:14s} len {100 * v[:, 0].mean():6.2f}% '
                  f'mpjpe {v[:, 1].mean():7.1f} rel {v[:, 2].mean():7.1f} '
                  f'wrong {100 * np.nanmean(v[:, 3]):5.1f}% us {v[:, 4].mean():6.0f}')


if __name__ == '__main__':
    main()

"""
Per-frame cost of the core solvers on h36m17 (17 joints), one process, no pipeline.

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/speed.py [--frames 600]``. Prints microseconds
per frame for ``seed`` and ``robust`` on a noisy walking sequence, after a warm-up, and the
robust solver's state size (which must not grow with the number of frames).
"""

import argparse
import sys
import time

from jointed_motion_ros.tools import synthetic
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.robust import RobustSolver
from jointed_motion_ros.solvers.seed import SeedSolver
import numpy as np
import yaml


def main(argv=None) -> int:
    """Time both solvers and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--frames', type=int, default=600)
    args = parser.parse_args(argv)
    skeleton = load_skeleton('h36m17')
    _, camera = synthetic.default_camera()
    lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
    joints = synthetic.make_motion(skeleton, lengths, args.frames, motion='mixed', seed=3)
    pixels, conf, depths = synthetic.observe(camera, joints, noise_px=3.0, seed=1,
                                             reference=skeleton)
    frames = []
    for t in range(args.frames):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        frames.append(FrameObservation(origins=origins, directions=directions,
                                       reference_depth=float(depths[t]), weights=conf[t],
                                       stamp_ns=int(round(t * 1e9 / 30.0))))
    for name, solver in (('seed', SeedSolver(skeleton)), ('robust', RobustSolver(skeleton))):
        for obs in frames[:30]:
            solver.solve(obs)
        started = time.perf_counter()
        for obs in frames[30:]:
            solver.solve(obs)
        elapsed = time.perf_counter() - started
        per_frame = 1e6 * elapsed / (len(frames) - 30)
        print(f'{name:7s} {per_frame:8.0f} us/frame  ({1e6 / per_frame:7.0f} frames/s)')
        if name == 'robust':
            print(f'robust state: {len(yaml.safe_dump(solver.to_state()))} characters of YAML')
    return 0


if __name__ == '__main__':
    sys.exit(main())

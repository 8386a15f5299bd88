"""
Frames/s of the ``robust`` solver alone on the throughput scene (best of a few runs).

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/robust_speed.py [--frames 1000] [--runs 3]
[--profile]``. The process is pinned to one core; the best run is reported because other
load on the machine only ever slows a run down.
"""

import argparse
import cProfile
import os
from pathlib import Path
import pstats
import sys
import time

from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import FrameObservation

sys.path.insert(0, str(Path(__file__).resolve().parent))

from throughput import scene  # noqa: E402, I100


def observations(frames: int):
    """Return the skeleton and the FrameObservations of the throughput scene."""
    skeleton, _, camera, pixels, confidences, depths = scene(frames)
    out = []
    for t in range(frames):
        origins, directions = camera.rays(pixels[t], depths[t])
        out.append(FrameObservation(origins, directions, float(depths[t]), confidences[t],
                                    t * 33_333_333))
    return skeleton, out


def main(argv=None) -> int:
    """Measure and print frames/s."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--frames', type=int, default=1000)
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--profile', action='store_true')
    args = parser.parse_args(argv)
    skeleton, obs = observations(args.frames)
    affinity = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(affinity)})
    best = float('inf')
    for _ in range(args.runs):
        solver = make_solver('robust', skeleton)
        started = time.perf_counter()
        for ob in obs:
            solver.solve(ob)
        best = min(best, time.perf_counter() - started)
    print(f'robust: {args.frames / best:,.0f} frames/s, {best / args.frames * 1e6:.0f} us/frame '
          f'(best of {args.runs} runs of {args.frames} frames)')
    if args.profile:
        solver = make_solver('robust', skeleton)
        profiler = cProfile.Profile()
        profiler.enable()
        for ob in obs:
            solver.solve(ob)
        profiler.disable()
        pstats.Stats(profiler).sort_stats('tottime').print_stats(20)
    os.sched_setaffinity(0, affinity)
    return 0


if __name__ == '__main__':
    sys.exit(main())

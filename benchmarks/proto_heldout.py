"""
Development aid: robust on cases outside the accuracy suite (a generalisation check).

Other seeds, distances (2.5-8 m), focal lengths (600, 1500 px) and the proto generator's
``wave`` and ``turn`` motions, which the suite does not use. Run it from the tree to measure:
``PYTHONPATH=. .venv/bin/python benchmarks/proto_heldout.py --sigma 0``.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
import sys

from jointed_motion_ros.tools import synthetic
from jointed_motion_ros.skeleton import load_skeleton
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import accuracy  # noqa: E402, I100
from proto_motion import H36M_LENGTHS, make_human_motion  # noqa: E402, I100


def cases() -> list[dict]:
    """Return the held-out cases."""
    out = []
    index = 0
    for motion in ('walk', 'mixed', 'wave', 'turn'):
        for seed in (20, 21, 22):
            out.append({'motion': motion, 'seed': seed,
                        'distance': (2.5, 4.5, 7.0, 8.0)[index % 4],
                        'f': (600.0, 1500.0, 900.0)[index % 3]})
            index += 1
    return out


def run(args) -> dict:
    """Run one case through the pipeline; return the benchmark metrics."""
    case, sigma, frames = args
    skeleton = load_skeleton('h36m17')
    lengths = np.array([H36M_LENGTHS[name] for name in skeleton.part_names])
    truth = make_human_motion(H36M_LENGTHS, frames, fps=accuracy.FPS, motion=case['motion'],
                              distance=case['distance'], seed=case['seed'])
    info, camera = synthetic.default_camera(f=case['f'])
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=sigma,
                                             seed=case['seed'] + 3, reference=skeleton)
    joints, estimates, _ = accuracy.run_pipeline('robust', skeleton, info, pixels, conf,
                                                 depths)
    return accuracy.metrics(skeleton, truth, joints, estimates, lengths)


def main(argv=None) -> int:
    """Print the means over the held-out cases."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--sigma', type=float, default=0.0)
    parser.add_argument('--frames', type=int, default=300)
    args = parser.parse_args(argv)
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(run, [(case, args.sigma, args.frames) for case in cases()]))
    print(f'sigma {args.sigma:g}: length {100 * np.mean([r["length"] for r in rows]):.2f} % '
          f'MPJPE {np.mean([r["mpjpe"] for r in rows]):.0f} mm '
          f'wrong {100 * np.nanmean([r["wrong"] for r in rows]):.1f} %')
    return 0


if __name__ == '__main__':
    sys.exit(main())

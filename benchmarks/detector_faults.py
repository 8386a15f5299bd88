"""
``method: robust`` under detector faults: label swaps, missing joints, heavy-tailed noise.

Every sequence (``synthetic.make_motion``, default camera f = 1100 px) goes through the
Pipeline. The baseline ("clean") is Gaussian pixel noise with the median 2D error of a good
detector (9 px at f = 1145 px, scaled to this camera); each fault of
``jointed_motion_ros.tools.detector_faults`` is added to it ('noise' replaces the Gaussian by
the heavy-tailed noise of the same median, with gross errors). Metrics as in
``benchmarks/accuracy.py``: length error at the last frame, MPJPE over placed non-reference
joints, wrong side of clearly out-of-plane parts; plus the frames after each swap burst until
the MPJPE is back within 1.5 x the clean run's (the worst burst).

Run: ``PYTHONPATH=. .venv/bin/python benchmarks/detector_faults.py [--frames 300] [--seeds 3]``
(``--before``: without the solver's detector-fault handling).
"""

import argparse
import sys
import time

from benchmarks.accuracy import metrics
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import detector_faults, synthetic
import numpy as np

FPS = 30.0
CASES = ('clean', 'swap', 'missing', 'noise', 'all')
BASE = {'swap': 'clean', 'all': 'missing+noise'}
"""The run without the swaps that a swap case's recovery is measured against."""
GAUSS_PX = detector_faults.TYPICAL_PX / 1.17741  # Rayleigh median = 1.1774 sigma


def observe(skeleton_name: str, case: str, frames: int, seed: int, motion: str = 'walk'):
    """Return (skeleton, truth, info, pixels, conf, depths, lengths, record) of one case."""
    skeleton = load_skeleton(skeleton_name)
    lengths = synthetic.human_lengths(skeleton)
    truth = synthetic.make_motion(skeleton, lengths, frames, fps=FPS, motion=motion,
                                  distance=4.0 + seed % 3, seed=seed)
    info, camera = synthetic.default_camera()
    focal = camera_focal(info)
    gauss = GAUSS_PX * focal / detector_faults.TYPICAL_FOCAL
    if 'noise' in case or case == 'all':
        gauss = 0.0
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=gauss, seed=seed + 7,
                                             reference=skeleton)
    faults = {'clean': (), 'all': detector_faults.FAULTS}.get(case, tuple(case.split('+')))
    pixels, conf, record = detector_faults.add_faults(pixels, conf, skeleton, faults,
                                                      seed=seed + 13, focal=focal)
    return skeleton, truth, info, pixels, conf, depths, lengths, record


def camera_focal(info) -> float:
    """Return fx of a CameraInfoData."""
    return float(info.k[0])


def run(skeleton, info, pixels, conf, depths, options=None):
    """Feed a sequence through the Pipeline; return joints (T,J,3), lengths (T,P), counters."""
    config = PipelineConfig(skeleton=skeleton.name, method='robust', state_file=None,
                            solver_options=dict(options or {}))
    pipeline = Pipeline(config)
    pipeline.on_camera_info(info)
    total = pixels.shape[0]
    joints = np.full((total, skeleton.num_joints, 3), np.nan)
    lengths = np.zeros((total, skeleton.num_parts))
    for t in range(total):
        stamp = int(round(t * 1e9 / FPS))
        pipeline.on_keypoints(stamp, 'camera', pixels[t], conf[t])
        for result in pipeline.on_depth(stamp, float(depths[t])):
            joints[t] = result.joints
            lengths[t] = result.lengths
    counters = dict(pipeline.counters)
    counters['noise_px'] = pipeline.solver.ray_noise_estimate * camera_focal(info)
    return joints, lengths, counters


def frame_error(truth: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Return (T,) MPJPE (m) per frame over placed non-reference joints (NaN if none)."""
    error = np.linalg.norm(joints - truth, axis=2)[:, 1:]
    with np.errstate(invalid='ignore'):
        return np.array([np.nanmean(row) if np.isfinite(row).any() else np.nan
                         for row in error])


def recovery(record, clean_error: np.ndarray, error: np.ndarray, factor: float = 1.5,
             floor: float = 0.02) -> int:
    """Return the most frames any swap burst needed, after it ended, to be back near clean."""
    worst = 0
    for start, length, _ in record.swaps:
        end = start + length
        limit = np.maximum(factor * clean_error, clean_error + floor)
        settled = next((k for k in range(end, len(error))
                        if all(error[i] <= limit[i] for i in range(k, min(k + 5, len(error))))),
                       len(error))
        worst = max(worst, settled - end)
    return worst


def burst_error(record, error: np.ndarray, after: int = 10) -> float:
    """Return the MPJPE (m) over the frames of the swap bursts and ``after`` frames beyond."""
    frames = sorted({k for start, length, _ in record.swaps
                     for k in range(start, min(start + length + after, len(error)))})
    return float(np.nanmean(error[frames])) if frames else float('nan')


def main(argv=None) -> int:
    """Run every case on h36m17 and coco17 and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--seeds', type=int, default=3)
    parser.add_argument('--skeletons', default='h36m17,coco17')
    parser.add_argument('--before', action='store_true',
                        help='without the detector-fault handling (label_swaps and '
                        'robust_update off)')
    args = parser.parse_args(argv)
    lines = ['| skeleton | case | length error | MPJPE (mm) | wrong side '
             '| burst MPJPE (without swaps) | swap recovery '
             '(frames) | swaps undone | noise (px) | us/frame |',
             '| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |']
    options = {'label_swaps': False, 'robust_update': False} if args.before else {}
    for name in args.skeletons.split(','):
        errors = {}
        for case in ('missing+noise',) + CASES:
            rows = []
            for seed in range(args.seeds):
                skeleton, truth, info, pixels, conf, depths, true_lengths, record = observe(
                    name, case, args.frames, seed)
                started = time.perf_counter()
                joints, lengths, counters = run(skeleton, info, pixels, conf, depths, options)
                seconds = time.perf_counter() - started
                row = metrics(skeleton, truth, joints, lengths, true_lengths)
                error = frame_error(truth, joints)
                errors[case, seed] = error
                base = errors.get((BASE.get(case), seed), error)
                row['recovery'] = recovery(record, base, error) if record.swaps else 0
                row['burst'] = burst_error(record, error) * 1000.0
                row['burst_clean'] = burst_error(record, base) * 1000.0
                row['undone'] = counters.get('label_swaps_undone', 0)
                row['bursts'] = len(record.swaps)
                row['noise_px'] = counters['noise_px']
                row['us'] = 1e6 * seconds / args.frames
                rows.append(row)
            if case not in CASES:
                continue
            lines.append(
                f'| {name} | {case} | {100 * np.mean([r["length"] for r in rows]):.2f} % '
                f'| {np.mean([r["mpjpe"] for r in rows]):.0f} '
                f'| {100 * np.nanmean([r["wrong"] for r in rows]):.1f} % '
                f'| {np.nanmean([r["burst"] for r in rows]):.0f} '
                f'({np.nanmean([r["burst_clean"] for r in rows]):.0f}) '
                f'| {max(r["recovery"] for r in rows)} '
                f'| {sum(r["undone"] for r in rows)} ({sum(r["bursts"] for r in rows)} bursts) '
                f'| {np.mean([r["noise_px"] for r in rows]):.1f} '
                f'| {np.mean([r["us"] for r in rows]):.0f} |')
            print(lines[-1], flush=True)
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""
Accuracy benchmark of ``method: seed`` and ``method: robust`` on known-truth sequences.

Every sequence goes through ``jointed_motion_ros.pipeline.Pipeline`` (the node's and the
replay's code path): camera_info, then per frame the keypoints and the reference depth, paired
by stamp. The suite mixes the package's own motions (``synthetic.make_motion``: walk, wave, turn,
mixed) with an independent generator (``benchmarks/proto_motion.py``) so a method tuned to one
generator shows it; seeds, cameras (f = 1100 px, f = 800 px with lens distortion) and distances
3-6 m vary; noise sigma = 0, 2, 5, 10 px; some sequences hide 5 % of the joints.

Metrics (written to ``benchmarks/output/accuracy.md`` with PNG plots):

* length error: mean over parts of |estimate - truth| / truth at the sequence's last frame;
* MPJPE: mean 3D joint error (mm) over placed non-reference joints and all frames; root-relative
  MPJPE subtracts the reference joint first;
* wrong reflections: share of *clearly out-of-plane* part-frames placed on the wrong side. A
  part is clearly out of plane when its true direction makes at least 20 degrees with the plane
  normal to its end joint's viewing ray (|cos(angle to the ray)| >= sin 20 deg), so its two
  reflections lie at least 0.68 lengths apart. The side is the sign of the end joint's depth
  minus the depth of the ray's closest point to the start joint (``synthetic.true_reflections``)
  for the estimate and the truth; an end joint put on the closest point (sign 0, the paper's
  method after a raised bound) counts as wrong.

``seed (oracle)`` is the paper's method told the true reflections (solver called directly, as the
pipeline has no oracle input): the paper's best case.

Run: ``.venv/bin/python -m benchmarks.accuracy [--quick] [--real-only] [--jobs 2]``.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import math
from pathlib import Path
import sys
import time

from benchmarks.proto_motion import H36M_LENGTHS, make_human_motion
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.solvers.seed import SeedSolver
from jointed_motion_ros.tools import synthetic
import numpy as np


OUTPUT = Path(__file__).resolve().parent / 'output'
SIGMAS = (0.0, 2.0, 5.0, 10.0)
FPS = 30.0
METHODS = ('seed (oracle)', 'seed', 'robust', 'robust (prior off)', 'robust lag 5',
           'robust lag 15', 'robust offline')
CLEAR_DEPTH = 0.05
"""A part is clearly out of the image plane when its ends differ in depth by more (m)."""


def real_suite(quick: bool, split: str = 'benchmark') -> list[dict]:
    """Return real motion capture cases of a mocap split (default the benchmark one)."""
    from jointed_motion_ros.tools import mocap
    clips = mocap.load_clips(split=split)
    if quick:
        clips = clips[::3]
    return [{'source': 'real', 'motion': clip.name, 'seed': index,
             'distance': 3.5 + 2.5 * ((index * 0.618) % 1.0),
             'azimuth': 2.0 * math.pi * ((index * 0.381) % 1.0),
             'camera': 'wide' if index % 3 == 2 else 'standard', 'occlusion': 0.0,
             'split': split}
            for index, clip in enumerate(clips)]


def real_truth(case: dict, skeleton, frames: int) -> tuple:
    """Return (truth (T, J, 3) in the optical frame, per-part mean lengths) of a real case."""
    from jointed_motion_ros.tools import mocap
    clips = mocap.load_clips(split=case.get('split', 'benchmark'))
    clip = next(c for c in clips if c.name == case['motion'])
    truth = mocap.in_view(clip.positions[:frames], skeleton, case['azimuth'],
                          distance=case['distance'])
    lengths = np.linalg.norm(truth[:, skeleton.part_end] - truth[:, skeleton.part_start],
                             axis=2).mean(axis=0)
    return truth, lengths


def suite(quick: bool) -> list[dict]:
    """Return the sequence descriptions (motion source, seed, camera, distance, occlusion)."""
    cases = []
    motions = [('synthetic', m) for m in synthetic.MOTIONS] + [('proto', 'walk'),
                                                               ('proto', 'mixed')]
    seeds = (0,) if quick else (0, 1)
    index = 0
    for source, motion in motions:
        for seed in seeds:
            distance = (3.0, 4.0, 5.0, 6.0)[index % 4]
            camera = 'wide' if index % 3 == 2 else 'standard'
            occlusion = 0.05 if index % 4 == 1 else 0.0
            cases.append({'source': source, 'motion': motion, 'seed': seed,
                          'distance': distance, 'camera': camera, 'occlusion': occlusion})
            index += 1
    return cases


def make_case(case: dict, sigma: float, frames: int):
    """Return (skeleton, truth (T,J,3), camera info, pixels, confidences, depths, lengths)."""
    skeleton = load_skeleton('h36m17')
    if case['source'] == 'real':
        truth, lengths = real_truth(case, skeleton, frames)
    elif case['source'] == 'synthetic':
        lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
        truth = synthetic.make_motion(skeleton, lengths, frames, fps=FPS,
                                      motion=case['motion'], distance=case['distance'],
                                      seed=case['seed'])
    else:
        lengths = np.array([H36M_LENGTHS[name] for name in skeleton.part_names])
        truth = make_human_motion(H36M_LENGTHS, frames, fps=FPS, motion=case['motion'],
                                  distance=case['distance'], seed=case['seed'] + 100)
    if case['camera'] == 'wide':
        info, camera = synthetic.default_camera(f=800.0, distorted=True)
    else:
        info, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=sigma,
                                             occlusion=case['occlusion'],
                                             seed=case['seed'] + int(10 * sigma) + 7,
                                             reference=skeleton)
    return skeleton, truth, info, camera, pixels, conf, depths, lengths


def run_pipeline(method: str, skeleton, info, pixels, conf, depths, options=None,
                 whole: bool = False):
    """
    Feed one sequence through the Pipeline; return joints (T,J,3), lengths (T,P), seconds.

    ``whole``: the replay's default mode, every frame re-solved with the whole sequence.
    """
    config = PipelineConfig(skeleton='h36m17', method=method, state_file=None,
                            solver_options=dict(options or {}))
    pipeline = Pipeline(config)
    if whole:
        pipeline.record_sequence()
    pipeline.on_camera_info(info)
    frames = pixels.shape[0]
    joints = np.full((frames, skeleton.num_joints, 3), np.nan)
    lengths = np.zeros((frames, skeleton.num_parts))
    started = time.perf_counter()
    for t in range(frames):
        stamp = int(round(t * 1e9 / FPS))
        pipeline.on_keypoints(stamp, 'camera', pixels[t], conf[t])
        for result in pipeline.on_depth(stamp, float(depths[t])):
            index = int(round(result.stamp_ns * FPS / 1e9))  # a lagged frame comes later
            joints[index] = result.joints
            lengths[index] = result.lengths
    if whole:
        for result in pipeline.sequence_results():
            index = int(round(result.stamp_ns * FPS / 1e9))
            joints[index] = result.joints
            lengths[index] = result.lengths
    return joints, lengths, time.perf_counter() - started


def run_oracle_seed(skeleton, camera, truth, pixels, conf, depths):
    """Run the paper's method told the true reflections (solver called directly)."""
    solver = SeedSolver(skeleton)
    oracle = synthetic.true_reflections(skeleton, truth)
    frames = pixels.shape[0]
    joints = np.full((frames, skeleton.num_joints, 3), np.nan)
    lengths = np.zeros((frames, skeleton.num_parts))
    started = time.perf_counter()
    for t in range(frames):
        present = np.all(np.isfinite(pixels[t]), axis=1)
        origins, directions = camera.rays(np.where(present[:, None], pixels[t], np.nan),
                                          float(depths[t]))
        obs = FrameObservation(origins=origins, directions=directions,
                               reference_depth=float(depths[t]), weights=conf[t],
                               stamp_ns=int(round(t * 1e9 / FPS)), reflections=oracle[t])
        solution = solver.solve(obs)
        joints[t] = solution.joints
        lengths[t] = solution.lengths
    return joints, lengths, time.perf_counter() - started


def metrics(skeleton, truth, joints, lengths, true_lengths) -> dict:
    """Return the benchmark's numbers for one run."""
    solved = np.nonzero(np.any(lengths > 0.0, axis=1))[0]  # a lag leaves the newest out
    final = np.abs(lengths[solved[-1] if solved.size else -1] - true_lengths) / true_lengths
    over_time = np.mean(np.abs(lengths - true_lengths) / true_lengths, axis=1)
    error = np.linalg.norm(joints - truth, axis=2)[:, 1:]
    relative = np.linalg.norm((joints - joints[:, :1]) - (truth - truth[:, :1]), axis=2)[:, 1:]
    placed = (np.isfinite(joints[:, skeleton.part_end, 0])
              & np.isfinite(joints[:, skeleton.part_start, 0]))
    clear = np.abs(truth[:, skeleton.part_end, 2] - truth[:, skeleton.part_start, 2]) \
        > CLEAR_DEPTH
    mask = clear & placed
    safe = np.where(np.isfinite(joints), joints, truth)
    estimated = synthetic.true_reflections(skeleton, safe)
    true = synthetic.true_reflections(skeleton, truth)
    wrong = float(np.mean(estimated[mask] != true[mask])) if mask.any() else float('nan')
    wrong_parts = np.sum((estimated != true) & mask, axis=0)
    return {'length': float(np.mean(final)), 'mpjpe': float(np.nanmean(error)) * 1000.0,
            'wrong_parts': wrong_parts, 'clear_parts': np.sum(mask, axis=0),
            'rel_mpjpe': float(np.nanmean(relative)) * 1000.0, 'wrong': wrong,
            'over_time': over_time, 'placed': float(np.mean(np.isfinite(joints[:, 1:, 0])))}


def run_case(args) -> list[dict]:
    """Run every method on one (case, sigma); return rows."""
    case, sigma, frames = args
    skeleton, truth, info, camera, pixels, conf, depths, true_lengths = make_case(
        case, sigma, frames)
    rows = []
    for method in METHODS:
        if method == 'seed (oracle)':
            joints, lengths, seconds = run_oracle_seed(skeleton, camera, truth, pixels, conf,
                                                       depths)
        else:
            options = {'pose_prior': False} if method == 'robust (prior off)' else {}
            if method.startswith('robust lag'):
                options = {'lag': int(method.split()[-1])}
            joints, lengths, seconds = run_pipeline(method.split()[0], skeleton, info, pixels,
                                                    conf, depths, options,
                                                    whole=method == 'robust offline')
        row = metrics(skeleton, truth, joints, lengths, true_lengths)
        row.update({'method': method, 'sigma': sigma, 'case': case,
                    'us_per_frame': 1e6 * seconds / frames})
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    """Return the Markdown table: per sigma and method, means over the given rows."""
    lines = ['| sigma (px) | method | length error | MPJPE (mm) | root-rel. MPJPE (mm) '
             '| wrong reflections | pipeline us/frame |',
             '| ---: | --- | ---: | ---: | ---: | ---: | ---: |']
    for sigma in SIGMAS:
        for method in METHODS:
            chosen = [r for r in rows if r['sigma'] == sigma and r['method'] == method]
            if not chosen:
                continue
            wrong = np.nanmean([r['wrong'] for r in chosen])
            lines.append(
                f'| {sigma:g} | {method} | {100 * np.mean([r["length"] for r in chosen]):.2f} % '
                f'| {np.mean([r["mpjpe"] for r in chosen]):.0f} '
                f'| {np.mean([r["rel_mpjpe"] for r in chosen]):.0f} '
                f'| {100 * wrong:.1f} % '
                f'| {np.mean([r["us_per_frame"] for r in chosen]):.0f} |')
    return '\n'.join(lines)


def per_source_table(rows: list[dict]) -> str:
    """Return robust's numbers split by motion source (the package's vs the independent one)."""
    lines = ['| sigma (px) | motions | length error | MPJPE (mm) | wrong reflections |',
             '| ---: | --- | ---: | ---: | ---: |']
    for sigma in SIGMAS:
        for source in ('synthetic', 'proto', 'real'):
            chosen = [r for r in rows if r['sigma'] == sigma and r['method'] == 'robust'
                      and r['case']['source'] == source]
            if chosen:
                lines.append(
                    f"| {sigma:g} | {source} | {100 * np.mean([r['length'] for r in chosen]):.2f}"
                    f" % | {np.mean([r['mpjpe'] for r in chosen]):.0f} "
                    f'| {100 * np.nanmean([r["wrong"] for r in chosen]):.1f} % |')
    return '\n'.join(lines)


def per_clip_table(rows: list[dict]) -> str:
    """Return robust's per-clip numbers on real motion (causal and offline) at each sigma."""
    lines = ['| clip | sigma (px) | causal MPJPE (mm) | causal wrong | offline MPJPE (mm) '
             '| offline wrong | offline length error |', '| --- | ---: | ---: | ---: | ---: '
             '| ---: | ---: |']
    real = [r for r in rows if r['case']['source'] == 'real']
    for clip in sorted({r['case']['motion'] for r in real}):
        for sigma in SIGMAS:
            pick = {r['method']: r for r in real
                    if r['case']['motion'] == clip and r['sigma'] == sigma}
            if 'robust' in pick and 'robust offline' in pick:
                causal, offline = pick['robust'], pick['robust offline']
                lines.append(f"| {clip} | {sigma:g} | {causal['mpjpe']:.0f} "
                             f"| {100 * causal['wrong']:.1f} % | {offline['mpjpe']:.0f} "
                             f"| {100 * offline['wrong']:.1f} % "
                             f"| {100 * offline['length']:.2f} % |")
    return '\n'.join(lines)


def per_part_table(rows: list[dict], part_names) -> str:
    """Return the wrong-side share per part on real motion, per method, all sigmas pooled."""
    methods = [m for m in METHODS if m != 'seed (oracle)']
    lines = ['| part | ' + ' | '.join(methods) + ' |',
             '| --- |' + ' ---: |' * len(methods)]
    real = [r for r in rows if r['case']['source'] == 'real']
    for part, name in enumerate(part_names):
        cells = []
        for method in methods:
            chosen = [r for r in real if r['method'] == method]
            wrong = sum(r['wrong_parts'][part] for r in chosen)
            clear = sum(r['clear_parts'][part] for r in chosen)
            cells.append(f'{100 * wrong / clear:.0f} %' if clear else '-')
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def plots(rows: list[dict]) -> None:
    """Write length error over time (per sigma) and error vs sigma PNGs."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(SIGMAS), figsize=(4 * len(SIGMAS), 3.2), sharey=True)
    for axis, sigma in zip(axes, SIGMAS):
        for method in METHODS:
            chosen = [r['over_time'] for r in rows if r['sigma'] == sigma
                      and r['method'] == method]
            if chosen:
                shortest = min(len(curve) for curve in chosen)
                curve = np.mean(np.stack([c[:shortest] for c in chosen]), axis=0)
                axis.plot(np.arange(len(curve)) / FPS, 100 * curve, label=method)
        axis.set_title(f'sigma = {sigma:g} px')
        axis.set_xlabel('time (s)')
        axis.set_yscale('log')
        axis.grid(True, alpha=0.3)
    axes[0].set_ylabel('mean part-length error (%)')
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(OUTPUT / 'length_error_over_time.png', dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for method in METHODS:
        for axis, key, scale in zip(axes, ('length', 'mpjpe', 'wrong'), (100, 1, 100)):
            values = [np.nanmean([r[key] for r in rows if r['sigma'] == s
                                  and r['method'] == method]) * scale for s in SIGMAS]
            axis.plot(SIGMAS, values, marker='o', label=method)
    for axis, title in zip(axes, ('length error (%)', 'MPJPE (mm)', 'wrong reflections (%)')):
        axis.set_xlabel('keypoint noise sigma (px)')
        axis.set_title(title)
        axis.grid(True, alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(OUTPUT / 'error_vs_sigma.png', dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    """Run the suite and write the table and plots."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='one seed, 150 frames')
    parser.add_argument('--jobs', type=int, default=2, help='worker processes')
    parser.add_argument('--frames', type=int, default=0, help='frames per sequence')
    parser.add_argument('--real-only', action='store_true',
                        help='only the real motion capture clips')
    parser.add_argument('--split', choices=('train', 'benchmark'), default='benchmark',
                        help='the mocap split of the real clips (tune on train only)')
    args = parser.parse_args(argv)
    frames = args.frames or (150 if args.quick else 300)
    OUTPUT.mkdir(parents=True, exist_ok=True)
    cases = real_suite(args.quick, args.split) + ([] if args.real_only else suite(args.quick))
    tasks = [(case, sigma, frames) for sigma in SIGMAS for case in cases]
    started = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(run_case, tasks))
    else:
        results = [run_case(task) for task in tasks]
    rows = [row for result in results for row in result]
    real = [r for r in rows if r['case']['source'] == 'real']
    generated = [r for r in rows if r['case']['source'] != 'real']
    text = ['# Accuracy benchmark', '',
            f'{len(tasks) // len(SIGMAS)} sequences of up to {frames} frames '
            f'({frames / FPS:g} s) per noise level, h36m17 humans at 3-6 m; means over the '
            f'sequences. Ran in {time.perf_counter() - started:.0f} s.', '',
            '## Real motion capture (CMU, benchmark split: subjects never trained on)', '',
            table(real), '', '## Generators', '', table(generated), '',
            '## robust by motion source', '', per_source_table(rows), '',
            '## Real motion, per clip', '', per_clip_table(rows), '',
            '## Real motion, wrong side per part', '',
            per_part_table(rows, load_skeleton('h36m17').part_names), '',
            '![length error over time](length_error_over_time.png)', '',
            '![error vs sigma](error_vs_sigma.png)', '']
    (OUTPUT / 'accuracy.md').write_text('\n'.join(text))
    print('\n'.join(text), flush=True)
    plots(real or rows)  # the user's world when it is in the run
    return 0


if __name__ == '__main__':
    sys.exit(main())

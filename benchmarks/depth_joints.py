"""
Every joint's depth from a depth image: the robots' lookup against the node's evidence.

Known-truth people (``synthetic.make_motion``: walk, turn, wave, mixed, at 2.5, 3.5 and
4.5 m; 10 s at 30 fps) are seen by one 320x240 depth camera (f = 290 px) that also gives the
keypoints (1 px Gaussian noise, every joint reported, as a 2D detector does even for joints
hidden behind the body). The depth images are ray-cast from a capsule body over a floor
(``synthetic_depth.DepthRenderer``: self-occlusion, the surface in front of each joint), with
per-pixel noise sigma_z = 0.003 z^2 m (``synthetic_depth.add_depth_noise``, about 2 % of the
depth at 4 m), 3 % random holes, no return beyond the sensor's 10 m range (else the floor near
the horizon returns depths of kilometres, which no sensor gives and which would swell the
lookup's error) and 16UC1 millimetres.

Methods (per joint, over all frames):

* ``lookup``: the depth pixel at the keypoint, back-projected (what yolo_ros does); a hole or
  no return leaves the joint unplaced.
* ``lookup + 5 cm``: the same, 5 cm deeper (a surface is in front of the joint centre).
* ``node, evidence off``: the Pipeline (``reference_depth_source: depth_image``, method
  robust) with ``depth_image_joint_evidence: false``: only the reference depth comes from the
  image.
* ``node, evidence on``: the same with every joint's depth sample as evidence (the default).

Columns: MPJPE (mm) over the placed joints; placed share of all joints; wrong reflections
(share of parts whose end joint is on the wrong side of its ray's closest point, among parts
placed and not near side-on) for the node.

Run from the repository root: ``python -m benchmarks.depth_joints [--frames 300] [--jobs 2]
[--real]``; ``--real`` takes the mocap benchmark split's clips (each from its own azimuth, the
camera level at 0.9 m) instead of the synthetic motions; writes
``benchmarks/output/depth_joints.md``.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
import sys
import time
from typing import Dict, Iterable, List, Optional, Sequence

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.depth_source import GroundPlane
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton, Skeleton
from jointed_motion_ros.tools import synthetic, synthetic_depth
import numpy as np

OUTPUT = Path(__file__).resolve().parent / 'output'
MOTIONS = ('walk', 'turn', 'wave', 'mixed')
DISTANCES = (2.5, 3.5, 4.5)
FPS = 30.0
WIDTH, HEIGHT, FOCAL = 320, 240, 290.0
NOISE_PX = 1.0
DEPTH_NOISE = 0.003
"""sigma_z = DEPTH_NOISE * z^2 (m)."""
HOLES = 0.03
MAX_RANGE = 10.0
"""The sensor's range (m): the floor farther away (toward the horizon) gives no return."""
LOOKUP_PUSH = 0.05
METHODS = ('lookup', 'lookup + 5 cm', 'node, evidence off', 'node, evidence on')


def camera_info() -> CameraInfoData:
    """Return the CameraInfo of the depth camera (also the keypoints' camera)."""
    cx, cy = (WIDTH - 1) / 2.0, (HEIGHT - 1) / 2.0
    return CameraInfoData(width=WIDTH, height=HEIGHT, distortion_model='plumb_bob',
                          d=(0.0,) * 5, k=(FOCAL, 0.0, cx, 0.0, FOCAL, cy, 0.0, 0.0, 1.0),
                          r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                          p=(FOCAL, 0.0, cx, 0.0, 0.0, FOCAL, cy, 0.0, 0.0, 0.0, 1.0, 0.0))


def render_clip(skeleton: Skeleton, truth: np.ndarray, seed: int,
                holes: float = HOLES, noise: float = DEPTH_NOISE) -> List[np.ndarray]:
    """Return the spoilt depth images (m, NaN = invalid) of a clip, one per frame."""
    info = camera_info()
    renderer = synthetic_depth.DepthRenderer(CameraModel.from_camera_info(info), info.width,
                                             info.height,
                                             floor=GroundPlane(synthetic.CAMERA_HEIGHT),
                                             max_range=MAX_RANGE)
    rng = np.random.default_rng(1000 + seed)
    images = []
    for frame in truth:
        image = synthetic_depth.add_depth_noise(renderer.render(skeleton, frame), noise, rng)
        images.append(synthetic_depth.add_holes(image, holes, rng))
    return images


def lookup(camera: CameraModel, pixels: np.ndarray, image: np.ndarray,
           push: float = 0.0) -> np.ndarray:
    """Return (J, 3) joints: the depth pixel at each keypoint (16UC1 mm), ``push`` deeper."""
    out = np.full((len(pixels), 3), np.nan)
    _, directions = camera.rays(pixels, 1.0)
    for joint, (u, v) in enumerate(pixels):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        col, row = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        if 0 <= col < image.shape[1] and 0 <= row < image.shape[0]:
            z = image[row, col]
            if np.isfinite(z) and z > 0.0:
                z = round(z * 1000.0) * 0.001 + push
                out[joint] = directions[joint] * z
    return out


def run_node(skeleton: Skeleton, pixels: np.ndarray, confidences: np.ndarray,
             images: Sequence[np.ndarray], evidence: bool,
             options: Optional[Dict[str, object]] = None) -> np.ndarray:
    """Return (T, J, 3) joints the Pipeline publishes (NaN: unplaced or frame dropped)."""
    config = PipelineConfig(method='robust', reference_depth_source='depth_image')
    config.depth_image_joint_evidence = evidence
    for name, value in (options or {}).items():
        setattr(config, name, value)
    pipeline = Pipeline(config)
    pipeline.on_camera_info(camera_info())
    out = np.full((len(images), skeleton.num_joints, 3), np.nan)
    for t, image in enumerate(images):
        stamp = int(round((t + 1) * 1e9 / FPS))
        fields = synthetic_depth.image_fields(image, '16UC1')
        results = pipeline.on_depth_image(stamp, 'camera', **fields)
        results += pipeline.on_keypoints(stamp, 'camera', pixels[t], confidences[t])
        for result in results:
            out[t] = result.joints
    return out


def wrong_reflections(skeleton: Skeleton, truth: np.ndarray, joints: np.ndarray,
                      side_on: float = 0.08) -> tuple[int, int]:
    """
    Return (wrong, counted): parts whose placed end is on the other side than the truth's.

    A part's side is where its end joint lies against the closest point of the end's ray to
    the start joint, in the truth and in the placed joints alike (so a depth error common to
    the whole body is no wrong side); parts within ``side_on`` m of side-on are not counted.
    """
    true = synthetic.reflection_gaps(skeleton, truth)
    placed = synthetic.reflection_gaps(skeleton, joints)
    ok = np.isfinite(placed) & (np.abs(true) > side_on)
    return int(np.sum(ok & (np.sign(placed) != np.sign(true)))), int(ok.sum())


def score(truth: np.ndarray, joints: np.ndarray, pixels: np.ndarray) -> dict:
    """Return summed errors and counts of one method on one clip (``pixels``: keypoints)."""
    placed = np.isfinite(joints).all(axis=-1)
    error = np.linalg.norm(joints - truth, axis=-1)
    inside = (pixels[..., 0] >= -0.5) & (pixels[..., 0] <= WIDTH - 0.5) & \
        (pixels[..., 1] >= -0.5) & (pixels[..., 1] <= HEIGHT - 0.5)
    return {'error_sum': float(error[placed].sum()), 'placed': int(placed.sum()),
            'joints': int(placed.size), 'in_image': int(inside.sum()),
            'in_image_placed': int((inside & placed).sum())}


def run_clip(args) -> List[dict]:
    """Run every method on one clip (motion, distance, seed, frames)."""
    motion, distance, seed, frames = args
    skeleton = load_skeleton('h36m17')
    if motion.startswith('real:'):  # a clip of the mocap benchmark split
        from jointed_motion_ros.tools import mocap
        clip = next(c for c in mocap.load_clips(split='benchmark') if c.name == motion[5:])
        truth = mocap.in_view(clip.positions[:frames], skeleton, 0.9 * seed + distance,
                              distance=distance, height=synthetic.CAMERA_HEIGHT, pitch=0.0)
    else:
        truth = synthetic.make_motion(skeleton, np.array(synthetic.HUMAN_LENGTHS_H36M), frames,
                                      fps=FPS, motion=motion, distance=distance, seed=seed)
    camera = CameraModel.from_camera_info(camera_info())
    pixels, confidences, _ = synthetic.observe(camera, truth, noise_px=NOISE_PX, seed=seed)
    images = render_clip(skeleton, truth, seed)
    rows = []
    for method in METHODS:
        if method.startswith('lookup'):
            push = LOOKUP_PUSH if '5 cm' in method else 0.0
            joints = np.stack([lookup(camera, p, image, push)
                               for p, image in zip(pixels, images)])
        else:
            joints = run_node(skeleton, pixels, confidences, images, method.endswith('on'))
        row = score(truth, joints, pixels)
        row['wrong'], row['counted'] = wrong_reflections(skeleton, truth, joints)
        row.update(method=method, motion=motion, distance=distance)
        rows.append(row)
    return rows


def table(rows: Iterable[dict]) -> str:
    """Return the Markdown table: one line per method, summed over the clips."""
    rows = list(rows)
    lines = ['| method | MPJPE (mm) | placed | joints in the image placed | wrong reflections |',
             '| --- | ---: | ---: | ---: | ---: |']
    for method in METHODS:
        mine = [r for r in rows if r['method'] == method]
        placed = sum(r['placed'] for r in mine)
        error = 1000.0 * sum(r['error_sum'] for r in mine) / max(placed, 1)
        share = 100.0 * placed / max(sum(r['joints'] for r in mine), 1)
        counted = sum(r['counted'] for r in mine)
        wrong = 100.0 * sum(r['wrong'] for r in mine) / max(counted, 1)
        seen = 100.0 * sum(r['in_image_placed'] for r in mine) / \
            max(sum(r['in_image'] for r in mine), 1)
        lines.append(f'| {method} | {error:.0f} | {share:.1f} % | {seen:.2f} % | '
                     f'{wrong:.1f} % |')
    return '\n'.join(lines) + '\n'


def by_distance(rows: Iterable[dict]) -> str:
    """Return MPJPE (mm) per method and distance."""
    rows = list(rows)
    distances = sorted({r['distance'] for r in rows})
    lines = ['| method | ' + ' | '.join(f'{d:g} m' for d in distances) + ' |',
             '| --- |' + ' ---: |' * len(distances)]
    for method in METHODS:
        cells = []
        for distance in distances:
            mine = [r for r in rows if r['method'] == method and r['distance'] == distance]
            placed = sum(r['placed'] for r in mine)
            cells.append(f'{1000.0 * sum(r["error_sum"] for r in mine) / max(placed, 1):.0f}')
        lines.append(f'| {method} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    """Run the benchmark; print and write the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--seeds', type=int, default=1, help='clips per motion and distance')
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('--output', default=str(OUTPUT / 'depth_joints.md'))
    parser.add_argument('--real', action='store_true',
                        help='real motion capture (the mocap benchmark split) instead of the '
                             'synthetic motions')
    args = parser.parse_args(argv)
    started = time.monotonic()
    motions = MOTIONS
    if args.real:
        from jointed_motion_ros.tools import mocap
        motions = tuple('real:' + clip.name for clip in mocap.load_clips(split='benchmark'))
    jobs = [(motion, distance, seed, args.frames) for motion in motions
            for distance in DISTANCES for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = [row for result in pool.map(run_clip, jobs) for row in result]
    text = (f'# Joint depths from a depth image ({len(jobs)} clips x {args.frames} frames: '
            f'motions {", ".join(motions)} at {", ".join(f"{d:g}" for d in DISTANCES)} m; '
            f'{WIDTH}x{HEIGHT}, f = {FOCAL:g} px, {NOISE_PX:g} px keypoint noise, depth noise '
            f'{DEPTH_NOISE:g} z^2, {100 * HOLES:g} % holes)\n\n' + table(rows) +
            '\nMPJPE (mm) by distance:\n\n' + by_distance(rows))
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(text, encoding='utf-8')
    sys.stdout.write(text)
    sys.stdout.write(f'\n({time.monotonic() - started:.0f} s)\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())

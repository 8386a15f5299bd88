"""
How each reference depth source degrades: depth noise, holes, offsets, a wrong floor.

Every run goes through ``jointed_motion_ros.pipeline.Pipeline`` (the node's and the replay's
code path) with ``method: robust`` on known-truth people (``synthetic.make_motion``: walk,
turn, wave, mixed; 10 s at 30 fps, about 3.5 m away, 1 px keypoint noise) seen by the default
1280x720 camera (f = 1100 px):

* ``topic``: the true pelvis depth as a PointStamped, plus Gaussian noise of 1 % or 3 % of the
  distance per frame.
* ``depth_image``: a 640x360 16UC1 depth image (f = 550 px, scaled through
  ``depth_camera_info``) ray-cast from a capsule body over a floor
  (``synthetic_depth.DepthRenderer``: the sensor sees the surface, 0.11 m in front of the pelvis
  centre), with per-pixel noise of 1 % or 3 % of the distance (independent per pixel, so the
  window median averages it: real sensors' noise is partly correlated, see the ``+1 % frame``
  rows, which add one common error per frame), random dropouts and NaN holes on the torso.
  ``joints ref`` reads the pelvis only, ``joints auto`` takes the median of pelvis and hips.
* ``constant``: 3.5 m for every frame.
* ``ground_plane``: the true camera height (0.9 m) and pitch (0), or a height off by 1 % / 3 %,
  or a pitch off by 1 degree; chain ``side-on`` (default) or ``lengths`` (learned lengths),
  also with ``method: seed``, whose bounds only rise.

Columns: reference depth error over all solved frames (RMS and mean, mm); mean relative part
length error at the last frame (%); frames solved / frames. Each figure is the mean over the
four motions and ``--seeds`` sequences of each.

Run: ``python -m benchmarks.depth_sources [--frames 300] [--jobs 4]`` from the repository root;
writes ``benchmarks/output/depth_sources.md``.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import math
from pathlib import Path
import sys
import time

from jointed_motion_ros.camera import CameraInfoData, CameraModel
from jointed_motion_ros.depth_source import GroundPlane
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import synthetic, synthetic_depth
import numpy as np

OUTPUT = Path(__file__).resolve().parent / 'output'
MOTIONS = ('walk', 'turn', 'wave', 'mixed')
DISTANCE = 3.5
FPS = 30.0
NOISE_PX = 1.0
DEPTH_SIZE = (640, 360, 550.0)

CASES = [
    ('topic', 'exact', {}, {}),
    ('topic', 'noise 1 %', {}, {'frame_noise': 0.01}),
    ('topic', 'noise 3 %', {}, {'frame_noise': 0.03}),
    ('depth_image', 'exact, joints ref', {'depth_image_joints': ''}, {}),
    ('depth_image', 'exact, joints auto', {}, {}),
    ('depth_image', 'exact, offset 0', {'depth_image_offset': 0.0}, {}),
    ('depth_image', 'exact, offset 0.11 (true)', {'depth_image_offset': 0.11}, {}),
    ('depth_image', 'noise 1 %, joints ref', {'depth_image_joints': ''}, {'pixel_noise': 0.01}),
    ('depth_image', 'noise 1 %, joints auto', {}, {'pixel_noise': 0.01}),
    ('depth_image', 'noise 3 %, joints ref', {'depth_image_joints': ''}, {'pixel_noise': 0.03}),
    ('depth_image', 'noise 3 %, joints auto', {}, {'pixel_noise': 0.03}),
    ('depth_image', 'noise 3 % +1 % frame, joints ref', {'depth_image_joints': ''},
     {'pixel_noise': 0.03, 'frame_noise': 0.01}),
    ('depth_image', 'noise 3 % +1 % frame, joints auto', {},
     {'pixel_noise': 0.03, 'frame_noise': 0.01}),
    ('depth_image', 'holes, joints ref', {'depth_image_joints': ''}, {'holes': True}),
    ('depth_image', 'holes, joints auto', {}, {'holes': True}),
    ('depth_image', 'holes + noise 3 %, joints auto', {}, {'holes': True, 'pixel_noise': 0.03}),
    ('constant', '3.5 m', {'reference_depth': DISTANCE}, {}),
    ('ground_plane', 'exact, chain side-on', {}, {}),
    ('ground_plane', 'exact, chain lengths', {'ground_use_lengths': True}, {}),
    ('ground_plane', 'exact, chain side-on, method seed', {'method': 'seed'}, {}),
    ('ground_plane', 'exact, chain lengths, method seed',
     {'method': 'seed', 'ground_use_lengths': True}, {}),
    ('ground_plane', 'height +1 %', {}, {'height_error': 0.01}),
    ('ground_plane', 'height +3 %', {}, {'height_error': 0.03}),
    ('ground_plane', 'pitch +1 deg', {}, {'pitch_error': math.radians(1.0)}),
]
"""(source, condition, parameters, spoilers) of every row."""


def depth_info() -> CameraInfoData:
    """Return the depth camera's CameraInfo: half the colour resolution, same optical frame."""
    width, height, f = DEPTH_SIZE
    cx, cy = (width - 1) / 2.0 + 0.25, (height - 1) / 2.0 + 0.25   # (1280 / 2 - 0.5) / 2
    return CameraInfoData(width=width, height=height, distortion_model='plumb_bob',
                          d=(0.0,) * 5, k=(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0),
                          r=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
                          p=(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0))


def run_motion(args) -> list[dict]:
    """Run every case on one motion and seed; return one row per case."""
    motion, frames, seed = args
    skeleton = load_skeleton('h36m17')
    lengths = np.array(synthetic.HUMAN_LENGTHS_H36M)
    truth = synthetic.make_motion(skeleton, lengths, frames, fps=FPS, motion=motion,
                                  distance=DISTANCE, seed=seed)
    info, camera = synthetic.default_camera()
    pixels, confidences, depths = synthetic.observe(camera, truth, noise_px=NOISE_PX,
                                                    seed=seed)
    dinfo = depth_info()
    renderer = synthetic_depth.DepthRenderer(CameraModel.from_camera_info(dinfo), dinfo.width,
                                             dinfo.height,
                                             floor=GroundPlane(synthetic.CAMERA_HEIGHT))
    clean = [renderer.render(skeleton, frame) for frame in truth]
    rows = []
    for source, condition, params, spoil in CASES:
        rng = np.random.default_rng(7)
        config = PipelineConfig(method='robust', reference_depth_source=source,
                                ground_camera_height=synthetic.CAMERA_HEIGHT *
                                (1.0 + spoil.get('height_error', 0.0)),
                                ground_camera_pitch=spoil.get('pitch_error', 0.0),
                                ground_contact_height=synthetic.ANKLE_HEIGHT)
        for name, value in params.items():
            setattr(config, name, value)
        pipeline = Pipeline(config)
        pipeline.on_camera_info(info)
        pipeline.on_depth_camera_info(dinfo)
        errors = []
        last = None
        for t in range(frames):
            stamp = int(round((t + 1) * 1e9 / FPS))
            results = []
            if source == 'depth_image':
                image = clean[t]
                if spoil.get('pixel_noise'):
                    image = synthetic_depth.add_noise(image, spoil['pixel_noise'], rng)
                if spoil.get('frame_noise'):
                    image = image * (1.0 + spoil['frame_noise'] * rng.standard_normal())
                if spoil.get('holes'):
                    centre = renderer.camera.project(truth[t][[skeleton.reference]])[0]
                    image = synthetic_depth.add_holes(image, 0.2, rng,
                                                      centres=[centre] if t % 3 == 0 else [],
                                                      radius=5.0)
                results += pipeline.on_depth_image(
                    stamp, 'camera', **synthetic_depth.image_fields(image, '16UC1'))
            results += pipeline.on_keypoints(stamp, 'camera', pixels[t], confidences[t])
            if source == 'topic':
                noisy = depths[t] * (1.0 + spoil.get('frame_noise', 0.0) *
                                     rng.standard_normal())
                results += pipeline.on_depth(stamp, noisy)
            for result in results:
                errors.append(result.reference_depth - depths[t])
                last = result
        errors = np.array(errors) if errors else np.array([np.nan])
        final = last.lengths if last is not None else np.zeros_like(lengths)
        rows.append({'source': source, 'condition': condition, 'motion': motion,
                     'rms_mm': 1000.0 * float(np.sqrt(np.mean(errors ** 2))),
                     'mean_mm': 1000.0 * float(np.mean(errors)),
                     'length_pct': 100.0 * float(np.mean(np.abs(final - lengths) / lengths)),
                     'solved': pipeline.counters['frames_solved'], 'frames': frames})
    return rows


def table(rows: list[dict]) -> str:
    """Return the Markdown table: one line per case, means over the motions."""
    lines = ['| source | condition | depth error RMS (mm) | depth error mean (mm) | '
             'length error (%) | solved |', '| --- | --- | ---: | ---: | ---: | ---: |']
    for source, condition, _, _ in CASES:
        mine = [r for r in rows if r['source'] == source and r['condition'] == condition]
        solved = sum(r['solved'] for r in mine)
        total = sum(r['frames'] for r in mine)
        lines.append(f'| `{source}` | {condition} | {np.mean([r["rms_mm"] for r in mine]):.0f} '
                     f'| {np.mean([r["mean_mm"] for r in mine]):+.0f} | '
                     f'{np.mean([r["length_pct"] for r in mine]):.1f} | '
                     f'{100.0 * solved / max(total, 1):.0f} % |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    """Run the benchmark; print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--seeds', type=int, default=2, help='sequences per motion')
    parser.add_argument('--jobs', type=int, default=4)
    parser.add_argument('--output', default=str(OUTPUT / 'depth_sources.md'))
    args = parser.parse_args(argv)
    started = time.monotonic()
    jobs = [(motion, args.frames, seed) for motion in MOTIONS
            for seed in range(1, args.seeds + 1)]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = [row for result in pool.map(run_motion, jobs) for row in result]
    text = (f'# Reference depth sources (method robust, {args.seeds} x {args.frames} frames '
            f'per motion, motions {", ".join(MOTIONS)}, {DISTANCE} m, {NOISE_PX:g} px keypoint '
            'noise)\n\n' + table(rows))
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(text, encoding='utf-8')
    sys.stdout.write(text)
    sys.stdout.write(f'\n({time.monotonic() - started:.0f} s)\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())

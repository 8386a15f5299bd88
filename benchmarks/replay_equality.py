"""
Same input, same output: record what the replay and the Pipeline give, compare two records.

``dump OUT`` replays a set of generated bags (seed and robust; plain, distorted lens, missing
and hostile keypoints, bad depths, jittered and repeated stamps, a loop back in time,
orthographic, rectified keypoints, the constant, ground_plane and depth_image sources) and
drives the Pipeline directly with random hostile call sequences (changing and broken
camera_info too). Every output message's bytes, the summary (without the wall time), the
warnings, the counters and every FrameResult field go into the pickle ``OUT``. ``compare A B``
says whether two records are identical, else the largest float difference.

``bags OLD NEW [--frames N]`` compares the output bags two source trees write for one input
(``throughput.cached_bag(N)``), for each output storage: ``metadata.yaml`` (parsed and as
text), every sqlite3 row, the messages read back with rosbags ``AnyReader`` and with
``tools.bagfile``; exit 1 if anything differs.

Run from the repository root, with the code to record first on ``PYTHONPATH`` and ``-P`` (so
the current directory does not come first), e.g. an old copy from ``git archive``::

    PYTHONPATH=/tmp/old:. python -P -m benchmarks.replay_equality dump /tmp/a.pkl
    python -m benchmarks.replay_equality dump /tmp/b.pkl
    python -m benchmarks.replay_equality compare /tmp/a.pkl /tmp/b.pkl
    python -m benchmarks.replay_equality bags /tmp/old .

A tree from before ``jointed_motion_ros.tools`` existed is recorded too (its ``synthetic``,
``synthetic_depth`` and ``bagfile`` are found where they were).
"""

import argparse
import importlib
import io
import math
import os
from pathlib import Path
import pickle
import sqlite3
import subprocess
import sys
import tempfile
from types import ModuleType
from typing import Any, Dict, List

import numpy as np

BAGS = Path(tempfile.gettempdir()) / 'jointed_motion_ros-equality-bags'
F, WIDTH, HEIGHT = 1100.0, 1280, 720
START = 1_000_000_000_000
PERIOD = 33_333_333


BAG_CHILD = """
import sys
import jointed_motion_ros
if not jointed_motion_ros.__file__.startswith(sys.argv[4]):
    sys.exit(f'imported {jointed_motion_ros.__file__}, not the tree {sys.argv[4]}')
from jointed_motion_ros.replay import replay
replay(sys.argv[1], sys.argv[2], {'method': 'seed', 'state_file': ''},
       output_storage=sys.argv[3])
"""


def _tool(name: str) -> ModuleType:
    """Return ``jointed_motion_ros.tools.<name>``, or the same module of an older tree."""
    try:
        return importlib.import_module(f'jointed_motion_ros.tools.{name}')
    except ImportError:
        return importlib.import_module(f'jointed_motion_ros.{name}')


def _scene(frames: int, seed: int, distorted: bool = False, projection: str = 'perspective'):
    from jointed_motion_ros.skeleton import load_skeleton
    synthetic = _tool('synthetic')
    skeleton = load_skeleton('h36m17')
    joints = synthetic.make_motion(skeleton, synthetic.HUMAN_LENGTHS_H36M, frames,
                                   motion='mixed', seed=seed)
    info, camera = synthetic.default_camera(WIDTH, HEIGHT, F, distorted=distorted,
                                            projection=projection)
    pixels, confidences, depths = synthetic.observe(camera, joints, noise_px=1.0, seed=seed,
                                                    reference=skeleton, occlusion=0.05)
    return skeleton, info, joints, pixels, confidences, depths


def _hostile(pixels, confidences, depths, rng):
    """Break a share of the frames: NaN, inf, huge pixels; odd confidences; bad depths."""
    pixels, confidences, depths = pixels.copy(), confidences.copy(), np.array(depths)
    frames, joints = confidences.shape
    for t in range(frames):
        kind = rng.integers(0, 12)
        j = rng.integers(0, joints)
        if kind == 0:
            pixels[t, j] = np.nan
        elif kind == 1:
            pixels[t, j, rng.integers(0, 2)] = rng.choice([np.inf, -np.inf, 1e300, -1e300])
        elif kind == 2:
            confidences[t, j] = rng.choice([np.nan, -1.0, 2.0, 0.2, np.inf])
        elif kind == 3:
            depths[t] = rng.choice([np.nan, -1.0, 0.0, np.inf, 1e300])
        elif kind == 4:
            pixels[t, 0] = np.nan  # the reference joint
        elif kind == 5:
            pixels[t, j] = pixels[t, 0]  # a zero-length part
    return pixels, confidences, depths


def _bag(name: str, make) -> Path:
    path = BAGS / name
    if not (path / 'metadata.yaml').exists():
        BAGS.mkdir(parents=True, exist_ok=True)
        partial = BAGS / f'{name}.partial'
        if partial.exists():
            import shutil
            shutil.rmtree(partial)
        make(partial)
        partial.rename(path)
    return path


def _plain(frames: int, seed: int, distorted: bool = False, hostile: bool = False,
           jitter: bool = False, projection: str = 'perspective', camera: bool = True,
           **options):
    def make(path: Path) -> None:
        write_input_bag = _tool('bagfile').write_input_bag
        _, info, _, pixels, confidences, depths = _scene(frames, seed, distorted, projection)
        rng = np.random.default_rng(seed)
        stamps = [START + t * PERIOD for t in range(frames)]
        offsets = None
        if hostile:
            pixels, confidences, depths = _hostile(pixels, confidences, depths, rng)
        if jitter:
            offsets = [int(rng.choice([0, 1_000_000, -3_000_000, 7_000_000, 40_000_000]))
                       for _ in range(frames)]
            for t in range(frames):
                if t % 97 == 5:
                    stamps[t] = stamps[t - 1]  # a repeated stamp
                elif t % 131 == 7:
                    stamps[t] = stamps[t - 3] - 5_000_000  # out of order
            half = frames // 2
            for t in range(half, frames):  # the bag loops: time jumps back
                stamps[t] = START + (t - half) * PERIOD + 1_000
        write_input_bag(path, camera_info=info if camera else None, stamps_ns=stamps,
                        pixels=pixels,
                        confidences=confidences, depths=depths, frame_id='camera_optical_frame',
                        depth_stamp_offsets_ns=offsets, **options)
    return make


def _rectified(frames: int, seed: int):
    def make(path: Path) -> None:
        write_input_bag = _tool('bagfile').write_input_bag
        from jointed_motion_ros.camera import CameraInfoData, CameraModel
        skeleton, _, joints, _, _, _ = _scene(frames, seed)
        a = 0.05
        r = (math.cos(a), 0.0, math.sin(a), 0.0, 1.0, 0.0, -math.sin(a), 0.0, math.cos(a))
        info = CameraInfoData(
            width=WIDTH, height=HEIGHT, distortion_model='plumb_bob',
            d=(-0.2, 0.05, 0.0, 0.0, 0.0), k=(F, 0.0, 640.0, 0.0, F, 360.0, 0.0, 0.0, 1.0),
            r=r, p=(1000.0, 0.0, 600.0, -50.0, 0.0, 1000.0, 350.0, 0.0, 0.0, 0.0, 1.0, 0.0))
        camera = CameraModel.from_camera_info(info, keypoints_rectified=True)
        pixels = camera.project(joints)
        confidences = np.where(np.isfinite(pixels).all(axis=-1), 0.9, 0.0)
        depths = joints[:, skeleton.reference, 2]
        write_input_bag(path, camera_info=info, stamps_ns=[START + t * PERIOD
                                                           for t in range(frames)],
                        pixels=pixels, confidences=confidences, depths=depths,
                        frame_id='cam', camera_info_every_frame=False)
    return make


def _depth_images(frames: int, seed: int):
    def make(path: Path) -> None:
        synthetic_depth = _tool('synthetic_depth')
        write_input_bag = _tool('bagfile').write_input_bag
        from jointed_motion_ros.camera import CameraInfoData, CameraModel
        _, info, joints, pixels, confidences, _ = _scene(frames, seed)
        scale = 0.5
        width, height = int(WIDTH * scale), int(HEIGHT * scale)
        f = info.k[0] * scale
        cx, cy = (info.k[2] + 0.5) * scale - 0.5, (info.k[5] + 0.5) * scale - 0.5
        dinfo = CameraInfoData(width=width, height=height, distortion_model='plumb_bob',
                               d=(0.0,) * 5, k=(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0),
                               r=info.r,
                               p=(f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0))
        renderer = synthetic_depth.DepthRenderer(CameraModel.from_camera_info(dinfo), width,
                                                 height)
        rng = np.random.default_rng(seed)
        images = [synthetic_depth.image_fields(synthetic_depth.add_holes(
            renderer.render_patches(frame, half=3), 0.1, rng), '16UC1') for frame in joints]
        write_input_bag(path, camera_info=info, stamps_ns=[START + t * PERIOD
                                                           for t in range(frames)],
                        pixels=pixels, confidences=confidences, depths=None,
                        frame_id='camera_optical_frame', depth_images=images,
                        depth_camera_info=dinfo)
    return make


GROUND = {'reference_depth_source': 'ground_plane', 'ground_camera_height': 1.2,
          'ground_camera_pitch': 0.1}
REPLAYS = [
    # name, bag name, bag maker, parameter values
    ('seed_plain', 'plain', _plain(3000, 1), {'method': 'seed'}),
    ('robust_plain', 'plain', _plain(3000, 1), {'method': 'robust'}),
    ('seed_distorted', 'distorted', _plain(1500, 2, distorted=True), {'method': 'seed'}),
    ('robust_distorted', 'distorted', _plain(1500, 2, distorted=True), {'method': 'robust'}),
    ('seed_hostile', 'hostile', _plain(2000, 3, hostile=True), {'method': 'seed'}),
    ('seed_hostile_conf', 'hostile', _plain(2000, 3, hostile=True),
     {'method': 'seed', 'confidence_threshold': 0.5}),
    ('robust_hostile', 'hostile', _plain(2000, 3, hostile=True), {'method': 'robust'}),
    ('seed_jitter', 'jitter', _plain(2000, 4, hostile=True, jitter=True), {'method': 'seed'}),
    ('robust_jitter', 'jitter', _plain(2000, 4, hostile=True, jitter=True),
     {'method': 'robust'}),
    ('seed_ortho', 'ortho', _plain(1000, 5, projection='orthographic'),
     {'method': 'seed', 'projection': 'orthographic'}),
    ('seed_rectified', 'rectified', _rectified(800, 6),
     {'method': 'seed', 'keypoints_rectified': True}),
    ('seed_constant', 'plain', _plain(3000, 1),
     {'method': 'seed', 'reference_depth_source': 'constant', 'reference_depth': 4.0}),
    ('seed_ground', 'plain', _plain(3000, 1), dict(GROUND, method='seed')),
    ('seed_ground_lengths', 'plain', _plain(3000, 1),
     dict(GROUND, method='seed', ground_use_lengths=True)),
    ('seed_fallback', 'nocam', _plain(500, 7, camera=False),
     {'method': 'seed', 'fx': 1000.0, 'fy': 1050.0, 'cx': 600.0, 'cy': 300.0}),
    ('seed_depth_image', 'depth_image', _depth_images(300, 8),
     {'method': 'seed', 'reference_depth_source': 'depth_image'}),
]


def record_replay(bag: Path, values: Dict[str, Any]) -> Dict[str, Any]:
    """Replay ``bag``; return every output message, the summary and the warnings."""
    from jointed_motion_ros.replay import replay, ReplayError
    from rosbags.rosbag2 import Reader
    warnings = io.StringIO()
    with tempfile.TemporaryDirectory() as directory:
        out = Path(directory) / 'out'
        try:
            summary = replay(str(bag), str(out), dict(values, state_file=''),
                             warnings=warnings, verbose=True)
        except ReplayError as error:
            return {'error': (error.exit_code, str(error)), 'warnings': warnings.getvalue()}
        messages = []
        with Reader(out) as reader:
            for conn, bag_time, raw in reader.messages():
                messages.append((conn.topic, bag_time, bytes(raw)))
    text = '\n'.join(line for line in summary.text().splitlines()
                     if not line.startswith('  wall time'))
    text = text.replace(str(bag), 'BAG').replace(str(out), 'OUT')
    return {'messages': messages, 'summary': text,
            'warnings': warnings.getvalue(), 'counters': summary.counters}


def _camera_infos(rng) -> List[Any]:
    from jointed_motion_ros.camera import CameraInfoData
    eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    k = (F, 0.0, 640.0, 0.0, F, 360.0, 0.0, 0.0, 1.0)
    p = (F, 0.0, 640.0, 0.0, 0.0, F, 360.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    a = 0.1
    rot = (math.cos(a), -math.sin(a), 0.0, math.sin(a), math.cos(a), 0.0, 0.0, 0.0, 1.0)
    infos = [
        CameraInfoData(WIDTH, HEIGHT, 'plumb_bob', (0.0,) * 5, k, eye, p),
        CameraInfoData(WIDTH, HEIGHT, 'plumb_bob', (-0.28, 0.09, 0.0008, -0.0005, -0.012), k,
                       eye, p),
        CameraInfoData(WIDTH, HEIGHT, 'rational_polynomial',
                       (0.1, 0.01, 0.001, 0.0, 0.0, 0.05, 0.0, 0.0), k, rot, p),
        CameraInfoData(WIDTH, HEIGHT, 'equidistant', (0.05, 0.01, 0.0, 0.0), k, eye, p),
        CameraInfoData(WIDTH, HEIGHT, '', (), k, (0.0,) * 9, p, binning_x=2, binning_y=2,
                       roi_x_offset=10, roi_y_offset=20),
        CameraInfoData(WIDTH, HEIGHT, 'plumb_bob', (0.0,) * 5, (0.0,) * 9, eye, p),  # bad
        CameraInfoData(WIDTH, HEIGHT, 'plumb_bob', (0.0,) * 5,
                       (F, 0.0, 640.0, 0.0, F, 360.0, 0.0, 0.0, 0.0), eye, p),  # bad
        CameraInfoData(WIDTH, HEIGHT, 'weird', (1.0,), k, eye, p),  # bad
        CameraInfoData(WIDTH, HEIGHT, 'plumb_bob', (0.0,) * 5,
                       (F, 2.0, 600.0, 0.0, 900.0, 300.0, 0.0, 0.0, 1.0), eye, p),
    ]
    return infos


def trace_pipeline(values: Dict[str, Any], seed: int, steps: int) -> Dict[str, Any]:
    """Drive a Pipeline with a random hostile call sequence; record everything it gives."""
    from jointed_motion_ros.parameters import config_from_values
    from jointed_motion_ros.pipeline import Pipeline
    rng = np.random.default_rng(seed)
    logs: List[tuple] = []
    pipeline = Pipeline(config_from_values(dict(values, state_file='')),
                        log=lambda level, message: logs.append((level, message)))
    _, _, _, pixels, confidences, depths = _scene(steps, seed)
    pixels, confidences, depths = _hostile(pixels, confidences, depths, rng)
    infos = _camera_infos(rng)
    results = []
    stamp = START
    for t in range(steps):
        event = rng.integers(0, 40)
        if event == 0:
            pipeline.on_camera_info(infos[rng.integers(0, len(infos))])
        elif event == 1:
            stamp -= int(rng.choice([PERIOD, 2_000_000_000]))
        elif event == 2:
            results += pipeline.on_keypoints(stamp, 'cam', pixels[t][:-1], confidences[t][:-1])
        elif event == 3:
            pipeline.reset()
        elif event == 4:
            results += pipeline.on_keypoints(stamp, 'cam', pixels[t], confidences[t],
                                             now_ns=stamp - 10_000_000_000)
        stamp += PERIOD
        shift = int(rng.choice([0, 0, 0, 2_000_000, -4_000_000, 9_000_000]))
        now = stamp + 1000 if rng.random() < 0.5 else None
        if rng.random() < 0.5:
            results += pipeline.on_depth(stamp + shift, depths[t], now)
            results += pipeline.on_keypoints(stamp, 'cam', pixels[t], confidences[t], now)
        else:
            results += pipeline.on_keypoints(stamp, 'cam', pixels[t], confidences[t], now)
            results += pipeline.on_depth(stamp + shift, depths[t], now)
    pipeline.close()
    frames = [(r.stamp_ns, r.frame_id, r.joints, r.orientations, r.lengths, r.lower_bounds,
               r.uncertainty, r.placed, r.reference_depth, r.joints.dtype,
               r.orientations.dtype, r.placed.dtype) for r in results]
    return {'frames': frames, 'logs': logs, 'counters': pipeline.counters,
            'lengths': pipeline.solver.lengths}


TRACES = [
    ('trace_seed', {'method': 'seed', 'fx': F, 'fy': F, 'cx': 640.0, 'cy': 360.0}, 11, 6000),
    ('trace_seed_nocam', {'method': 'seed'}, 12, 3000),
    ('trace_seed_conf', {'method': 'seed', 'confidence_threshold': 0.5, 'fx': F, 'fy': F,
                         'cx': 640.0, 'cy': 360.0}, 13, 3000),
    ('trace_seed_rectified', {'method': 'seed', 'keypoints_rectified': True}, 14, 3000),
    ('trace_seed_ortho', {'method': 'seed', 'projection': 'orthographic', 'fx': F, 'fy': F,
                          'cx': 640.0, 'cy': 360.0}, 15, 3000),
    ('trace_robust', {'method': 'robust', 'fx': F, 'fy': F, 'cx': 640.0, 'cy': 360.0}, 16,
     1500),
]


def dump(path: str, only: str = '') -> None:
    """Record every scenario (or those whose name contains ``only``) into ``path``."""
    record: Dict[str, Any] = {}
    for name, bag_name, make, values in REPLAYS:
        if only in name:
            record[name] = record_replay(_bag(bag_name, make), values)
            print(name, len(record[name].get('messages', ())), 'messages', file=sys.stderr)
    for name, values, seed, steps in TRACES:
        if only in name:
            record[name] = trace_pipeline(values, seed, steps)
            print(name, len(record[name]['frames']), 'frames', file=sys.stderr)
    with open(path, 'wb') as stream:
        pickle.dump(record, stream)


def _floats_of(raw: bytes) -> np.ndarray:
    start = 4 + (len(raw) - 4) % 8  # the tail of 8-aligned doubles (CDR offsets from 4)
    return np.frombuffer(raw, dtype='<f8', offset=start)


def _diff(a: Any, b: Any, where: str, worst: List[tuple]) -> bool:
    """Return True if identical; record the float difference where only floats differ."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            worst.append((math.inf, where + ' shape/dtype'))
            return False
        if np.array_equal(a, b, equal_nan=a.dtype.kind == 'f'):
            return True
        if a.dtype.kind == 'f' and np.array_equal(np.isnan(a), np.isnan(b)):
            worst.append((float(np.nanmax(np.abs(a - b))), where))
        else:
            worst.append((math.inf, where))
        return False
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            worst.append((math.inf, f'{where} length {len(a)} != {len(b)}'))
            return False
        same = True
        for i, (x, y) in enumerate(zip(a, b)):
            same &= _diff(x, y, f'{where}[{i}]', worst)
        return same
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            worst.append((math.inf, f'{where} keys {sorted(set(a) ^ set(b))}'))
            return False
        same = True
        for key in a:
            same &= _diff(a[key], b[key], f'{where}.{key}', worst)
        return same
    if isinstance(a, bytes) and isinstance(b, bytes):
        if a == b:
            return True
        if len(a) == len(b) and a[:24] == b[:24]:  # same stamp and frame_id size
            return _diff(_floats_of(a), _floats_of(b), where, worst)
        worst.append((math.inf, where + ' bytes'))
        return False
    if isinstance(a, float) and isinstance(b, float):
        if a == b or (math.isnan(a) and math.isnan(b)):
            return True
        worst.append((abs(a - b), where))
        return False
    if a != b:
        worst.append((math.inf, f'{where}: {a!r} != {b!r}'[:300]))
        return False
    return True


def compare(path_a: str, path_b: str) -> int:
    """Print per scenario: identical, or the largest float difference; 0 if all identical."""
    with open(path_a, 'rb') as stream:
        a = pickle.load(stream)
    with open(path_b, 'rb') as stream:
        b = pickle.load(stream)
    status = 0
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f'{name}: only in one record')
            status = 1
            continue
        worst: List[tuple] = []
        if _diff(a[name], b[name], name, worst):
            print(f'{name}: identical')
            continue
        status = 1
        worst.sort(key=lambda item: -item[0])
        print(f'{name}: {len(worst)} differences, largest {worst[0][0]:.3g} at {worst[0][1]}')
    return status


def _replay_in(tree: str, bag: Path, out: Path, storage: str) -> None:
    """Replay ``bag`` into ``out`` in a fresh process importing ``tree``'s package."""
    out.parent.mkdir(parents=True)
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    # -P: no current directory first on sys.path, where this repository's own package
    # would shadow the tree's (the child checks which one it imported)
    subprocess.run([sys.executable, '-P', '-c', BAG_CHILD, str(bag), str(out), storage,
                    str(Path(tree).resolve())], env=env, check=True)


def _tables(out: Path) -> dict:
    (db,) = out.glob('*.db3')
    with sqlite3.connect(db) as conn:
        return {table: conn.execute(f'SELECT * FROM {table} ORDER BY rowid').fetchall()
                for table in ('schema', 'metadata', 'topics', 'message_definitions',
                              'messages')}


def _read_back(out: Path) -> list:
    from rosbags.highlevel import AnyReader
    with AnyReader([out]) as reader:
        return [(c.topic, c.msgtype, c.msgcount, t, bytes(raw))
                for c, t, raw in reader.messages()]


def _bag_checks(outs: Dict[str, Path], storage: str) -> Dict[str, bool]:
    """Return each comparison of the two trees' output bags and whether it held."""
    import yaml
    from jointed_motion_ros.tools.bagfile import read_joints_headers, read_output_bag
    texts = [(outs[n] / 'metadata.yaml').read_text() for n in ('old', 'new')]
    checks = {'metadata.yaml text': texts[0] == texts[1],
              'metadata.yaml parsed': yaml.safe_load(texts[0]) == yaml.safe_load(texts[1]),
              'AnyReader messages': _read_back(outs['old']) == _read_back(outs['new'])}
    old_read, new_read = (read_output_bag(outs[n]) for n in ('old', 'new'))
    checks['bagfile.read_output_bag'] = all(
        np.array_equal(a, b, equal_nan=True) for a, b in zip(old_read, new_read))
    checks['bagfile.read_joints_headers'] = (read_joints_headers(outs['old'])
                                             == read_joints_headers(outs['new']))
    if storage == 'sqlite3':
        checks['sqlite3 rows'] = _tables(outs['old']) == _tables(outs['new'])
    return checks


def bags(old: str, new: str, frames: int) -> int:
    """Replay one bag with both trees, per storage; print what differs; 1 if anything does."""
    from benchmarks.throughput import cached_bag
    bag = cached_bag(frames)
    same = True
    with tempfile.TemporaryDirectory() as directory:
        for storage in ('sqlite3', 'mcap'):
            outs = {}
            for name, tree in (('old', old), ('new', new)):
                outs[name] = Path(directory) / f'{name}-{storage}' / 'out'  # one name
                _replay_in(tree, bag, outs[name], storage)
            for check, ok in _bag_checks(outs, storage).items():
                print(f'{storage:8s} {check:28s} {"identical" if ok else "DIFFERENT"}')
                same = same and ok
    return 0 if same else 1


def main(argv: List[str]) -> int:
    """Dump, compare or bags (see the module docstring)."""
    parser = argparse.ArgumentParser(prog='python -m benchmarks.replay_equality',
                                     description=__doc__.split('\n\n')[0].strip())
    commands = parser.add_subparsers(dest='command', required=True)
    dump_parser = commands.add_parser('dump', help='record every scenario into a pickle')
    dump_parser.add_argument('out')
    dump_parser.add_argument('only', nargs='?', default='',
                             help='only the scenarios whose name contains this')
    compare_parser = commands.add_parser('compare', help='compare two records')
    compare_parser.add_argument('a')
    compare_parser.add_argument('b')
    bags_parser = commands.add_parser('bags', help="compare two trees' output bags")
    bags_parser.add_argument('old')
    bags_parser.add_argument('new')
    bags_parser.add_argument('--frames', type=int, default=1000)
    args = parser.parse_args(argv)
    if args.command == 'dump':
        dump(args.out, args.only)
        return 0
    if args.command == 'compare':
        return compare(args.a, args.b)
    return bags(args.old, args.new, args.frames)


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))

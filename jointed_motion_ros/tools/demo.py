"""
Demo: a moving humanoid, seen by a camera, replayed through ``jointed_motion_replay``.

``python -m jointed_motion_ros.tools.demo --output DIR [--frames N]`` generates a synthetic
bag (exact and ~2 px noisy keypoints of a known skeleton), replays it with the replay tool's own
function (:func:`jointed_motion_ros.replay.replay`, the code path of the command line) for the
``seed`` and ``robust`` methods, prints the recovered part lengths beside the truth and writes
PNG plots: ``length_convergence.png`` (relative length error against frame) and
``skeleton_3d.png`` (one frame's 3D skeleton next to the truth). Everything it writes is under DIR.
"""

import argparse
from dataclasses import dataclass
from pathlib import Path
import shutil
import sys
import time
from typing import Dict, List, Optional, Sequence, TextIO

from jointed_motion_ros.errors import JointedMotionError
from jointed_motion_ros.replay import replay, ReplaySummary
from jointed_motion_ros.skeleton import load_skeleton, Skeleton
from jointed_motion_ros.tools.bagfile import read_output_bag, write_input_bag
import numpy as np

SKELETON = 'h36m17'
FPS = 30.0
FRAME_ID = 'camera_optical_frame'
DATASETS = (('exact', 0.0), ('noisy', 2.0))
MARKER = '.jointed_motion_ros_demo'


@dataclass
class Run:
    """One replay of one dataset with one method, and what came out."""

    method: str
    dataset: str
    summary: ReplaySummary
    frames: np.ndarray
    """(T,) input frame index of each solved frame."""
    joints: np.ndarray
    lengths: np.ndarray
    joint_error: float = float('nan')
    """Mean distance (m) of the placed joints to the truth, over all solved frames."""

    @property
    def label(self) -> str:
        """Return 'method/dataset'."""
        return f'{self.method}/{self.dataset}'


def robust_available() -> bool:
    """Tell whether the robust solver can be imported yet."""
    try:
        from jointed_motion_ros.solvers import robust  # noqa: F401
    except ImportError:
        return False
    return True


def truth_lengths(skeleton: Skeleton) -> np.ndarray:
    """Return the synthetic adult's part lengths in the skeleton's part order."""
    from jointed_motion_ros.tools.synthetic import HUMAN_LENGTHS_H36M
    if isinstance(HUMAN_LENGTHS_H36M, dict):
        return np.array([HUMAN_LENGTHS_H36M[name] for name in skeleton.part_names], dtype=float)
    return np.asarray(HUMAN_LENGTHS_H36M, dtype=float).reshape(skeleton.num_parts)


def relative_errors(lengths: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Return (lengths - truth) / truth, elementwise (NaN where a length is unknown)."""
    return (np.asarray(lengths, dtype=float) - truth) / truth


def format_table(skeleton: Skeleton, truth: np.ndarray, runs: Sequence[Run]) -> str:
    """Return the table of final recovered lengths beside the truth, with relative errors."""
    width = max(len(name) for name in skeleton.part_names + ('mean |error|',))
    head = f'{"part":<{width}}  {"truth m":>7}' + ''.join(f'  {run.label:>16}' for run in runs)
    lines = [head, '-' * len(head)]
    finals = [run.lengths[-1] if len(run.lengths) else np.full(len(truth), np.nan)
              for run in runs]
    for k, name in enumerate(skeleton.part_names):
        cells = ''
        for final in finals:
            error = 100.0 * relative_errors(final[k], truth[k])
            cells += f'  {final[k]:7.4f} {error:+7.1f}%'
        lines.append(f'{name:<{width}}  {truth[k]:7.4f}{cells}')
    lines.append('-' * len(head))
    means = ''.join(f'  {"":7} {100.0 * np.nanmean(np.abs(relative_errors(f, truth))):7.1f}%'
                    for f in finals)
    lines.append(f'{"mean |error|":<{width}}  {"":7}{means}')
    joints = ''.join(f'  {"":7} {100.0 * run.joint_error:6.1f}cm' for run in runs)
    lines.append(f'{"joint error":<{width}}  {"":7}{joints}')
    return '\n'.join(lines)


def plot_convergence(path: Path, skeleton: Skeleton, truth: np.ndarray,
                     runs: Sequence[Run]) -> None:
    """Plot relative length error against frame: per part (thin) and mean |error| (bold)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    methods = sorted({run.method for run in runs}, key=[r.method for r in runs].index)
    datasets = [name for name, _ in DATASETS]
    fig, axes = plt.subplots(len(datasets), len(methods), figsize=(6 * len(methods), 7),
                             squeeze=False, sharex=True)
    for run in runs:
        ax = axes[datasets.index(run.dataset)][methods.index(run.method)]
        errors = 100.0 * relative_errors(run.lengths, truth)
        for k in range(skeleton.num_parts):
            ax.plot(run.frames, errors[:, k], lw=0.6, alpha=0.5)
        with np.errstate(all='ignore'):
            mean = np.nanmean(np.abs(errors), axis=1) if len(errors) else errors[:, 0]
        ax.plot(run.frames, mean, color='k', lw=2.0, label='mean |error|')
        ax.axhline(0.0, color='grey', lw=0.8)
        ax.set_ylim(-50, 50)
        ax.set_title(f'{run.method}, {run.dataset} keypoints')
        ax.set_ylabel('length error (%)')
        ax.legend(loc='upper right', fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel('frame')
    fig.suptitle('Recovered part lengths converging to the truth (one thin line per part)')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_skeleton(path: Path, skeleton: Skeleton, truth_joints: np.ndarray,
                  runs: Sequence[Run], frame: int) -> None:
    """Plot one frame's recovered 3D skeletons (one panel per dataset) over the truth."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    datasets = [name for name, _ in DATASETS]
    colours = {'seed': 'tab:blue', 'robust': 'tab:red'}
    fig = plt.figure(figsize=(6 * len(datasets), 6))
    for i, dataset in enumerate(datasets):
        ax = fig.add_subplot(1, len(datasets), i + 1, projection='3d')
        _draw(ax, skeleton, truth_joints[frame], 'k', '--', 'truth')
        for run in runs:
            if run.dataset != dataset:
                continue
            row = np.nonzero(run.frames == frame)[0]
            if len(row):
                _draw(ax, skeleton, run.joints[row[0]], colours.get(run.method, 'tab:green'),
                      '-', run.method)
        ax.set_title(f'frame {frame}, {dataset} keypoints')
        ax.set_xlabel('x (m)')
        ax.set_ylabel('z (m, depth)')
        ax.set_zlabel('-y (m, up)')
        _equal_axes(ax, truth_joints[frame])
        ax.view_init(elev=15.0, azim=-55.0)  # from beside the camera, depth errors visible
        ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _draw(ax, skeleton: Skeleton, joints: np.ndarray, colour: str, style: str,
          label: str) -> None:
    """Draw bones of one skeleton, optical frame shown as (x, z, -y) so that up is up."""
    first = True
    for a, b in skeleton.part_joints:
        seg = joints[[a, b]]
        if not np.all(np.isfinite(seg)):
            continue
        ax.plot(seg[:, 0], seg[:, 2], -seg[:, 1], style, color=colour, lw=2,
                label=label if first else None)
        first = False


def _equal_axes(ax, joints: np.ndarray) -> None:
    shown = joints[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    centre = np.nanmean(shown, axis=0)
    half = 0.6 * np.nanmax(np.ptp(shown, axis=0))
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)


def make_bags(bag_dir: Path, skeleton: Skeleton, truth: np.ndarray, frames: int,
              motion: str, seed: int) -> tuple[np.ndarray, Dict[str, Path], List[int]]:
    """Write the exact and noisy input bags; return truth joints, bag paths, stamps."""
    from jointed_motion_ros.tools.synthetic import default_camera, make_motion, observe
    info, camera = default_camera()
    joints = make_motion(skeleton, truth, frames, fps=FPS, motion=motion, seed=seed)
    stamps = [1_700_000_000_000_000_000 + int(round(t * 1e9 / FPS)) for t in range(frames)]
    bags = {}
    for name, noise in DATASETS:
        pixels, confidences, depths = observe(camera, joints, noise_px=noise, seed=seed,
                                              reference=skeleton)
        bags[name] = bag_dir / f'input_{name}'
        write_input_bag(bags[name], info, stamps, pixels, confidences, depths, FRAME_ID)
    return joints, bags, stamps


def run_demo(output: Path, frames: int = 600, motion: str = 'mixed', seed: int = 0,
             stream: Optional[TextIO] = None) -> Dict[str, Path]:
    """Run the whole demo into ``output``; return the files written (name -> path)."""
    stream = sys.stdout if stream is None else stream
    started = time.monotonic()
    skeleton = load_skeleton(SKELETON)
    truth = truth_lengths(skeleton)
    output.mkdir(parents=True, exist_ok=True)
    bag_dir = output / 'bags'
    if bag_dir.exists():
        if not (bag_dir / MARKER).exists():
            raise JointedMotionError(f'{bag_dir} exists and was not written by the demo; '
                                     'not replacing it')
        shutil.rmtree(bag_dir)  # the demo's own bags of an earlier run
    bag_dir.mkdir()
    (bag_dir / MARKER).write_text('bags written by python -m jointed_motion_ros.tools.demo\n')
    truth_joints, bags, stamps = make_bags(bag_dir, skeleton, truth, frames, motion, seed)
    methods = ['seed'] + (['robust'] if robust_available() else [])
    print(f'demo: {frames} frames ({frames / FPS:.1f} s at {FPS:.0f} fps) of a {motion} '
          f'{SKELETON} humanoid, keypoints exact and with '
          f'{DATASETS[1][1]:.0f} px noise', file=stream)
    if 'robust' not in methods:
        print('demo: the robust solver is not available yet; showing the seed method only',
              file=stream)
    runs: List[Run] = []
    stamp_array = np.array(stamps, dtype=np.int64)
    for method in methods:
        for dataset, _ in DATASETS:
            out = bag_dir / f'output_{method}_{dataset}'
            summary = replay(str(bags[dataset]), str(out),
                             {'method': method, 'state_file': '', 'skeleton': SKELETON})
            out_stamps, joints, lengths = read_output_bag(out)
            frames_solved = np.searchsorted(stamp_array, out_stamps)
            error = np.linalg.norm(joints - truth_joints[frames_solved], axis=-1)
            runs.append(Run(method, dataset, summary, frames_solved, joints, lengths,
                            float(np.nanmean(error)) if np.isfinite(error).any() else np.nan))
            print(f'demo: replayed {dataset} keypoints with method {method}: '
                  f'{summary.frames_solved}/{summary.frames_read} frames solved, '
                  f'{summary.frames_per_second:.0f} frames/s', file=stream)
    print('', file=stream)
    print('Recovered part lengths (m) after the last frame, relative error to the truth;',
          file=stream)
    print('joint error = mean distance of the placed joints to the truth over all frames:',
          file=stream)
    print(format_table(skeleton, truth, runs), file=stream)
    files = {'length_convergence': output / 'length_convergence.png',
             'skeleton_3d': output / 'skeleton_3d.png'}
    plot_convergence(files['length_convergence'], skeleton, truth, runs)
    plot_skeleton(files['skeleton_3d'], skeleton, truth_joints, runs, frame=frames - 1)
    print('', file=stream)
    print(f'demo: plots  {files["length_convergence"]}', file=stream)
    print(f'             {files["skeleton_3d"]}', file=stream)
    print(f'demo: bags   {bag_dir} (input_*, output_<method>_<dataset>)', file=stream)
    print(f'demo: done in {time.monotonic() - started:.1f} s', file=stream)
    files['bags'] = bag_dir
    return files


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the demo command line."""
    parser = argparse.ArgumentParser(
        prog='python -m jointed_motion_ros.tools.demo',
        description='Synthetic humanoid bag -> jointed_motion_replay -> lengths table + plots.')
    parser.add_argument('--output', required=True, type=Path, help='directory to write into')
    parser.add_argument('--frames', type=int, default=600, help='frames (default 600 = 20 s)')
    parser.add_argument('--motion', default='mixed', choices=('walk', 'wave', 'turn', 'mixed'))
    parser.add_argument('--seed', type=int, default=0, help='random seed of motion and noise')
    args = parser.parse_args(argv)
    if args.frames < 2:
        parser.error('--frames must be at least 2')
    try:
        run_demo(args.output, frames=args.frames, motion=args.motion, seed=args.seed)
    except JointedMotionError as error:
        print(f'demo: error: {error}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())

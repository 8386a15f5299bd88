"""
A/B timing of the replay: two source trees, alternated in fresh processes, one bag.

The machine is noisy, so the two trees run in turn (A, B, A, B, ...) on the same cached
throughput bag (``throughput.cached_bag``), method seed, and the medians and their ratio are
printed, per wall second and per CPU second of the process (less sensitive to other load).
Run: ``.venv/bin/python benchmarks/replay_ab.py OLD_TREE NEW_TREE [--frames N] [--rounds R]``,
e.g. with ``OLD_TREE`` from ``git archive HEAD | tar -x -C /tmp/old``.
"""

import argparse
import os
from pathlib import Path
import statistics
import subprocess
import sys

HERE = Path(__file__).resolve().parent
CHILD = """
import sys, tempfile, time
sys.path.insert(1, {bench!r})
from throughput import cached_bag
from jointed_motion_ros.replay import replay
bag = cached_bag({frames})
with tempfile.TemporaryDirectory() as directory:
    started, cpu = time.perf_counter(), time.process_time()
    summary = replay(str(bag), directory + '/out', {{'method': 'seed', 'state_file': ''}})
    elapsed, cpu = time.perf_counter() - started, time.process_time() - cpu
assert summary.frames_solved == {frames}, summary.text()
import jointed_motion_ros
print(jointed_motion_ros.__file__, {frames} / elapsed, {frames} / cpu)
"""


def run(tree: str, frames: int) -> tuple:
    """Return the frames per wall and per CPU second of one replay with ``tree`` on the path."""
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    code = CHILD.format(bench=str(HERE), frames=frames)
    # -P: no current directory first on sys.path, where this repository's own package
    # would shadow the tree's
    out = subprocess.run([sys.executable, '-P', '-c', code], env=env, check=True,
                         capture_output=True, text=True).stdout
    tree_file = out.split()[-3]
    if not tree_file.startswith(str(Path(tree).resolve())):
        raise SystemExit(f'the child imported {tree_file}, not the tree {tree}')
    wall, cpu = out.split()[-2:]
    return float(wall), float(cpu)


def main() -> None:
    """Alternate the two trees and print the medians and the ratio."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('old')
    parser.add_argument('new')
    parser.add_argument('--frames', type=int, default=100_000)
    parser.add_argument('--rounds', type=int, default=3)
    args = parser.parse_args()
    rates = {'old': [], 'new': []}
    for _ in range(args.rounds):
        for name, tree in (('old', args.old), ('new', args.new)):
            rates[name].append(run(tree, args.frames))
            wall, cpu = rates[name][-1]
            print(f'{name} {wall:8.0f} frames/s, {cpu:8.0f} frames/CPU s', flush=True)
    for index, unit in ((0, 'frames/s'), (1, 'frames/CPU s')):
        old = statistics.median(r[index] for r in rates['old'])
        new = statistics.median(r[index] for r in rates['new'])
        print(f'median old {old:.0f}, new {new:.0f} {unit}, new/old {new / old:.3f}')


if __name__ == '__main__':
    main()

"""
A/B timing of the replay: two source trees, alternated in fresh processes, one bag.

The machine is noisy, so the two trees run in turn (A, B, A, B, ...) on the same cached
throughput bag (``throughput.cached_bag``), method seed, and the medians and their ratio are
printed. Run: ``.venv/bin/python benchmarks/replay_ab.py OLD_TREE NEW_TREE [--frames N]
[--rounds R]``, e.g. with ``OLD_TREE`` from ``git archive HEAD | tar -x -C /tmp/old``.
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
    started = time.perf_counter()
    summary = replay(str(bag), directory + '/out', {{'method': 'seed', 'state_file': ''}})
    elapsed = time.perf_counter() - started
assert summary.frames_solved == {frames}, summary.text()
print({frames} / elapsed)
"""


def run(tree: str, frames: int) -> float:
    """Return the frames/s of one replay with ``tree`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    code = CHILD.format(bench=str(HERE), frames=frames)
    out = subprocess.run([sys.executable, '-c', code], env=env, check=True,
                         capture_output=True, text=True).stdout
    return float(out.split()[-1])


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
            print(f'{name} {rates[name][-1]:8.0f} frames/s', flush=True)
    old, new = statistics.median(rates['old']), statistics.median(rates['new'])
    print(f'median old {old:.0f}, new {new:.0f} frames/s, new/old {new / old:.3f}')


if __name__ == '__main__':
    main()

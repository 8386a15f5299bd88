"""
Instructions per frame of source trees, counted by valgrind: ``timing instructions TREE...``.

Wall and CPU time on a shared machine swing by +-30 % between runs; the number of machine
instructions a frame executes does not (the same code and input give the same count), so a
change of a few per cent shows. Each tree runs in a fresh process under ``valgrind
--tool=cachegrind --cache-sim=no`` with one BLAS thread (threads waiting on work would add
counts of their own), twice: for ``first`` and for ``last`` frames of one input; the
difference over ``last - first`` frames leaves out the imports and the set-up. Modes:
``solver`` (``make_solver('robust')`` alone on the throughput scene), ``causal`` (the live
Pipeline on a real clip of the mocap train split, 2 px noise), ``whole`` (the same, the
whole-bag replay mode) and ``lag`` (``robust.lag`` 5). Needs valgrind (Debian: ``apt install
valgrind``); about 50 times slower than a plain run.
"""

import argparse
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile
from typing import Optional

CHILD = """
import sys
mode, frames, total = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if mode == 'solver':
    from benchmarks import throughput
    from jointed_motion_ros.solvers import make_solver
    skeleton, observations = throughput.observations(total)
    solver = make_solver('robust', skeleton)
    for observation in observations[:frames]:
        solver.solve(observation)
else:
    from benchmarks import accuracy
    case = accuracy.real_suite(False, split='train')[3]
    skeleton, _, info, _, pixels, conf, depths, _ = accuracy.make_case(case, 2.0, total)
    options = {'lag': 5} if mode == 'lag' else {}
    accuracy.run_pipeline('robust', skeleton, info, pixels[:frames], conf[:frames],
                          depths[:frames], options, whole=mode == 'whole')
"""
DEFAULT_FRAMES = {'solver': (50, 200), 'causal': (50, 200), 'whole': (100, 300),
                  'lag': (20, 80)}


def add_arguments(command: argparse.ArgumentParser) -> None:
    """Add the command's options."""
    command.add_argument('trees', nargs='+', help='source trees (repository roots)')
    command.add_argument('--mode', choices=sorted(DEFAULT_FRAMES), default='solver')
    command.add_argument('--frames', default='',
                         help='FIRST,LAST frames of the two runs (default by mode)')


def count(tree: Path, mode: str, frames: int, total: int) -> int:
    """Return the instructions of the first ``frames`` of ``total`` frames of ``mode``."""
    environment = {key: value for key, value in os.environ.items()
                   if key != 'AMENT_PREFIX_PATH'}  # the tree's own config/, not an install
    environment.update(PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS='1')
    with tempfile.TemporaryDirectory() as directory:
        command = ['valgrind', '--tool=cachegrind', '--cache-sim=no', '--trace-children=yes',
                   f'--cachegrind-out-file={directory}/out.%p', sys.executable, '-c', CHILD,
                   mode, str(frames), str(total)]
        done = subprocess.run(command, cwd=directory, env=environment, capture_output=True,
                              text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f'{tree}: the run failed:\n{done.stderr[-2000:]}')
    counts = [int(value.replace(',', ''))
              for value in re.findall(r'I\s+refs:\s+([\d,]+)', done.stderr)]
    if not counts:
        raise RuntimeError(f'{tree}: no instruction count in valgrind output')
    return max(counts)  # the Python process itself (children, if any, are smaller)


def run(args: argparse.Namespace) -> int:
    """Print each tree's instructions per frame, and each against the first tree."""
    if shutil.which('valgrind') is None:
        print('valgrind not found (Debian: apt install valgrind)', file=sys.stderr)
        return 1
    first, last = DEFAULT_FRAMES[args.mode]
    if args.frames:
        first, last = (int(value) for value in args.frames.split(','))
    if not 0 <= first < last:
        print('--frames: FIRST,LAST with 0 <= FIRST < LAST', file=sys.stderr)
        return 1
    reference: Optional[float] = None
    for tree in (Path(name).resolve() for name in args.trees):
        per_frame = (count(tree, args.mode, last, last)
                     - count(tree, args.mode, first, last)) / (last - first)
        ratio = '' if reference is None else f', {per_frame / reference:.3f} x the first'
        reference = per_frame if reference is None else reference
        print(f'{tree}: {per_frame / 1e6:.3f} M instructions/frame ({args.mode}, frames '
              f'{first + 1}-{last}){ratio}', flush=True)
    return 0

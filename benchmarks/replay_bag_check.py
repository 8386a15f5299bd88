"""
Compare the output bags two source trees write for one input: metadata, rows, readers.

For each output storage (sqlite3, mcap) the replay of each tree runs in a fresh process on
the same input bag; then ``metadata.yaml`` (parsed, and as text), the sqlite3 tables (every
row of ``messages``, ``topics``, ``message_definitions``, ``schema``, ``metadata``), the
messages read back with rosbags ``AnyReader`` and with ``bagfile.read_output_bag`` are
compared. Run: ``PYTHONPATH=. .venv/bin/python benchmarks/replay_bag_check.py OLD_TREE NEW_TREE
[--frames N]`` (the input is ``throughput.cached_bag(N)``).
"""

import argparse
import os
from pathlib import Path
import sqlite3
import subprocess
import sys
import tempfile

HERE = Path(__file__).resolve().parent
CHILD = """
import sys
import jointed_motion_ros
if not jointed_motion_ros.__file__.startswith(sys.argv[4]):
    sys.exit(f'imported {jointed_motion_ros.__file__}, not the tree {sys.argv[4]}')
from jointed_motion_ros.replay import replay
replay(sys.argv[1], sys.argv[2], {'method': 'seed', 'state_file': ''},
       output_storage=sys.argv[3])
"""


def _replay(tree: str, bag: Path, out: Path, storage: str) -> None:
    out.parent.mkdir(parents=True)
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    # -P: no current directory first on sys.path, where this repository's own package
    # would shadow the tree's (the child checks which one it imported)
    subprocess.run([sys.executable, '-P', '-c', CHILD, str(bag), str(out), storage,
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


def main() -> None:
    """Replay with both trees and print what differs."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('old')
    parser.add_argument('new')
    parser.add_argument('--frames', type=int, default=1000)
    args = parser.parse_args()
    sys.path.insert(1, str(HERE))
    from throughput import cached_bag
    import yaml
    bag = cached_bag(args.frames)
    same = True
    with tempfile.TemporaryDirectory() as directory:
        for storage in ('sqlite3', 'mcap'):
            outs = {}
            for name, tree in (('old', args.old), ('new', args.new)):
                outs[name] = Path(directory) / f'{name}-{storage}' / 'out'  # one name
                _replay(tree, bag, outs[name], storage)
            texts = [(outs[n] / 'metadata.yaml').read_text() for n in ('old', 'new')]
            checks = {'metadata.yaml text': texts[0] == texts[1],
                      'metadata.yaml parsed': yaml.safe_load(texts[0]) == yaml.safe_load(
                          texts[1]),
                      'AnyReader messages': _read_back(outs['old']) == _read_back(outs['new'])}
            from jointed_motion_ros.tools.bagfile import read_joints_headers, read_output_bag
            import numpy as np
            old_read, new_read = (read_output_bag(outs[n]) for n in ('old', 'new'))
            checks['bagfile.read_output_bag'] = all(
                np.array_equal(a, b, equal_nan=True) for a, b in zip(old_read, new_read))
            checks['bagfile.read_joints_headers'] = (read_joints_headers(outs['old'])
                                                     == read_joints_headers(outs['new']))
            if storage == 'sqlite3':
                checks['sqlite3 rows'] = _tables(outs['old']) == _tables(outs['new'])
            for check, ok in checks.items():
                print(f'{storage:8s} {check:26s} {"identical" if ok else "DIFFERENT"}')
                same = same and ok
    sys.exit(0 if same else 1)


if __name__ == '__main__':
    main()

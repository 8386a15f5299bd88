"""Development aid: where the robust solver's wrong reflections come from (per part, situation)."""

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
import sys

from jointed_motion_ros.tools import synthetic
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import accuracy  # noqa: E402, I100


def run(args):
    """Run robust on one case; return per part-frame arrays (clear, wrong, cos, t, depth)."""
    case, sigma, frames, options = args[:4]
    from jointed_motion_ros.solvers.robust import RobustSolver
    for key, value in (args[4] if len(args) > 4 else {}).items():
        setattr(RobustSolver, key, value)
    skeleton, truth, info, camera, pixels, conf, depths, true_lengths = accuracy.make_case(
        case, sigma, frames)
    joints, lengths, _ = accuracy.run_pipeline('robust', skeleton, info, pixels, conf, depths,
                                               options)
    row = accuracy.metrics(skeleton, truth, joints, lengths, true_lengths)
    cos = accuracy.out_of_plane(skeleton, truth)
    placed = (np.isfinite(joints[:, skeleton.part_end, 0])
              & np.isfinite(joints[:, skeleton.part_start, 0]))
    safe = np.where(np.isfinite(joints), joints, truth)
    est = synthetic.true_reflections(skeleton, safe)
    tru = synthetic.true_reflections(skeleton, truth)
    # parent wrong?
    parent = np.array(skeleton.parent_part)
    wrong = est != tru
    pw = np.zeros_like(wrong)
    for p in range(skeleton.num_parts):
        if parent[p] >= 0:
            pw[:, p] = wrong[:, parent[p]] & (cos[:, parent[p]] >= accuracy.CLEAR_SINE)
    return {'clear': (cos >= accuracy.CLEAR_SINE) & placed, 'wrong': wrong, 'cos': cos,
            'parent_wrong': pw, 'row': row, 'case': case,
            'err': np.linalg.norm(joints - truth, axis=2)}


def main(argv=None):
    """Print wrong-reflection shares per part and per situation."""
    parser = argparse.ArgumentParser()
    parser.add_argument('--sigma', type=float, default=0.0)
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('--opt', action='append', default=[])
    parser.add_argument('--attr', action='append', default=[])
    parser.add_argument('--brief', action='store_true')
    args = parser.parse_args(argv)
    attrs = {}
    for item in args.attr:
        key, value = item.split('=')
        attrs[key] = float(value)
    options = {}
    for item in args.opt:
        key, value = item.split('=')
        options[key] = float(value)
    tasks = [(case, args.sigma, args.frames, options, attrs) for case in accuracy.suite(False)]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(run, tasks))
    from jointed_motion_ros.skeleton import load_skeleton
    sk = load_skeleton('h36m17')
    names = sk.part_names
    clear = np.concatenate([r['clear'] for r in results])
    wrong = np.concatenate([r['wrong'] for r in results])
    pw = np.concatenate([r['parent_wrong'] for r in results])
    t = np.concatenate([np.broadcast_to(np.arange(r['clear'].shape[0])[:, None],
                                        r['clear'].shape) for r in results])
    total = np.count_nonzero(clear)
    bad = np.count_nonzero(clear & wrong)
    print(f'overall wrong {100 * bad / total:.1f} % of {total}')
    print(f'mpjpe {np.mean([r["row"]["mpjpe"] for r in results]):.0f} '
          f'len {100 * np.mean([r["row"]["length"] for r in results]):.2f} % '
          f'wrong(mean) {100 * np.nanmean([r["row"]["wrong"] for r in results]):.1f} %')
    if args.brief:
        return
    for p, name in enumerate(names):
        c = clear[:, p]
        w = c & wrong[:, p]
        print(f'{name:22s} clear {np.count_nonzero(c):5d} wrong {100 * np.mean(wrong[c, p]):5.1f}'
              f' % share {100 * np.count_nonzero(w) / bad:5.1f} % parent-wrong among wrong '
              f'{100 * np.mean(pw[w, p]) if np.any(w) else 0:5.1f} %')
    for lo, hi in ((0, 30), (30, 90), (90, 300)):
        m = clear & (t >= lo) & (t < hi)
        print(f'frames {lo:3d}-{hi:3d}: wrong {100 * np.mean(wrong[m]):5.1f} %')
    for r in results:
        c = r['case']
        print(f"{c['source']:9s} {c['motion']:6s} s{c['seed']} d{c['distance']:.0f} "
              f"{c['camera']:8s} occ{c['occlusion']:.2f}: wrong {100 * r['row']['wrong']:5.1f} %"
              f" mpjpe {r['row']['mpjpe']:5.0f} len {100 * r['row']['length']:5.2f} %")


if __name__ == '__main__':
    main()


def runs(results, part):
    """Return the lengths of contiguous wrong runs of one part (clear frames only)."""
    out = []
    for r in results:
        w = r['wrong'][:, part] & r['clear'][:, part]
        n = 0
        for value in w:
            if value:
                n += 1
            elif n:
                out.append(n)
                n = 0
        if n:
            out.append(n)
    return out

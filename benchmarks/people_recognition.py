"""
Recognising a returning person by their build (issue 13), on real motion capture.

People of different builds are made from the CMU clips (``tools/mocap.py``): a build is a set
of absolute part lengths (the split's mean lengths times an overall scale in 0.85-1.15 times a
per-part jitter of a few %, left = right), and a clip is re-posed to it frame by frame, top-down:
``end = start + s_k * (orig_end - orig_start)`` with ``s_k`` the build's length over the clip's
mean length of part k (so the clip's own slight bending of the spine and neck stays).

A crowd holds people of distinct builds plus near twins: for some people a second person whose
build differs by exactly 5 % (mean relative part-length difference), or by 2-3 %, half of them
by overall size, half by proportions at the same size. Each person's first track (a random clip
segment, camera 3.5-6 m away at a random azimuth, f = 1100 px, Gaussian pixel noise sigma) runs
through the real ``robust`` solver; its final lengths and uncertainties go to a
``PeopleMemory``. Later tracks (other clips or segments, other views) are fed frame by frame to
a ``BuildMatcher``:

* every person returns once: correct match, wrong match or no match;
* leave-one-out: every returning track is also a newcomer when its own first track is left out
  of memory (its twin, if any, stays in) - any match is then a false positive;
* newcomers of fresh builds (some 5 % or 3 % from someone remembered) never seen before.

Beside these twin-heavy crowds, population crowds draw every build (people and newcomers)
from an adult population model: the split's mean lengths times an overall scale ~N(1, 0.06)
times a per-part proportion ~N(1, 0.03), left = right; near twins occur only as often as the
model makes them (about a third of pairs are under 5 % apart, 2-3 % under 2.5 %).

The solver runs are the expensive part; their per-frame lengths and uncertainties are cached
(``benchmarks/output/people_streams_*.npz``, with each part's length log-likelihood around
its peak at every check frame) so matcher settings can be tried quickly (``check_units``,
``check_scores`` and ``decide_rule``: the matcher's score and rule, vectorised).
Train clips (CMU subjects 01, 06, 07) tune, the benchmark split (02, 03) reports.

Run: ``python -m benchmarks.people_recognition [--quick] [--jobs 2] [--split benchmark]``.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import math
from pathlib import Path
import sys
import time
from typing import Optional

from jointed_motion_ros.build_match import (build_difference, BuildMatcher,
                                            merge_robust_states, part_units, PeopleMemory,
                                            RetiredPerson, TEMPER, unit_values)
from jointed_motion_ros.offline import measured_of
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.tools import mocap, synthetic
from jointed_motion_ros.tools.builds import clip_lengths, repose, symmetric, twin_build
import numpy as np

OUTPUT = Path(__file__).resolve().parent / 'output'
CROWDS = {'train': 8, 'benchmark': 3}
"""Twin-heavy crowds per split (train: more, for the tuning statistics)."""
POPULATION_CROWDS = {'train': 4, 'benchmark': 3}
"""Population-model crowds per split."""
POPULATION_PEOPLE = 10
FPS = 30.0
SIGMAS = (0.0, 2.0, 5.0)
SKELETON = 'h36m17'


# ----------------------------------------------------------------------------- builds

def random_build(rng: np.random.Generator, base: np.ndarray, skeleton,
                 jitter: float = 0.04) -> np.ndarray:
    """Return a person: base lengths times a scale in 0.85-1.15 times a per-part jitter."""
    scale = rng.uniform(0.85, 1.15)
    parts = symmetric(skeleton, 1.0 + rng.normal(0.0, jitter, base.size))
    return base * scale * parts


# ----------------------------------------------------------------------------- the crowd

def crowd(seed: int, base: np.ndarray, skeleton, people: int, newcomers: int) -> dict:
    """
    Make the builds of a crowd: distinct people, near twins among them, and newcomers.

    Returns {'people': (N, P), 'newcomers': (M, P), 'notes': per person/newcomer labels}.
    People 0 .. N/2 - 1 are distinct (pairwise >= 6 %); the rest are twins of them at 5 %,
    2.5 % or 5 % again (alternating size / proportions). Newcomers: fresh distinct builds and
    some 5 % / 3 % from a remembered person.
    """
    rng = np.random.default_rng(1000 + seed)
    distinct = max(people - people // 2, 1)
    builds: list[np.ndarray] = []
    while len(builds) < distinct:
        candidate = random_build(rng, base, skeleton)
        if all(build_difference(candidate, b) >= 0.06 for b in builds):
            builds.append(candidate)
    notes = ['distinct'] * distinct
    twin_steps = (0.05, 0.025, 0.05, 0.03)
    for k in range(people - distinct):
        difference = twin_steps[k % len(twin_steps)]
        kind = 'size' if (k + seed) % 2 == 0 else 'proportions'
        builds.append(twin_build(rng, builds[k % distinct], skeleton, difference, kind))
        notes.append(f'{100 * difference:g} % {kind} twin of person {k % distinct}')
    fresh: list[np.ndarray] = []
    fresh_notes = []
    for k in range(newcomers):
        if k % 3 == 1:
            target = k % people
            fresh.append(twin_build(rng, builds[target], skeleton, 0.05,
                                    'size' if k % 2 else 'proportions'))
            fresh_notes.append(f'5 % from person {target}')
        elif k % 3 == 2:
            target = k % people
            fresh.append(twin_build(rng, builds[target], skeleton, 0.03, 'proportions'))
            fresh_notes.append(f'3 % from person {target}')
        else:
            while True:
                candidate = random_build(rng, base, skeleton)
                if all(build_difference(candidate, b) >= 0.06 for b in builds + fresh):
                    break
            fresh.append(candidate)
            fresh_notes.append('distinct')
    return {'people': np.array(builds), 'newcomers': np.array(fresh),
            'notes': notes, 'newcomer_notes': fresh_notes}


POPULATION_SCALE = 0.06
"""One-sigma overall scale of the adult population model (relative)."""
POPULATION_JITTER = 0.03
"""One-sigma per-part proportion jitter of the population model (relative, left = right)."""


def population_build(rng: np.random.Generator, base: np.ndarray, skeleton) -> np.ndarray:
    """Return an adult: base lengths times a scale ~N(1, 0.06) times a ~N(1, 0.03) per part."""
    scale = 1.0 + rng.normal(0.0, POPULATION_SCALE)
    parts = symmetric(skeleton, 1.0 + rng.normal(0.0, POPULATION_JITTER, base.size))
    return base * scale * parts


def population_crowd(seed: int, base: np.ndarray, skeleton, people: int,
                     newcomers: int) -> dict:
    """
    Make a crowd drawn from the population model: near twins only as often as among adults.

    Same layout as ``crowd``: {'people': (N, P), 'newcomers': (M, P), notes}.
    """
    rng = np.random.default_rng(3000 + seed)
    builds = np.array([population_build(rng, base, skeleton) for _ in range(people)])
    fresh = np.array([population_build(rng, base, skeleton) for _ in range(newcomers)])
    return {'people': builds, 'newcomers': fresh, 'notes': ['population'] * people,
            'newcomer_notes': ['population'] * newcomers}


def pair_differences(builds: np.ndarray) -> list[float]:
    """Every pair's ``build_difference`` among ``builds``."""
    return [build_difference(builds[i], builds[j]) for i in range(len(builds))
            for j in range(i + 1, len(builds))]


def tracks(seed: int, clips: list, people: int, newcomers: int, frames: int) -> list[dict]:
    """Plan the tracks of a crowd: each person twice (first, return), each newcomer once."""
    rng = np.random.default_rng(2000 + seed)
    long_enough = [k for k, clip in enumerate(clips) if len(clip.positions) >= frames]
    if not long_enough:
        raise ValueError(f'no clip has {frames} frames')
    out = []
    plan = ([('first', p) for p in range(people)] + [('return', p) for p in range(people)]
            + [('newcomer', n) for n in range(newcomers)])
    used: dict[int, tuple[int, int]] = {}
    for role, who in plan:
        while True:
            clip = int(rng.choice(long_enough))
            begin = int(rng.integers(0, len(clips[clip].positions) - frames + 1))
            previous = used.get(who) if role == 'return' else None
            if previous is None or previous[0] != clip or abs(previous[1] - begin) >= frames:
                break  # a return shows other motion than the first track
        if role == 'first':
            used[who] = (clip, begin)
        out.append({'role': role, 'who': who, 'clip': clip, 'begin': begin, 'frames': frames,
                    'azimuth': float(rng.uniform(0.0, 2.0 * math.pi)),
                    'distance': float(rng.uniform(3.5, 6.0)),
                    'noise_seed': int(rng.integers(1e6))})
    return out


# ----------------------------------------------------------------------------- solver runs

_CLIPS: dict = {}


def _clips(split: str) -> list:
    if split not in _CLIPS:
        _CLIPS[split] = mocap.load_clips(split, derived=False)
    return _CLIPS[split]


def base_lengths(split: str, skeleton) -> np.ndarray:
    """(P,) the split's mean part lengths (left = right): the crowd's average build."""
    lengths = np.mean([clip_lengths(c.positions, skeleton) for c in _clips(split)], axis=0)
    for a, b in skeleton.symmetric_parts:
        lengths[a] = lengths[b] = 0.5 * (lengths[a] + lengths[b])
    return lengths


def run_track(args) -> dict:
    """
    Solve one track with ``robust``; return its per-frame lengths and uncertainties.

    ``args``: (split, track, build, sigma) and optionally a warm start (frame, retired solver
    state, 'retired' | 'merged'): after that many frames the solver is warm-started from the
    retired state alone (``from_state`` + ``reset_tracking``) or from ``merge_robust_states``.
    """
    split, track, build, sigma = args[:4]
    warm = args[4] if len(args) > 4 else None
    skeleton = load_skeleton(SKELETON)
    clip = _clips(split)[track['clip']]
    positions = clip.positions[track['begin']:track['begin'] + track['frames']]
    truth = mocap.in_view(repose(positions, skeleton, build), skeleton, track['azimuth'],
                          distance=track['distance'])
    _, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, noise_px=sigma,
                                             seed=track['noise_seed'], reference=skeleton)
    solver = make_solver('robust', skeleton)
    frames = len(truth)
    lengths = np.zeros((frames, skeleton.num_parts))
    uncertainty = np.full((frames, skeleton.num_parts), np.nan)
    curves, centres = [], []
    for t in range(frames):
        if warm is not None and t == warm[0]:
            if warm[2] == 'retired':
                solver.from_state(warm[1])
                solver.reset_tracking()
            else:
                solver.from_state(merge_robust_states(warm[1], solver.to_state(),
                                                      skeleton.symmetric_parts, *warm[3:]))
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        solution = solver.solve(FrameObservation(origins, directions, float(depths[t]),
                                                 conf[t], int(round(t * 1e9 / FPS))))
        lengths[t] = measured_of(solver)  # what the matcher compares (people.People)
        uncertainty[t] = solution.uncertainty
        if t + 1 in CURVE_FRAMES:
            window, centre = curve_window(solver.to_state())
            curves.append(window)
            centres.append(centre)
    return {'lengths': lengths.astype(np.float32), 'uncertainty': uncertainty.astype(np.float32),
            'state': solver.to_state(), 'curves': np.array(curves, dtype=np.float16),
            'centres': np.array(centres, dtype=np.int16)}


CURVE_FRAMES = frozenset(range(60, 301, 15))
"""Frames at which the length log-likelihood curves are kept (the matcher's check frames)."""
CURVE_HALF = 48
"""Grid points kept either side of each curve's peak (0.65 % each: +-31 %)."""


def curve_window(state: dict) -> tuple[np.ndarray, np.ndarray]:
    """Each part's log-likelihood around its peak: ((P, 2 HALF + 1), (P,) peak indices)."""
    loglik = np.array(state['loglik'], dtype=float)
    centre = np.clip(np.argmax(loglik, axis=1), CURVE_HALF, loglik.shape[1] - 1 - CURVE_HALF)
    index = centre[:, None] + np.arange(-CURVE_HALF, CURVE_HALF + 1)[None, :]
    window = np.take_along_axis(loglik, index, axis=1)
    window[np.array(state['count'], dtype=float) <= 0.0] = np.nan
    return window, centre


def streams(split: str, sigmas, crowds: int, people: int, newcomers: int, frames: int,
            jobs: int, cache: bool = True, kind: str = 'twins',
            curves: bool = False) -> list[dict]:
    """
    Return the crowds: builds, tracks, per-frame solver output (cached by description).

    ``kind``: 'twins' (``crowd``) or 'population' (``population_crowd``, other clips too).
    The cache holds every crowd ever run for the description; more crowds only add.
    ``curves``: re-solve tracks cached without their log-likelihood curves.
    """
    skeleton = load_skeleton(SKELETON)
    base = base_lengths(split, skeleton)
    prefix = '' if kind == 'twins' else f'{kind}_'
    key = f'{prefix}{split}_p{people}_n{newcomers}_f{frames}'
    scenes = []
    tasks = []
    for seed in range(crowds):
        if kind == 'twins':
            builds = crowd(seed, base, skeleton, people, newcomers)
            plan = tracks(seed, _clips(split), people, newcomers, frames)
        else:
            builds = population_crowd(seed, base, skeleton, people, newcomers)
            plan = tracks(500 + seed, _clips(split), people, newcomers, frames)
        for sigma in sigmas:
            scenes.append({'seed': seed, 'sigma': sigma, 'builds': builds, 'tracks': plan})
            for track in plan:
                group = builds['newcomers'] if track['role'] == 'newcomer' else builds['people']
                tasks.append((split, track, group[track['who']], sigma))
    path = OUTPUT / f'people_streams_{key}.npz'
    wanted = [f's{sigma:g}_c{seed}_t{k}' for seed in range(crowds) for sigma in sigmas
              for k in range(len(scenes[0]['tracks']))]
    stored = {}
    legacy = OUTPUT / f'people_streams_{split}_c3_p{people}_n{newcomers}_f{frames}.npz'
    for source in ((legacy, path) if kind == 'twins' else (path,)):
        if cache and source.exists():
            with np.load(source) as data:
                stored.update({name: data[name] for name in data.files})
    need = '_ll' if curves else '_len'
    missing = [k for k, name in enumerate(wanted) if f'{name}{need}' not in stored]
    batch = 2 * len(scenes[0]['tracks'])
    for first in range(0, len(missing), batch):  # saved batch by batch: interruptible
        chosen = missing[first:first + batch]
        todo = [tasks[k] for k in chosen]
        if jobs > 1:
            with ProcessPoolExecutor(jobs) as pool:
                results = list(pool.map(run_track, todo, chunksize=1))
        else:
            results = [run_track(task) for task in todo]
        for k, result in zip(chosen, results):
            stored[f'{wanted[k]}_len'] = result['lengths']
            stored[f'{wanted[k]}_unc'] = result['uncertainty']
            stored[f'{wanted[k]}_ll'] = result['curves']
            stored[f'{wanted[k]}_llc'] = result['centres']
        if cache:
            OUTPUT.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(path, **stored)
        print(f'{key}: {first + len(chosen)}/{len(missing)} tracks solved', file=sys.stderr,
              flush=True)
    index = 0
    for scene in scenes:
        scene['streams'] = []
        for _ in scene['tracks']:
            name = wanted[index]
            scene['streams'].append((stored[f'{name}_len'].astype(float),
                                     stored[f'{name}_unc'].astype(float)))
            scene.setdefault('curves', []).append(
                (stored[f'{name}_ll'].astype(float), stored[f'{name}_llc'].astype(int))
                if f'{name}_ll' in stored else None)
            index += 1
    return scenes


# ----------------------------------------------------------------------------- matching

def retired(scene: dict, track: int, person_id: str) -> RetiredPerson:
    """Return the person a track leaves in memory: its final lengths and uncertainties."""
    lengths, uncertainty = scene['streams'][track]
    return RetiredPerson(person_id, lengths[-1], uncertainty[-1], len(lengths), {}, 0)


def run_matcher(memory: PeopleMemory, stream: tuple, settings: dict,
                symmetric_parts) -> tuple[Optional[str], Optional[int]]:
    """Feed a track's stream to a fresh matcher: (matched id or None, frames to decision)."""
    matcher = BuildMatcher(memory, symmetric_parts=symmetric_parts, **settings)
    lengths, uncertainty = stream
    for t in range(len(lengths)):
        person = matcher.observe(lengths[t], uncertainty[t], t + 1)
        if person is not None:
            return person.person_id, matcher.decided_at
        if matcher.decided:
            break
    return None, matcher.decided_at


def evaluate(scenes: list[dict], settings: dict) -> list[dict]:
    """Every decision of every scene: returns, leave-one-out newcomers and fresh newcomers."""
    skeleton = load_skeleton(SKELETON)
    pairs = skeleton.symmetric_parts
    rows = []
    for scene in scenes:
        plan = scene['tracks']
        people = scene['builds']['people']
        firsts = {t['who']: k for k, t in enumerate(plan) if t['role'] == 'first'}
        everyone = [retired(scene, k, f'p{who}') for who, k in sorted(firsts.items())]
        for k, track in enumerate(plan):
            if track['role'] == 'first':
                continue
            if track['role'] == 'newcomer':
                own = scene['builds']['newcomers'][track['who']]
                cases = [('newcomer', everyone, None)]
            else:
                own = people[track['who']]
                others = [p for p in everyone if p.person_id != f"p{track['who']}"]
                cases = [('return', everyone, f"p{track['who']}"),
                         ('left out', others, None)]
                if scene['builds']['notes'][track['who']] == 'distinct':
                    distinct = [p for p, note in zip(everyone, scene['builds']['notes'])
                                if note == 'distinct']
                    cases.append(('return, no twin', distinct, f"p{track['who']}"))
            for kind, remembered, truth in cases:
                memory = PeopleMemory(len(remembered))
                for person in remembered:
                    memory.add(person)
                matched, frames = run_matcher(memory, scene['streams'][k], settings, pairs)
                difference = (None if matched is None
                              else build_difference(own, people[int(matched[1:])]))
                nearest = min((build_difference(own, people[int(p.person_id[1:])])
                               for p in remembered if p.person_id != truth), default=math.inf)
                rows.append({'sigma': scene['sigma'], 'seed': scene['seed'], 'kind': kind,
                             'truth': truth, 'matched': matched, 'frames': frames,
                             'difference': difference, 'nearest_other': nearest})
    return rows


def cases(scenes: list[dict]):
    """
    Yield every decision ``evaluate`` makes, as (scene, track index, kind, remembered, truth).

    ``remembered``: the RetiredPerson list in memory; ``truth``: the right id or None.
    """
    for scene in scenes:
        plan = scene['tracks']
        firsts = {t['who']: k for k, t in enumerate(plan) if t['role'] == 'first'}
        everyone = [retired(scene, k, f'p{who}') for who, k in sorted(firsts.items())]
        notes = scene['builds']['notes']
        for k, track in enumerate(plan):
            if track['role'] == 'first':
                continue
            if track['role'] == 'newcomer':
                yield scene, k, 'newcomer', everyone, None
                continue
            own = f"p{track['who']}"
            yield scene, k, 'return', everyone, own
            yield scene, k, 'left out', [p for p in everyone if p.person_id != own], None
            if notes[track['who']] == 'distinct':
                yield scene, k, 'return, no twin', [
                    p for p, note in zip(everyone, notes) if note == 'distinct'], own


def check_units(scenes: list[dict]) -> list[dict]:
    """
    Every decision's unit log lengths and relative sigmas at every check, for fast tuning.

    One dict per decision: kind, truth, sigma, seed, ids (remembered), the build difference
    to each, 'frames' (C,) check frames 60, 75, ... 300 and the new track's (C, U) 'logs' and
    'sigmas', the remembered people's (K, U) 'memory_logs' and 'memory_sigmas'.
    """
    skeleton = load_skeleton(SKELETON)
    units = part_units(skeleton.num_parts, skeleton.symmetric_parts)
    out = []
    for scene, k, kind, remembered, truth in cases(scenes):
        track = scene['tracks'][k]
        group = scene['builds']['newcomers' if track['role'] == 'newcomer' else 'people']
        own = group[track['who']]
        people = scene['builds']['people']
        lengths, uncertainty = scene['streams'][k]
        frames = np.arange(60, len(lengths) + 1, 15)
        logs, sigmas = zip(*(unit_values(lengths[f - 1], uncertainty[f - 1], units)
                             for f in frames))
        memory = [unit_values(p.lengths, p.uncertainty, units) for p in remembered]
        ids = [p.person_id for p in remembered]
        out.append({'kind': kind, 'truth': truth, 'sigma': scene['sigma'], 'ids': ids,
                    'seed': scene['seed'], 'frames': frames,
                    'difference': [build_difference(own, people[int(i[1:])]) for i in ids],
                    'logs': np.array(logs), 'sigmas': np.array(sigmas),
                    'memory_logs': np.array([m[0] for m in memory]).reshape(len(ids), -1),
                    'memory_sigmas': np.array([m[1] for m in memory]).reshape(len(ids), -1)})
    return out


def check_scores(unit_cases: list[dict], floor: float, sigma_scale: float,
                 trim: int = 1, min_parts: int = 4) -> list[dict]:
    """``build_score`` of every check against every remembered person, vectorised."""
    out = []
    for case in unit_cases:
        logs, sigmas = case['logs'][:, None, :], case['sigmas'][:, None, :]
        other, other_sigmas = case['memory_logs'][None], case['memory_sigmas'][None]
        spread = sigma_scale ** 2 * (sigmas ** 2 + other_sigmas ** 2) + floor ** 2
        squares = (logs - other) ** 2 / spread  # (C, K, U), NaN where unknown
        known = np.isfinite(squares)
        count = known.sum(axis=2)
        ordered = np.sort(np.where(known, squares, np.inf), axis=2)
        keep = np.arange(ordered.shape[2])[None, None, :] < (count - trim)[..., None]
        total = np.where(keep, ordered, 0.0).sum(axis=2)
        with np.errstate(invalid='ignore', divide='ignore'):
            scores = total / (count - trim)
        scores[count < max(min_parts, trim + 1)] = np.inf
        out.append({**case, 'checks': list(zip(case['frames'].tolist(), scores))})
    return out


def decide_rule(case: dict, gate: float, margin: float, agree: int,
                min_frames: int = 60, every: int = 15) -> tuple[Optional[str], Optional[int]]:
    """Apply the matcher's decision rule to precomputed ``check_scores``: (id, frames)."""
    streak_id, streak = None, 0
    for frames, scores in case['checks']:
        if frames < min_frames or (frames - min_frames) % every:
            continue
        passed = None
        if scores.size:
            order = np.argsort(scores)
            best = scores[order[0]]
            second = scores[order[1]] if scores.size > 1 else math.inf
            if best < gate and second - best >= margin:
                passed = case['ids'][order[0]]
        if passed is not None and passed == streak_id:
            streak += 1
        else:
            streak_id, streak = passed, (0 if passed is None else 1)
        if passed is not None and streak >= agree:
            return passed, frames
    return None, None


def rule_rows(score_cases: list[dict], gate: float, margin: float, agree: int,
              **rule) -> list[dict]:
    """``evaluate``-like rows of ``decide_rule`` over ``check_scores`` cases."""
    rows = []
    for case in score_cases:
        matched, frames = decide_rule(case, gate, margin, agree, **rule)
        difference = (None if matched is None
                      else case['difference'][case['ids'].index(matched)])
        rows.append({'sigma': case['sigma'], 'seed': case['seed'], 'kind': case['kind'],
                     'truth': case['truth'], 'matched': matched, 'frames': frames,
                     'difference': difference})
    return rows


def summary(rows: list[dict]) -> dict:
    """Return precision, recall, decision frames and the worst wrong match of ``rows``."""
    returns = [r for r in rows if r['truth'] is not None]
    correct = [r for r in returns if r['matched'] == r['truth']]
    wrong = [r for r in rows if r['matched'] is not None and r['matched'] != r['truth']]
    matches = len(correct) + len(wrong)
    frames = [r['frames'] for r in correct]
    worst = max((r['difference'] for r in wrong), default=None)
    return {'returns': len(returns), 'correct': len(correct),
            'wrong_returns': sum(1 for r in returns if r['matched'] not in (None, r['truth'])),
            'missed': sum(1 for r in returns if r['matched'] is None),
            'strangers': sum(1 for r in rows if r['truth'] is None),
            'false_positives': sum(1 for r in rows
                                   if r['truth'] is None and r['matched'] is not None),
            'precision': len(correct) / matches if matches else float('nan'),
            'recall': len(correct) / len(returns) if returns else float('nan'),
            'frames_median': float(np.median(frames)) if frames else float('nan'),
            'frames_p90': float(np.percentile(frames, 90)) if frames else float('nan'),
            'worst_wrong': worst}


def warm_starts(split: str, sigma: float, config: dict, jobs: int,
                tempers=(TEMPER,)) -> str:
    """
    Return a Markdown table: length error after a correct match, cold vs the two warm starts.

    Re-solves the first tracks (for their solver states) and every correctly matched return
    twice more, warm-started at the decision frame; the error is the mean over parts of
    |length - truth| / truth, averaged over the frames after the decision and at the last one.
    """
    scenes = streams(split, (sigma,), config['crowds'], config['people'], config['newcomers'],
                     config['frames'], jobs)
    skeleton = load_skeleton(SKELETON)
    firsts, returns = [], []
    for scene in scenes:
        plan = scene['tracks']
        people = scene['builds']['people']
        first = {t['who']: k for k, t in enumerate(plan) if t['role'] == 'first'}
        memory = PeopleMemory()
        for who, k in sorted(first.items()):
            memory.add(retired(scene, k, f'p{who}'))
        for k, track in enumerate(plan):
            if track['role'] != 'return':
                continue
            matched, frames = run_matcher(memory, scene['streams'][k], {},
                                          skeleton.symmetric_parts)
            if matched == f"p{track['who']}":
                firsts.append((split, plan[first[track['who']]], people[track['who']], sigma))
                returns.append((k, scene, track, frames))
    if not returns:
        return 'No correct match to warm-start.'
    with ProcessPoolExecutor(max(jobs, 1)) as pool:
        states = [r['state'] for r in pool.map(run_track, firsts)]
        modes = [('retired',)] + [('merged', temper) for temper in tempers]
        tasks = [(split, track, scene['builds']['people'][track['who']], sigma,
                  (frames, state) + mode)
                 for (k, scene, track, frames), state in zip(returns, states)
                 for mode in modes]
        warm = list(pool.map(run_track, tasks))
    labels = {('retired',): 'from_state(retired) + reset_tracking'}
    labels.update({('merged', t): f'merge_robust_states, temper {100 * t:g} %' for t in tempers})
    errors = {'cold': []}
    errors.update({mode: [] for mode in modes})
    for index, (k, scene, track, frames) in enumerate(returns):
        truth = scene['builds']['people'][track['who']]
        runs = {'cold': scene['streams'][k][0]}
        runs.update({mode: warm[len(modes) * index + j]['lengths']
                     for j, mode in enumerate(modes)})
        for mode, lengths in runs.items():
            error = np.mean(np.abs(lengths[frames:] - truth) / truth, axis=1)
            errors[mode].append((float(error.mean()), float(error[-1])))
    lines = [f'{len(returns)} correct matches ({split} split, sigma {sigma:g} px).', '',
             '| start | length error after the decision | at the last frame |',
             '| --- | ---: | ---: |']
    labels['cold'] = 'none (the new track alone)'
    for mode in errors:
        label = labels[mode]
        values = np.array(errors[mode])
        lines.append(f'| {label} | {100 * values[:, 0].mean():.2f} % '
                     f'| {100 * values[:, 1].mean():.2f} % |')
    return '\n'.join(lines)


def table(rows: list[dict]) -> str:
    """Return the Markdown table: per sigma, recall by case, precision over every decision."""
    lines = ['| sigma (px) | recall, no twin in memory | recall, everyone in memory '
             '| strangers matched | wrong returns | precision | frames to decide (median, '
             'p90) | worst wrong match |', '| ---: | ---: | ---: | ---: | ---: | ---: | ---: '
             '| ---: |']
    sigmas = sorted({r['sigma'] for r in rows})
    for sigma in sigmas + (['all'] if len(sigmas) > 1 else []):
        chosen = [r for r in rows if sigma == 'all' or r['sigma'] == sigma]
        every = summary(chosen)
        solo = summary([r for r in chosen if r['kind'] == 'return, no twin'])
        twin = summary([r for r in chosen if r['kind'] == 'return'])
        worst = every['worst_wrong']
        label = sigma if sigma == 'all' else f'{sigma:g}'
        matches = every['correct'] + every['false_positives'] + every['wrong_returns']
        precision = (f"{100 * every['precision']:.1f} % ({every['correct']}/{matches})"
                     if matches else '-')
        frames = (f"{every['frames_median']:.0f}, {every['frames_p90']:.0f}"
                  if every['correct'] else '-')
        alone = ('-' if not solo['returns'] else
                 f"{solo['correct']}/{solo['returns']} ({100 * solo['recall']:.0f} %)")
        lines.append(
            f'| {label} | {alone} '
            f"| {twin['correct']}/{twin['returns']} ({100 * twin['recall']:.0f} %) "
            f"| {every['false_positives']}/{every['strangers']} "
            f"| {every['wrong_returns']} | {precision} | {frames} "
            f"| {'-' if worst is None else f'{100 * worst:.1f} %'} |")
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Solve the crowds (cached), run the matcher, write and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true',
                        help='one small crowd, 150 frames, sigma 2 px (under a minute)')
    parser.add_argument('--jobs', type=int, default=2, help='worker processes')
    parser.add_argument('--split', choices=('train', 'benchmark', 'both'), default='both')
    parser.add_argument('--no-cache', action='store_true', help='re-run every solver')
    parser.add_argument('--warm', action='store_true',
                        help='also compare warm starts after correct matches (2 px, slow)')
    args = parser.parse_args(argv)
    splits = ('train', 'benchmark') if args.split == 'both' else (args.split,)
    if args.quick:
        config = {'sigmas': (2.0,), 'crowds': 1, 'people': 4, 'newcomers': 2, 'frames': 150}
        kinds = {'twins': {'train': 1, 'benchmark': 1}}
    else:
        config = {'sigmas': SIGMAS, 'crowds': 3, 'people': 8, 'newcomers': 4, 'frames': 300}
        kinds = {'twins': CROWDS, 'population': POPULATION_CROWDS}
    settings = BuildMatcher(PeopleMemory()).settings()
    text = ['# People recognition by build', '',
            'Twin-heavy crowds: '
            f"{config['people']} people (half of them 2.5-5 % twins of the others) and "
            f"{config['newcomers']} newcomers; population crowds: {POPULATION_PEOPLE} people "
            f"and {config['newcomers']} newcomers drawn from the adult model (scale "
            f'~N(1, {POPULATION_SCALE:g}), parts ~N(1, {POPULATION_JITTER:g}), left = right). '
            f"Tracks of {config['frames']} frames, robust "
            'solver, f = 1100 px, 3.5-6 m. Returns are matched against everyone remembered '
            '(twins included) and, for people without a twin, against the distinct people '
            'only; strangers are the newcomers and every returning track with its own first '
            'track left out of memory. Precision: correct matches over all matches. '
            f'Matcher settings: {settings}.', '']
    failures = []
    started = time.perf_counter()
    for split in splits:
        for kind, counts in kinds.items():
            people = POPULATION_PEOPLE if kind == 'population' else config['people']
            scenes = streams(split, config['sigmas'], counts[split], people,
                             config['newcomers'], config['frames'], args.jobs,
                             cache=not args.no_cache, kind=kind)
            rows = evaluate(scenes, {})
            text += [f'## {split} split, {kind} ({counts[split]} crowds)', '', table(rows), '']
            if kind == 'population':
                every = [d for c in range(counts[split]) for d in pair_differences(np.vstack(
                    [scenes[len(config['sigmas']) * c]['builds'][g]
                     for g in ('people', 'newcomers')]))]
                text += [f'{len(every)} pairs of builds in these crowds: '
                         f'{100 * np.mean(np.array(every) < 0.05):.0f} % under 5 % apart, '
                         f'{100 * np.mean(np.array(every) < 0.025):.1f} % under 2.5 %.', '']
            failures += [r for r in rows if r['matched'] is not None
                         and r['matched'] != r['truth'] and r['difference'] >= 0.05 - 1e-6]
        if args.warm and not args.quick:
            text += [f'### Warm start after a match ({split})', '',
                     warm_starts(split, 2.0, config, args.jobs), '',
                     warm_starts(split, 0.0, config, args.jobs), '']
    text.append(f'Ran in {time.perf_counter() - started:.0f} s.')
    OUTPUT.mkdir(parents=True, exist_ok=True)
    (OUTPUT / 'people_recognition.md').write_text('\n'.join(text) + '\n')
    print('\n'.join(text), flush=True)
    if failures:
        print(f'FAIL: {len(failures)} wrong matches between builds 5 % or more apart',
              file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())

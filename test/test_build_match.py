"""Recognising a returning person by their build: memory, matcher rules, a real-mocap run."""

import math

from jointed_motion_ros.build_match import (BuildMatcher, LOGLIK_FLOOR, merge_robust_states,
                                            PeopleMemory, RetiredPerson, unclip)
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.solvers import make_solver
from jointed_motion_ros.solvers.base import FrameObservation
from jointed_motion_ros.tools import builds, mocap, synthetic
import numpy as np
import pytest
import yaml

SKELETON = load_skeleton('h36m17')
PAIRS = SKELETON.symmetric_parts
FRAMES = 300  # a returning track's frames: the benchmark's tracks and the matcher's horizon
BUILD = np.array([0.12, 0.45, 0.46, 0.12, 0.45, 0.46, 0.12, 0.29, 0.10, 0.21, 0.19, 0.27,
                  0.23, 0.19, 0.27, 0.23])


def symmetric(values):
    return builds.symmetric(SKELETON, values)


def twin_build(rng, build, difference, kind):
    """Return a build ``difference`` (mean relative) from ``build``: by size or shape."""
    return builds.twin_build(rng, build, SKELETON, difference, kind)


def person(person_id, lengths=BUILD, relative=0.02, frames=300):
    lengths = np.asarray(lengths, dtype=float)
    return RetiredPerson(person_id, lengths, relative * lengths, frames, {'lengths': [1.0]}, 7)


def memory_of(*people, capacity=20):
    memory = PeopleMemory(capacity)
    for one in people:
        memory.add(one)
    return memory


def stream(build, seed, frames=300, bias=0.01):
    """Lengths converging to ``build`` (with a per-track bias per part) and their sigmas."""
    rng = np.random.default_rng(seed)
    offset = symmetric(rng.normal(0.0, bias, build.size))
    start = symmetric(rng.normal(0.0, 0.08, build.size))
    for t in range(1, frames + 1):
        settle = 1.0 / math.sqrt(t)
        jitter = rng.normal(0.0, 0.004, build.size)
        yield (build * (1.0 + offset + start * settle + jitter),
               build * (0.02 + 0.15 * settle), t)


def decide(matcher, frames):
    for lengths, uncertainty, t in frames:
        found = matcher.observe(lengths, uncertainty, t)
        if found is not None or matcher.decided:
            return found
    return None


def other_build(difference, kind='proportions', seed=0):
    return twin_build(np.random.default_rng(seed), BUILD, difference, kind)


# ----------------------------------------------------------------------------- memory

def test_memory_keeps_the_newest_oldest_first_and_take_removes():
    memory = memory_of(*(person(f'p{k}') for k in range(5)), capacity=3)
    assert [p.person_id for p in memory.people()] == ['p2', 'p3', 'p4'] and len(memory) == 3
    memory.add(person('p3'))  # the same id again: replaced, now the newest
    assert [p.person_id for p in memory.people()] == ['p2', 'p4', 'p3']
    taken = memory.take('p4')
    assert taken.person_id == 'p4' and memory.take('p4') is None
    assert [p.person_id for p in memory.people()] == ['p2', 'p3']
    nobody = memory_of(person('a'), capacity=0)
    assert len(nobody) == 0 and nobody.people() == []
    with pytest.raises(ValueError):
        PeopleMemory(-1)


def test_round_trip_through_yaml_and_bad_data_rejected():
    lengths = BUILD.copy()
    lengths[3] = np.nan
    one = RetiredPerson('track 7', lengths, 0.02 * BUILD, 321,
                        {'format': 'robust', 'lengths': [0.1, None]}, 123456789)
    back = RetiredPerson.from_dict(yaml.safe_load(yaml.safe_dump(one.to_dict())))
    assert back.person_id == 'track 7' and back.frames == 321 and back.retired_ns == 123456789
    np.testing.assert_array_equal(back.lengths, lengths)
    np.testing.assert_array_equal(back.uncertainty, 0.02 * BUILD)
    assert back.solver_state == {'format': 'robust', 'lengths': [0.1, None]}
    good = one.to_dict()
    bad = [None, [], {**good, 'person_id': ''}, {**good, 'person_id': 5},
           {**good, 'lengths': [0.1, -0.2]}, {**good, 'lengths': 'long'},
           {**good, 'uncertainty': good['uncertainty'][:3]}, {**good, 'frames': -1},
           {**good, 'frames': 2.5}, {**good, 'solver_state': [1]},
           {**good, 'lengths': [float('inf')] * 16}, {**good, 'lengths': ['a'] * 16}]
    for data in bad:
        with pytest.raises(ValueError):
            RetiredPerson.from_dict(data)
    memory = PeopleMemory(2)
    assert memory.from_list([good, bad[2], {**good, 'person_id': 'b'},
                             {**good, 'person_id': 'c'}]) == 2
    assert [p.person_id for p in memory.people()] == ['b', 'c']
    assert memory.from_list('junk') == 0 and len(memory) == 0
    restored = PeopleMemory()
    assert restored.from_list(yaml.safe_load(yaml.safe_dump(memory_of(
        person('x'), person('y')).to_list()))) == 2
    assert [p.person_id for p in restored.people()] == ['x', 'y']


# ----------------------------------------------------------------------------- rules

def test_matches_the_same_build_and_refuses_one_five_percent_off():
    for seed in range(4):
        matcher = BuildMatcher(memory_of(person('other', other_build(0.08, seed=seed)),
                                         person('same')), symmetric_parts=PAIRS)
        found = decide(matcher, stream(BUILD, seed))
        assert found is not None and found.person_id == 'same', (seed, matcher.last_scores)
        assert matcher.verdict == 'matched:same' and matcher.decided
        assert matcher.observe(BUILD, 0.02 * BUILD, 400) is None  # decided: None forever
        for kind in ('size', 'proportions'):
            near = person('near', other_build(0.05, kind, seed=seed))
            matcher = BuildMatcher(memory_of(near), symmetric_parts=PAIRS)
            assert decide(matcher, stream(BUILD, seed)) is None, (kind, matcher.last_scores)
            assert matcher.verdict == 'nobody'


def test_five_percent_off_among_many_with_wide_uncertainties_is_never_matched():
    # As at 5 px (one-sigma ~10 % per part, 1.5 % per-track biases): a returning build absent
    # from a memory of nine, one of them 5 % off, must give no match (the settings before the
    # population crowds took such a one in 2 of these 20)
    for seed in range(20):
        others = [other_build(0.08 + 0.01 * k, seed=10 * seed + k) for k in range(8)]
        others.append(other_build(0.05, 'size' if seed % 2 else 'proportions', seed=seed))
        matcher = BuildMatcher(memory_of(*(RetiredPerson(f'o{k}', b, 0.1 * b, 300)
                                           for k, b in enumerate(others))),
                               symmetric_parts=PAIRS)
        wide = ((lengths, 0.1 * lengths, t) for lengths, _, t in stream(BUILD, seed, bias=0.015))
        assert decide(matcher, wide) is None, (seed, matcher.verdict)


def test_margin_two_near_identical_builds_give_no_match():
    twin = person('twin', other_build(0.01, seed=3))
    matcher = BuildMatcher(memory_of(person('same'), twin), symmetric_parts=PAIRS)
    assert decide(matcher, stream(BUILD, 1)) is None
    assert matcher.verdict == 'nobody'
    assert min(matcher.last_scores.values()) < matcher.gate  # each alone would pass


def test_one_lucky_check_does_not_decide():
    matcher = BuildMatcher(memory_of(person('same'), person('far', other_build(0.15))),
                           symmetric_parts=PAIRS)
    far = other_build(0.3, 'size')
    t = 0
    for round_ in range(10):  # a good frame at every other check, far ones between
        for _ in range(matcher.check_every):
            t += 1
            lengths = BUILD if round_ % 2 == 0 else far
            assert matcher.observe(lengths, 0.02 * lengths, t + matcher.min_frames) is None
    assert not matcher.decided and matcher.verdict == 'pending'
    # the same answer at ``agree`` checks in a row decides, no earlier
    matcher = BuildMatcher(memory_of(person('same')), symmetric_parts=PAIRS)
    decided_at = None
    for t in range(1, 400):
        if matcher.observe(BUILD, 0.02 * BUILD, t) is not None:
            decided_at = t
            break
    assert decided_at == matcher.min_frames + (matcher.agree - 1) * matcher.check_every


def test_gives_up_after_the_horizon():
    matcher = BuildMatcher(PeopleMemory(), horizon=120)
    for t in range(1, 120):
        assert matcher.observe(BUILD, 0.02 * BUILD, t) is None
    assert not matcher.decided
    assert matcher.observe(BUILD, 0.02 * BUILD, 120) is None
    assert matcher.decided and matcher.verdict == 'nobody' and matcher.decided_at == 120
    matcher.memory.add(person('late'))
    assert matcher.observe(BUILD, 0.02 * BUILD, 121) is None  # decided stays decided
    with pytest.raises(ValueError):
        BuildMatcher(PeopleMemory(), agree=0)


def test_unknown_parts_do_not_count_and_too_few_never_match():
    lengths = BUILD.copy()
    lengths[:] = 0.0
    lengths[:3] = BUILD[:3]  # two units known: not enough to recognise anyone
    matcher = BuildMatcher(memory_of(person('same')), symmetric_parts=PAIRS, horizon=200)
    for t in range(1, 201):
        assert matcher.observe(lengths, np.where(lengths > 0, 0.02 * BUILD, np.nan), t) is None
    assert matcher.verdict == 'nobody' and math.isinf(matcher.last_scores['same'])


# ----------------------------------------------------------------------------- real solver

def clip_lengths(positions):
    return builds.clip_lengths(positions, SKELETON)


def solve_track(positions, lengths, azimuth, distance):
    """Re-pose a clip to ``lengths`` top-down, view it, solve with robust (0 px)."""
    truth = mocap.in_view(builds.repose(positions, SKELETON, lengths), SKELETON, azimuth,
                          distance=distance)
    _, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, reference=SKELETON)
    solver = make_solver('robust', SKELETON)
    lengths, uncertainty = [], []
    for t in range(len(truth)):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        solution = solver.solve(FrameObservation(origins, directions, float(depths[t]),
                                                 conf[t], int(round(t * 1e9 / 30.0))))
        lengths.append(solution.lengths)
        uncertainty.append(solution.uncertainty)
    return np.array(lengths), np.array(uncertainty), solver.to_state()


def solve_real_tracks():
    """Solve a tiny crowd on real motion capture with robust at 0 px: streams and states."""
    clips = mocap.load_clips('train', derived=False)
    base = np.mean([clip_lengths(c.positions) for c in clips], axis=0)
    for a, b in PAIRS:
        base[a] = base[b] = 0.5 * (base[a] + base[b])
    rng = np.random.default_rng(5)
    people_builds = [base, twin_build(rng, base, 0.08, 'size'),
                     twin_build(rng, base, 0.08, 'proportions')]
    long_clips = [c for c in clips if len(c.positions) >= 600]
    plan = [(0, long_clips[0], 0, 300), (1, long_clips[1], 0, 120), (2, long_clips[2], 0, 120),
            (0, long_clips[3], 300, FRAMES)]
    return [(who, solve_track(clip.positions[begin:begin + frames], people_builds[who],
                              0.5 + who, 4.0 + 0.5 * who)) for who, clip, begin, frames in plan]


@pytest.fixture(scope='module')
def real_tracks():
    return solve_real_tracks()


def test_real_motion_returning_person_is_recognised(real_tracks):
    memory = PeopleMemory()
    for who, (lengths, uncertainty, state) in real_tracks[:3]:
        memory.add(RetiredPerson(f'p{who}', lengths[-1], uncertainty[-1], len(lengths), state, 0))
    lengths, uncertainty, _ = real_tracks[3][1]
    matcher = BuildMatcher(memory, symmetric_parts=PAIRS)
    found = decide(matcher, zip(lengths, uncertainty, range(1, FRAMES + 1)))
    assert found is not None and found.person_id == 'p0', matcher.last_scores
    assert matcher.verdict == 'matched:p0' and matcher.decided_at <= FRAMES


def test_merge_robust_states_adds_the_evidence_and_keeps_the_new_tracks(real_tracks):
    retired, current = real_tracks[0][1][2], real_tracks[3][1][2]
    merged = merge_robust_states(retired, current, PAIRS)
    assert merged['tracking'] == current['tracking'] and merged['noise'] == current['noise']
    np.testing.assert_allclose(merged['count'], np.add(retired['count'], current['count']))
    # Tempered (noise-free curves are too sharp to sum as they are), each state merged with
    # itself reads its own stored evidence back; the merge of the two lies between them (one
    # grid step of slack) and is no less certain than the new track.
    merged = merge_robust_states(retired, current, PAIRS, temper=0.01)
    count = np.array(merged['count'])  # the retired frames count less where they were sharp
    assert np.all(count >= np.array(current['count'])) and np.all(
        count <= np.add(retired['count'], current['count']) + 1e-9)
    alone = [np.array(merge_robust_states(s, s, PAIRS, temper=0.01)['lengths'])
             for s in (retired, current)]
    step = 1.0 + math.log(3.0 / 0.02) / 767
    lengths = np.array(merged['lengths'])
    assert np.all(lengths >= np.minimum(*alone) / step) and np.all(
        lengths <= np.maximum(*alone) * step)
    stat = [np.array(s['uncertainty_stat'], dtype=float) for s in (retired, current, merged)]
    assert np.all(stat[2] <= np.maximum(stat[1] * 1.05, (step - 1.0) * lengths))  # grid step
    solver = make_solver('robust', SKELETON)
    solver.from_state(merged)  # the solver takes it, tracks and all, and solves on
    np.testing.assert_allclose(solver.measured_lengths, lengths)
    assert np.all(solver.lengths >= lengths)  # and the new track's learned torso widths
    assert solver.to_state()['tracking'] == current['tracking']
    with pytest.raises(ValueError):
        merge_robust_states({'lengths': [0.1]}, current)
    with pytest.raises(ValueError):
        merge_robust_states(retired, {**current, 'grid': [0.01, 3.0, 10]})


def test_unclip_continues_a_clipped_curve_along_its_edge_tangent():
    grid = np.arange(40, dtype=float)
    row = -0.5 * ((grid - 20.0) / 2.0) ** 2  # a parabola, clipped 60 below its peak
    stored = np.maximum(row, -LOGLIK_FLOOR)
    flat = np.zeros(40)  # no evidence: left as it is
    out = unclip(np.stack([stored, flat]))
    free = stored > -LOGLIK_FLOOR
    np.testing.assert_array_equal(out[0, free], stored[free])
    np.testing.assert_array_equal(out[1], flat)
    assert np.all(out[0, ~free] < -LOGLIK_FLOOR)  # ruled out more firmly than the clip said
    assert np.all(np.diff(out[0, :20]) > 0.0) and np.all(np.diff(out[0, 20:]) < 0.0)
    assert np.all(out[0] >= row - 1e-9)  # the tangent of a concave curve: never below it
    merged = unclip(np.stack([stored, np.roll(stored, 6)])).sum(axis=0)
    assert 22 <= int(np.argmax(merged)) <= 24  # two disagreeing sharp curves meet halfway


def test_a_state_merged_mid_track_solves_on_like_the_uninterrupted_track():
    clip = next(c for c in mocap.load_clips('train', derived=False) if len(c.positions) >= 200)
    truth = mocap.in_view(clip.positions[:200], SKELETON, 0.7, distance=4.5)
    _, camera = synthetic.default_camera()
    pixels, conf, depths = synthetic.observe(camera, truth, reference=SKELETON)

    def frame(t):
        origins, directions = camera.rays(pixels[t], float(depths[t]))
        return FrameObservation(origins, directions, float(depths[t]), conf[t],
                                int(round(t * 1e9 / 30.0)))

    solver = make_solver('robust', SKELETON)
    for t in range(120):
        solver.solve(frame(t))
    state = solver.to_state()
    restored = make_solver('robust', SKELETON)
    # merged with an empty track's evidence (no frames): only the stored curves go through
    empty = {**state, 'loglik': [[0.0] * len(row) for row in state['loglik']],
             'count': [0.0] * len(state['count']),
             'moments': [[0.0] * 4 for _ in state['moments']]}
    restored.from_state(merge_robust_states(empty, state, PAIRS))
    plain = make_solver('robust', SKELETON)
    plain.from_state(state)  # the curves as stored
    for t in range(120, 200):
        expected = solver.solve(frame(t)).lengths
        got = restored.solve(frame(t)).lengths
        clipped = plain.solve(frame(t)).lengths
    off, off_clipped = np.abs(got / expected - 1.0), np.abs(clipped / expected - 1.0)
    # noise-free curves are bumpy, not concave: the tangent is not exact (the hips here, 5 %)
    assert off.mean() < 0.01 and off.max() < 0.06, off
    assert off.mean() <= off_clipped.mean() + 1e-9  # never worse than the curves as stored

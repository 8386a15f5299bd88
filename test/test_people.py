"""The People core (no ROS) and ``jointed_motion_replay --people``."""

import tracemalloc

from jointed_motion_ros.people import IDENTICAL_WINDOW, People
from jointed_motion_ros.pipeline import Pipeline, PipelineConfig
from jointed_motion_ros.replay import main as replay_main
from jointed_motion_ros.skeleton import load_skeleton
from jointed_motion_ros.tools import synthetic
from jointed_motion_ros.tools.bagfile import read_output_bag, write_people_bag
import numpy as np
import pytest
import yaml

SKELETON = load_skeleton('h36m17')
BASE = synthetic.human_lengths(SKELETON)
INFO, CAMERA = synthetic.default_camera()
SECOND = 1_000_000_000


def frames(scale: float, n: int, seed: int, t0: int = 0, noise: float = 1.0):
    """Return (stamps, pixels, confidences, depths, lengths) of one person walking."""
    lengths = BASE * scale
    motion = synthetic.make_motion(SKELETON, lengths, n, motion='walk', seed=seed)
    pixels, confidences, depths = synthetic.observe(CAMERA, motion, noise_px=noise, seed=seed)
    stamps = [t0 + int(i * SECOND / 30) for i in range(n)]
    return stamps, pixels, confidences, depths, lengths


def feed(people: People, person_id: str, data, every=None) -> list:
    """Feed one person's frames (depth, then keypoints); return the solved frames."""
    stamps, pixels, confidences, depths = data[:4]
    out = []
    for i, stamp in enumerate(stamps):
        out += people.on_depth(person_id, stamp, depths[i], stamp)
        out += people.on_keypoints(person_id, stamp, 'cam', pixels[i], confidences[i], stamp)
        if every is not None:
            every(stamp)
    return out


def make_people(tmp_path=None, method='robust', **kwargs) -> People:
    config = PipelineConfig(method=method, state_file=str(tmp_path / 'people.yaml')
                            if tmp_path is not None else None)
    logs = []
    people = People(config, log=lambda level, message: logs.append((level, message)),
                    **kwargs)
    people.logs = logs
    people.on_camera_info(INFO)
    return people


def median_error(lengths, truth) -> float:
    return float(np.median(np.abs(np.asarray(lengths) / truth - 1.0)))


def test_each_person_is_solved_as_if_alone():
    people = make_people()
    a, b = frames(0.95, 60, 1), frames(1.1, 60, 2)
    together = {'a': [], 'b': []}
    for i in range(60):  # interleaved, as from one tracker
        for person_id, data in (('a', a), ('b', b)):
            stamp = data[0][i]
            together[person_id] += people.on_depth(person_id, stamp, data[3][i], stamp)
            together[person_id] += people.on_keypoints(person_id, stamp, 'cam', data[1][i],
                                                       data[2][i], stamp)
    for person_id, data in (('a', a), ('b', b)):
        alone = Pipeline(PipelineConfig(method='robust'))
        alone.on_camera_info(INFO)
        expected = []
        for i, stamp in enumerate(data[0]):
            expected += alone.on_depth(stamp, data[3][i], stamp)
            expected += alone.on_keypoints(stamp, 'cam', data[1][i], data[2][i], stamp)
        assert len(together[person_id]) == len(expected) == 60
        for mine, theirs in zip(together[person_id], expected):
            np.testing.assert_array_equal(mine.joints, theirs.joints)
            np.testing.assert_array_equal(mine.lengths, theirs.lengths)


def test_silent_people_retire_and_memory_keeps_the_newest(tmp_path):
    people = make_people(memory=2, timeout_s=1.0)
    for k, person_id in enumerate(('a', 'b', 'c')):
        feed(people, person_id, frames(1.0 + 0.05 * k, 40, k, t0=k * 10 * SECOND))
        people.retire_silent((k * 10 + 5) * SECOND)
        assert person_id not in people.people
    assert [p.person_id for p in people.memory.people()] == ['b', 'c']
    counters = people.counters
    assert counters['people_retired'] == 3 and counters['frames_solved'] == 120
    short = frames(1.0, 10, 9, t0=50 * SECOND)  # too short a track to remember
    feed(people, 'd', short)
    people.retire('d', 60 * SECOND)
    assert [p.person_id for p in people.memory.people()] == ['b', 'c']


def test_a_returning_id_gets_its_lengths_back_at_once():
    people = make_people(timeout_s=1.0)
    first = frames(1.08, 200, 3)
    feed(people, 'p7', first)
    learned = people.people['p7'].pipeline.solver.lengths.copy()
    assert median_error(learned, first[4]) < 0.03
    people.retire_silent(20 * SECOND)
    again = frames(1.08, 2, 4, t0=30 * SECOND)
    results = feed(people, 'p7', again)
    assert median_error(results[0].lengths, first[4]) < 0.03
    assert people.people['p7'].origin == 'returned'
    assert people.counters['people_returned'] == 1


def test_a_new_id_is_recognised_by_build_and_another_build_is_not():
    people = make_people(timeout_s=1.0)
    tall, short = frames(1.12, 300, 5), frames(0.9, 300, 6, t0=20 * SECOND)
    feed(people, 'tall', tall)
    feed(people, 'short', short)
    people.retire_silent(40 * SECOND)
    newcomer = frames(1.12, 300, 7, t0=50 * SECOND)
    feed(people, 'new_id', newcomer)
    assert people.people['new_id'].origin == "recognised as 'tall'"
    assert 'tall' not in [p.person_id for p in people.memory.people()]
    stranger = frames(1.0, 300, 8, t0=70 * SECOND)  # 10 % from 'short', 12 % from 'tall'
    feed(people, 'stranger', stranger)
    assert people.people['stranger'].origin == 'new'
    assert people.counters['people_recognised'] == 1


def test_a_changed_pose_count_drops_for_that_id_only():
    people = make_people()
    a, b = frames(1.0, 20, 1), frames(1.1, 20, 2)
    for i in range(20):
        for person_id, data in (('a', a), ('b', b)):
            stamp = data[0][i]
            pixels, confidences = data[1][i], data[2][i]
            if person_id == 'a' and i >= 10:
                pixels, confidences = pixels[:12], confidences[:12]  # another skeleton
            people.on_depth(person_id, stamp, data[3][i], stamp)
            people.on_keypoints(person_id, stamp, 'cam', pixels, confidences, stamp)
    assert people.people['a'].pipeline.counters['dropped_wrong_joint_count'] == 10
    assert people.people['b'].pipeline.counters.get('dropped_wrong_joint_count', 0) == 0
    assert people.people['b'].frames_solved == 20
    assert people.counters['dropped_wrong_joint_count'] == 10


def test_identical_keypoints_of_two_ids_are_solved_independently_with_a_warning():
    people = make_people()
    a = frames(1.0, 5, 1)
    feed(people, 'a', a)
    feed(people, 'twin', a)
    assert people.counters['identical_keypoints'] == 5
    warnings = [m for level, m in people.logs if level == 'warn' and 'identical' in m]
    assert len(warnings) == 1 and "'a'" in warnings[0] and "'twin'" in warnings[0]
    assert people.people['a'].frames_solved == people.people['twin'].frames_solved == 5


def test_reset_forgets_everyone_and_the_memory():
    people = make_people(timeout_s=1.0)
    feed(people, 'a', frames(1.0, 40, 1))
    feed(people, 'b', frames(1.1, 40, 2, t0=10 * SECOND))
    people.retire('a', 20 * SECOND)
    assert len(people.memory) == 1
    people.reset()
    assert len(people.memory) == 0
    assert np.all(people.people['b'].pipeline.solver.lengths == 0.0)


def test_a_bad_person_id_is_dropped_and_counted():
    people = make_people()
    a = frames(1.0, 1, 1)
    assert people.on_keypoints('no/slash', a[0][0], 'cam', a[1][0], a[2][0]) == []
    assert people.counters['dropped_bad_person_id'] == 1 and not people.people


def test_a_thousand_tracks_over_an_hour_keep_memory_flat():
    people = make_people(method='seed', memory=20, timeout_s=2.0)
    data = frames(1.0, 3, 1)

    def run(first: int, count: int) -> None:
        for k in range(first, first + count):
            t0 = k * 3 * SECOND  # 1 000 tracks in 50 min of sim time
            shifted = ([s + t0 for s in data[0]],) + data[1:]
            feed(people, f'id{k}', shifted)
            people.retire_silent(t0)
    run(0, 200)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    run(200, 800)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert people.counters['people_started'] == 1000
    assert len(people.people) <= 1 and len(people.memory) == 0  # 3 frames: none remembered
    assert len(people._recent) <= IDENTICAL_WINDOW
    assert grown < 2_000_000, f'{grown} bytes more after 800 more tracks'


def test_the_state_file_keeps_the_memory_and_sets_a_single_person_state_aside(tmp_path):
    people = make_people(tmp_path, timeout_s=1.0)
    feed(people, 'kim', frames(1.05, 60, 2))
    _, saved = people.close(10 * SECOND)
    assert saved
    document = yaml.safe_load((tmp_path / 'people.yaml').read_text())
    assert [p['person_id'] for p in document['solver']['people']] == ['kim']
    again = make_people(tmp_path)
    assert [p.person_id for p in again.memory.people()] == ['kim']
    single = Pipeline(PipelineConfig(method='robust', state_file=str(tmp_path / 'one.yaml')))
    single.save_state()
    refused = People(PipelineConfig(method='robust', state_file=str(tmp_path / 'one.yaml')))
    assert refused.state_status.startswith('set aside')
    assert list(tmp_path.glob('one.yaml.rejected-*'))


# ----------------------------------------------------------------------------- replay

@pytest.fixture(scope='module')
def people_bag(tmp_path_factory):
    """Write a bag of three people: two walk together, then one comes back as a new id."""
    path = tmp_path_factory.mktemp('bags') / 'people'
    one, two = frames(0.92, 150, 1), frames(1.1, 150, 2)
    back = frames(1.1, 150, 3, t0=20 * SECOND)
    write_people_bag(path, INFO, {'p1': one[:4], 'p2': two[:4], 'p3': back[:4]}, 'cam')
    return path, {'p1': one[4], 'p2': two[4], 'p3': back[4]}


@pytest.mark.parametrize('causal', [False, True], ids=['whole_bag', 'causal'])
def test_replay_people_writes_each_persons_topics(people_bag, tmp_path, causal, capsys):
    path, truths = people_bag
    out = tmp_path / 'out'
    args = [str(path), str(out), '--people', '-p', "state_file:=''", '-q']
    assert replay_main(args + (['--causal'] if causal else [])) == 0
    text = capsys.readouterr().out
    assert '3 tracks written: p1, p2, p3' in text
    for person_id, truth in truths.items():
        stamps, joints, lengths = read_output_bag(
            out, f'/humans/bodies/{person_id}/joints_3d',
            f'/humans/bodies/{person_id}/part_lengths')
        assert len(stamps) == 150 and np.all(np.diff(stamps) > 0)
        assert median_error(lengths[-1], truth) < 0.05, person_id
    p1 = read_output_bag(out, '/humans/bodies/p1/joints_3d', '/humans/bodies/p1/part_lengths')
    p2 = read_output_bag(out, '/humans/bodies/p2/joints_3d', '/humans/bodies/p2/part_lengths')
    assert 1.1 < np.median(p2[2][-1] / p1[2][-1]) < 1.3


def test_replay_people_recognises_the_returning_build(people_bag, tmp_path, capsys):
    path, _ = people_bag
    out = tmp_path / 'out'
    assert replay_main([str(path), str(out), '--people', '--causal', '-p', "state_file:=''",
                        '-p', 'person_timeout:=1.0', '-v']) == 0
    assert "person 'p3' recognised as 'p2'" in capsys.readouterr().err


def test_replay_people_without_people_topics_is_refused(tmp_path, capsys):
    stamps, pixels, confidences, depths, _ = frames(1.0, 3, 1)
    from jointed_motion_ros.tools.bagfile import write_input_bag
    write_input_bag(tmp_path / 'single', INFO, stamps, pixels, confidences, depths, 'cam')
    assert replay_main([str(tmp_path / 'single'), str(tmp_path / 'out'), '--people']) == 3
    assert 'no topic /humans/bodies/<id>/keypoints' in capsys.readouterr().err

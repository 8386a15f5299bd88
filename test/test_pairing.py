"""Stamp pairing of keypoints and depth: tolerance, closest partner, bounded buffers, drops."""

from jointed_motion_ros.pairing import StampPairer

MS = 1_000_000


def test_pairs_within_tolerance_in_either_order():
    pairer = StampPairer(tolerance_ns=5 * MS)
    assert pairer.add_keypoints(100 * MS, 'a') == []
    pairs = pairer.add_depth(103 * MS, 2.0)
    assert [(p.keypoints, p.depth, p.depth_stamp_ns) for p in pairs] == [('a', 2.0, 103 * MS)]
    assert pairer.add_depth(200 * MS, 3.0) == []
    pairs = pairer.add_keypoints(196 * MS, 'b')
    assert [(p.keypoints_stamp_ns, p.keypoints, p.depth) for p in pairs] == [(196 * MS, 'b', 3.0)]
    assert pairer.pending == (0, 0)


def test_never_pairs_outside_tolerance_and_counts_the_drop():
    pairer = StampPairer(tolerance_ns=5 * MS)
    assert pairer.add_keypoints(100 * MS, 'a') == []
    assert pairer.add_depth(106 * MS, 2.0) == []      # 6 ms away: no pair
    assert pairer.counters['unpaired_keypoints'] == 1  # the depth stream passed frame a
    pairs = pairer.add_keypoints(108 * MS, 'b')
    assert [p.keypoints for p in pairs] == ['b']
    assert pairer.pending == (0, 0)


def test_takes_the_closest_partner():
    pairer = StampPairer(tolerance_ns=10 * MS)
    pairer.add_depth(100 * MS, 1.0)
    pairer.add_depth(104 * MS, 2.0)
    pairs = pairer.add_keypoints(103 * MS, 'a')
    assert [p.depth for p in pairs] == [2.0]
    assert pairer.counters['unpaired_depth'] == 0
    assert pairer.pending == (0, 1)


def test_late_depth_after_keypoints_moved_on_is_dropped_not_paired():
    pairer = StampPairer(tolerance_ns=5 * MS)
    pairer.add_keypoints(100 * MS, 'a')
    pairer.add_keypoints(200 * MS, 'b')
    assert pairer.add_depth(150 * MS, 1.0) == []
    assert pairer.counters['unpaired_depth'] == 1
    assert pairer.counters['unpaired_keypoints'] == 1  # 'a' can no longer pair
    assert [p.keypoints for p in pairer.add_depth(201 * MS, 2.0)] == ['b']


def test_buffers_are_bounded_and_overflow_counted():
    pairer = StampPairer(tolerance_ns=1 * MS, max_pending=50)
    for index in range(10_000):
        assert pairer.add_keypoints(index * 33 * MS, index) == []
    assert pairer.pending == (50, 0)
    assert pairer.counters['keypoints_overflow'] == 10_000 - 50
    pairs = pairer.add_depth(9_999 * 33 * MS, 1.0)
    assert [p.keypoints for p in pairs] == [9_999]


def test_out_of_order_arrivals_are_kept_in_stamp_order():
    pairer = StampPairer(tolerance_ns=1 * MS)
    for stamp in (300, 100, 200):
        pairer.add_keypoints(stamp * MS, stamp)
    assert [p.keypoints for p in pairer.add_depth(100 * MS, 1.0)] == [100]
    assert [p.keypoints for p in pairer.add_depth(200 * MS, 1.0)] == [200]
    assert [p.keypoints for p in pairer.add_depth(300 * MS, 1.0)] == [300]


def test_reset_counts_waiting_items_and_forgets_stamps():
    pairer = StampPairer(tolerance_ns=1 * MS)
    pairer.add_keypoints(500 * MS, 'x')
    pairer.add_depth(900 * MS, 1.0)
    pairer.reset()
    assert pairer.pending == (0, 0)
    # After a reset an earlier stamp (a looped bag) pairs again.
    pairer.add_keypoints(10 * MS, 'y')
    assert [p.keypoints for p in pairer.add_depth(10 * MS, 2.0)] == ['y']

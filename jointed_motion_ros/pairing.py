"""
Pairing of keypoint frames with reference depths by stamp, bounded, with drop counts.

A keypoints frame and a depth pair up when their stamps differ by at most the tolerance; each
takes the closest waiting partner. Waiting items are kept in stamp order in bounded buffers. An
item is dropped (and counted) once it can no longer be paired: when the other stream has moved
past its stamp by more than the tolerance, or when its buffer is full. Nothing is ever paired
with a partner outside the tolerance, so no frame is solved with stale depth.
"""

from collections import deque
from dataclasses import dataclass
from typing import Any, Deque, Generic, List, Optional, TypeVar

Payload = TypeVar('Payload')


@dataclass
class Pair(Generic[Payload]):
    """A keypoints payload with its depth."""

    keypoints_stamp_ns: int
    keypoints: Payload
    depth_stamp_ns: int
    depth: float


@dataclass
class _Waiting:
    stamp_ns: int
    value: Any


class StampPairer(Generic[Payload]):
    """Pairs two stamped streams within a tolerance, with bounded waiting buffers."""

    def __init__(self, tolerance_ns: int, max_pending: int = 100) -> None:
        """Pair stamps at most ``tolerance_ns`` apart; keep at most ``max_pending`` waiting."""
        if tolerance_ns < 0:
            raise ValueError('tolerance_ns must be >= 0')
        if max_pending < 1:
            raise ValueError('max_pending must be >= 1')
        self.tolerance_ns = int(tolerance_ns)
        self.max_pending = int(max_pending)
        self._keypoints: Deque[_Waiting] = deque()
        self._depths: Deque[_Waiting] = deque()
        self._newest_keypoints_ns: Optional[int] = None
        self._newest_depth_ns: Optional[int] = None
        self.counters = {'unpaired_keypoints': 0, 'unpaired_depth': 0,
                         'keypoints_overflow': 0, 'depth_overflow': 0}

    @property
    def pending(self) -> tuple[int, int]:
        """Return how many keypoint frames and depths wait for a partner."""
        return len(self._keypoints), len(self._depths)

    def add_keypoints(self, stamp_ns: int, payload: Payload) -> List[Pair[Payload]]:
        """Offer a keypoints frame; return the pairs it completes (zero or one)."""
        stamp_ns = int(stamp_ns)
        self._newest_keypoints_ns = _newest(self._newest_keypoints_ns, stamp_ns)
        self._expire(self._depths, self._newest_keypoints_ns, 'unpaired_depth')
        match = self._take_closest(self._depths, stamp_ns)
        if match is not None:
            return [Pair(stamp_ns, payload, match.stamp_ns, match.value)]
        if self._newest_depth_ns is not None and \
                stamp_ns < self._newest_depth_ns - self.tolerance_ns:
            self.counters['unpaired_keypoints'] += 1  # its depth has already gone by
            return []
        self._insert(self._keypoints, _Waiting(stamp_ns, payload), 'keypoints_overflow')
        return []

    def add_depth(self, stamp_ns: int, depth: float) -> List[Pair[Payload]]:
        """Offer a depth; return the pairs it completes (zero or one)."""
        stamp_ns = int(stamp_ns)
        self._newest_depth_ns = _newest(self._newest_depth_ns, stamp_ns)
        self._expire(self._keypoints, self._newest_depth_ns, 'unpaired_keypoints')
        match = self._take_closest(self._keypoints, stamp_ns)
        if match is not None:
            return [Pair(match.stamp_ns, match.value, stamp_ns, depth)]
        if self._newest_keypoints_ns is not None and \
                stamp_ns < self._newest_keypoints_ns - self.tolerance_ns:
            self.counters['unpaired_depth'] += 1
            return []
        self._insert(self._depths, _Waiting(stamp_ns, depth), 'depth_overflow')
        return []

    def reset(self) -> None:
        """Forget everything waiting (counted as unpaired) and the newest stamps seen."""
        self.counters['unpaired_keypoints'] += len(self._keypoints)
        self.counters['unpaired_depth'] += len(self._depths)
        self._keypoints.clear()
        self._depths.clear()
        self._newest_keypoints_ns = None
        self._newest_depth_ns = None

    def _expire(self, waiting: Deque[_Waiting], newest_other_ns: int, counter: str) -> None:
        """Drop waiting items the other stream has passed by more than the tolerance."""
        while waiting and waiting[0].stamp_ns < newest_other_ns - self.tolerance_ns:
            waiting.popleft()
            self.counters[counter] += 1

    def _take_closest(self, waiting: Deque[_Waiting], stamp_ns: int) -> Optional[_Waiting]:
        """Remove and return the waiting item closest to ``stamp_ns`` within tolerance."""
        best_index = -1
        best_gap = self.tolerance_ns + 1
        for index, item in enumerate(waiting):
            gap = abs(item.stamp_ns - stamp_ns)
            if gap < best_gap:
                best_index, best_gap = index, gap
            elif item.stamp_ns > stamp_ns:
                break  # stamp order: the gaps only grow from here
        if best_index < 0:
            return None
        item = waiting[best_index]
        del waiting[best_index]
        return item

    def _insert(self, waiting: Deque[_Waiting], item: _Waiting, overflow_counter: str) -> None:
        """Insert in stamp order; drop the oldest when the buffer is full."""
        if waiting and item.stamp_ns < waiting[-1].stamp_ns:
            index = next(i for i, other in enumerate(waiting) if other.stamp_ns > item.stamp_ns)
            waiting.insert(index, item)
        else:
            waiting.append(item)
        while len(waiting) > self.max_pending:
            waiting.popleft()
            self.counters[overflow_counter] += 1


def _newest(current: Optional[int], stamp_ns: int) -> int:
    return stamp_ns if current is None else max(current, stamp_ns)

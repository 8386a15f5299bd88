"""TEMPORARY local stand-in (not committed): replaced by helper's build_match."""
from dataclasses import dataclass

import numpy as np


@dataclass
class RetiredPerson:
    person_id: str
    lengths: np.ndarray
    uncertainty: np.ndarray
    frames: int
    solver_state: dict
    retired_ns: int

    def to_dict(self):
        return {'person_id': self.person_id, 'lengths': [float(x) for x in self.lengths],
                'uncertainty': [float(x) for x in self.uncertainty], 'frames': self.frames,
                'solver_state': self.solver_state, 'retired_ns': self.retired_ns}

    @classmethod
    def from_dict(cls, d):
        return cls(str(d['person_id']), np.array(d['lengths'], float),
                   np.array(d['uncertainty'], float), int(d['frames']), dict(d['solver_state']),
                   int(d['retired_ns']))


class PeopleMemory:

    def __init__(self, capacity=20):
        self.capacity = capacity
        self._people = []

    def add(self, p):
        self._people = [q for q in self._people if q.person_id != p.person_id] + [p]
        if self.capacity <= 0:
            self._people = []
        del self._people[:-self.capacity or None]

    def take(self, pid):
        for i, q in enumerate(self._people):
            if q.person_id == pid:
                return self._people.pop(i)
        return None

    def people(self):
        return list(self._people)

    def __len__(self):
        return len(self._people)

    def to_list(self):
        return [p.to_dict() for p in self._people]

    def from_list(self, data):
        n = 0
        for d in data:
            try:
                self.add(RetiredPerson.from_dict(d))
                n += 1
            except (KeyError, TypeError, ValueError):
                pass
        return n


class BuildMatcher:

    def __init__(self, memory, **settings):
        self.memory = memory
        self.decided = False
        self.verdict = 'pending'
        self._agree = []

    def observe(self, lengths, uncertainty, frames):
        if self.decided or frames < 60 or frames % 15:
            return None
        best, second = None, None
        for p in self.memory.people():
            rel = np.nanmedian(np.abs(lengths - p.lengths) / np.maximum(p.lengths, 1e-6))
            if best is None or rel < best[0]:
                best, second = (rel, p), best
            elif second is None or rel < second[0]:
                second = (rel, p)
        if best is None or best[0] > 0.02 or (second and second[0] < 2 * best[0]):
            self._agree = []
        else:
            self._agree.append(best[1].person_id)
            if len(self._agree) >= 3 and len(set(self._agree[-3:])) == 1:
                self.decided = True
                self.verdict = 'matched:' + best[1].person_id
                return best[1]
        if frames > 600:
            self.decided = True
            self.verdict = 'nobody'
        return None

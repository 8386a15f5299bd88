"""
Recognising a returning person by their build: retired people's lengths, and a matcher.

Plain Python + numpy, no ROS. A person's learned part lengths live as long as their track; when
the track ends the person is *retired* into a ``PeopleMemory`` (the newest ``capacity`` kept).
When a new track appears, a ``BuildMatcher`` compares its lengths, frame by frame as they
converge, with every remembered person, and answers once it is sure:

* per part, the log-length difference over its combined one-sigma (both tracks' uncertainties
  times ``sigma_scale``, and a modelling floor ``floor`` relative, for the biases the
  estimator does not share between two tracks of one person: other motion, another
  distance), ``z``; symmetric pairs (which the robust solver pools) count as one part;
* a candidate's score is the mean of ``z**2`` over the parts both know, the ``trim`` largest
  left out (one badly estimated part cannot decide), plus ``size_weight`` (off by default: it
  did not separate better) times the squared mean ``z``, an overall-size term;
* a check passes for the best candidate when its score is under ``gate`` and the second best
  scores at least ``margin`` more; checks run every ``check_every`` frames once the track has
  ``min_frames`` solved frames, and ``agree`` passing checks in a row for the same person
  decide; after ``horizon`` frames without a decision the answer is nobody.

``merge_robust_states`` combines a retired person's robust solver state with the new track's:
the length evidence (log-likelihoods, unclipped, and counts) of both, the tracks (keypoint and
reflection filters) and noise level of the new one, so the warm start loses neither.
"""

from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np


@dataclass
class RetiredPerson:
    """A person whose track ended: their learned lengths and the solver state to warm-start."""

    person_id: str
    """The id the person had."""
    lengths: np.ndarray
    """(P,) part lengths (m), NaN = unknown."""
    uncertainty: np.ndarray
    """(P,) one-sigma length uncertainties (m), NaN = unknown."""
    frames: int
    """Frames solved in the person's track."""
    solver_state: dict = field(default_factory=dict)
    """Opaque ``solver.to_state()`` data, for the warm start."""
    retired_ns: int = 0
    """When the track ended (ns)."""

    def __post_init__(self) -> None:
        """Hold the lengths and uncertainties as float arrays (0 length = unknown = NaN)."""
        self.lengths = np.array(self.lengths, dtype=float).reshape(-1)
        self.uncertainty = np.array(self.uncertainty, dtype=float).reshape(-1)
        self.lengths[~(self.lengths > 0.0)] = np.nan

    def to_dict(self) -> dict:
        """Return plain YAML-able data (NaN as None) that ``from_dict`` reads back."""
        return {'person_id': str(self.person_id), 'lengths': _plain(self.lengths),
                'uncertainty': _plain(self.uncertainty), 'frames': int(self.frames),
                'solver_state': self.solver_state, 'retired_ns': int(self.retired_ns)}

    @classmethod
    def from_dict(cls, data: dict) -> 'RetiredPerson':
        """Read ``to_dict`` data; raise ValueError when it is malformed."""
        if not isinstance(data, dict):
            raise ValueError('a retired person must be a mapping')
        person_id = data.get('person_id')
        if not isinstance(person_id, str) or not person_id:
            raise ValueError('a retired person needs a non-empty string person_id')
        lengths = _numbers(data.get('lengths'), 'lengths')
        uncertainty = _numbers(data.get('uncertainty'), 'uncertainty')
        if lengths.size == 0 or lengths.shape != uncertainty.shape:
            raise ValueError(f'{person_id}: lengths and uncertainty must be equally long lists')
        frames = data.get('frames', 0)
        retired_ns = data.get('retired_ns', 0)
        for name, value in (('frames', frames), ('retired_ns', retired_ns)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f'{person_id}: {name} must be an integer >= 0')
        state = data.get('solver_state', {})
        if state is None:
            state = {}
        if not isinstance(state, dict):
            raise ValueError(f'{person_id}: solver_state must be a mapping')
        return cls(person_id, lengths, uncertainty, frames, state, retired_ns)


def _plain(values: np.ndarray) -> list:
    """Floats as a list, NaN as None."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=float)]


def _numbers(values, name: str) -> np.ndarray:
    """Read a list of numbers (None / NaN = unknown, else finite, >= 0) as a float array."""
    if not isinstance(values, (list, tuple)):
        raise ValueError(f'{name} must be a list of numbers')
    out = []
    for value in values:
        if value is None:
            out.append(math.nan)
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{name} must hold numbers, not {value!r}')
        value = float(value)
        if math.isinf(value) or value < 0.0:
            raise ValueError(f'{name} must be finite and >= 0, not {value!r}')
        out.append(value)
    return np.array(out, dtype=float)


class PeopleMemory:
    """The most recently retired people, oldest first, at most ``capacity`` of them."""

    def __init__(self, capacity: int = 20) -> None:
        """Remember up to ``capacity`` people (0 = nobody)."""
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 0:
            raise ValueError('people memory capacity must be an integer >= 0')
        self.capacity = capacity
        self._people: List[RetiredPerson] = []

    def add(self, person: RetiredPerson) -> None:
        """Remember ``person`` as the newest (replacing one of the same id); drop the oldest."""
        self._people = [p for p in self._people if p.person_id != person.person_id]
        self._people.append(person)
        if len(self._people) > self.capacity:
            del self._people[:len(self._people) - self.capacity]

    def take(self, person_id: str) -> Optional[RetiredPerson]:
        """Remove and return the person of ``person_id`` (None when not remembered)."""
        for k, person in enumerate(self._people):
            if person.person_id == person_id:
                return self._people.pop(k)
        return None

    def people(self) -> List[RetiredPerson]:
        """Return the remembered people, oldest first (a new list)."""
        return list(self._people)

    def __len__(self) -> int:
        """Return how many people are remembered."""
        return len(self._people)

    def to_list(self) -> list:
        """Return plain YAML-able data, oldest first."""
        return [person.to_dict() for person in self._people]

    def from_list(self, data: list) -> int:
        """Replace the memory by ``to_list`` data; skip bad entries; return how many loaded."""
        self._people = []
        if not isinstance(data, (list, tuple)):
            return 0
        loaded = 0
        for entry in data:
            try:
                person = RetiredPerson.from_dict(entry)
            except ValueError:
                continue
            self.add(person)
            loaded += 1
        return min(loaded, len(self._people))


# ----------------------------------------------------------------------------- matching

def build_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Return how different two builds are: the mean over parts of |a - b| / mean(a, b)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(np.mean(np.abs(a - b) / (0.5 * (a + b))))


SIGMA_SCALE = 0.15
"""Factor on the solver's one-sigma uncertainties (they overstate the same-person spread)."""
FLOOR = 0.025
"""Relative modelling floor added to each part's combined sigma."""
TRIM = 1
"""Largest per-part terms left out of a score."""
SIZE_WEIGHT = 0.0
"""Weight of the squared mean signed difference (overall size) in a score."""
GATE = 0.5
"""Largest score the best candidate may have."""
MARGIN = 0.5
"""Least score difference (second best minus best)."""
MIN_FRAMES = 60
CHECK_EVERY = 15
AGREE = 2
HORIZON = 300
MIN_PARTS = 4
"""Least number of parts (symmetric pairs as one) both must know for a score."""


def part_units(num_parts: int, symmetric_parts: Sequence[Tuple[int, int]] = ()) -> list:
    """Group the part indices compared as one: each symmetric pair, then every other part."""
    units = []
    paired = set()
    for a, b in symmetric_parts:
        a, b = int(a), int(b)
        if 0 <= a < num_parts and 0 <= b < num_parts and a != b and not {a, b} & paired:
            units.append((a, b))
            paired.update((a, b))
    units.extend((k,) for k in range(num_parts) if k not in paired)
    return units


def unit_values(lengths: np.ndarray, uncertainty: np.ndarray,
                units: list) -> Tuple[np.ndarray, np.ndarray]:
    """Per unit: log of the mean length and the relative sigma (NaN where unknown)."""
    lengths = np.asarray(lengths, dtype=float)
    uncertainty = np.asarray(uncertainty, dtype=float)
    logs = np.full(len(units), np.nan)
    sigmas = np.full(len(units), np.nan)
    for k, unit in enumerate(units):
        values = lengths[list(unit)]
        spread = uncertainty[list(unit)]
        good = (values > 0.0) & np.isfinite(values) & np.isfinite(spread) & (spread >= 0.0)
        if good.any():
            mean = float(values[good].mean())
            logs[k] = math.log(mean)
            sigmas[k] = float(spread[good].mean()) / mean  # pooled halves: correlated
    return logs, sigmas


def build_score(logs_a: np.ndarray, sigmas_a: np.ndarray, logs_b: np.ndarray,
                sigmas_b: np.ndarray, floor: float = FLOOR, trim: int = TRIM,
                size_weight: float = SIZE_WEIGHT, min_parts: int = MIN_PARTS,
                sigma_scale: float = SIGMA_SCALE) -> float:
    """
    Return how unlike two builds are (about 1 for one person; inf when too little is known).

    The mean of ``z**2`` over the units both know, the ``trim`` largest left out, plus
    ``size_weight`` times the squared mean ``z``, where ``z`` is the log-length difference over
    ``sqrt(sigma_scale**2 * (sigma_a**2 + sigma_b**2) + floor**2)`` (relative sigmas).
    """
    known = np.isfinite(logs_a) & np.isfinite(logs_b) & np.isfinite(sigmas_a) \
        & np.isfinite(sigmas_b)
    if np.count_nonzero(known) < max(min_parts, trim + 1):
        return math.inf
    spread = sigma_scale * sigma_scale * (sigmas_a[known] ** 2 + sigmas_b[known] ** 2)
    z = (logs_a[known] - logs_b[known]) / np.sqrt(spread + floor * floor)
    squares = np.sort(z * z)
    kept = squares[:squares.size - trim] if trim > 0 else squares
    return float(kept.mean() + size_weight * z.mean() ** 2)


class BuildMatcher:
    """One per new track: decides whether it is one of the remembered people."""

    def __init__(self, memory: PeopleMemory, floor: float = FLOOR, trim: int = TRIM,
                 size_weight: float = SIZE_WEIGHT, gate: float = GATE, margin: float = MARGIN,
                 min_frames: int = MIN_FRAMES, check_every: int = CHECK_EVERY,
                 agree: int = AGREE, horizon: int = HORIZON, min_parts: int = MIN_PARTS,
                 sigma_scale: float = SIGMA_SCALE,
                 symmetric_parts: Sequence[Tuple[int, int]] = ()) -> None:
        """
        Prepare the matcher; the defaults are the benchmark's (``benchmarks/people_recognition``).

        floor: relative modelling sigma added per part; trim: largest per-part terms dropped;
        size_weight: weight of the overall-size term; gate: largest score of a match; margin:
        least lead of the best over the second best; min_frames: frames the track must have
        solved before the first check; check_every: frames between checks; agree: passing
        checks in a row (same person) that decide; horizon: frames after which the answer is
        nobody; min_parts: least parts both must know; sigma_scale: factor on the solver's
        uncertainties; symmetric_parts: pairs counted as one (``skeleton.symmetric_parts``).
        """
        if agree < 1 or check_every < 1 or horizon < 0 or min_frames < 0:
            raise ValueError('build matcher: agree and check_every >= 1, frames >= 0')
        if floor < 0.0 or trim < 0 or gate <= 0.0 or margin < 0.0 or sigma_scale < 0.0:
            raise ValueError('build matcher: floor, trim, margin, sigma_scale >= 0, gate > 0')
        if floor == 0.0 and sigma_scale == 0.0:
            raise ValueError('build matcher: floor and sigma_scale cannot both be 0')
        self.memory = memory
        self.floor = float(floor)
        self.trim = int(trim)
        self.size_weight = float(size_weight)
        self.gate = float(gate)
        self.margin = float(margin)
        self.min_frames = int(min_frames)
        self.check_every = int(check_every)
        self.agree = int(agree)
        self.horizon = int(horizon)
        self.min_parts = int(min_parts)
        self.sigma_scale = float(sigma_scale)
        self.symmetric_parts = tuple(tuple(pair) for pair in symmetric_parts)
        self.decided = False
        self.verdict = 'pending'
        self.decided_at: Optional[int] = None
        """Frames the track had solved when it was decided."""
        self.last_scores: dict = {}
        """The latest check's score per remembered person id (diagnostics)."""
        self._streak_id: Optional[str] = None
        self._streak = 0
        self._next_check: Optional[int] = None
        self._units: Optional[list] = None

    def settings(self) -> dict:
        """Return the settings this matcher uses, as plain data (for logs and reports)."""
        names = ('floor', 'sigma_scale', 'trim', 'size_weight', 'gate', 'margin', 'min_frames',
                 'check_every', 'agree', 'horizon', 'min_parts')
        return {name: getattr(self, name) for name in names}

    def scores(self, lengths: np.ndarray, uncertainty: np.ndarray) -> dict:
        """Return the score against every remembered person: {person_id: score}."""
        lengths = np.asarray(lengths, dtype=float).reshape(-1)
        if self._units is None or sum(len(u) for u in self._units) != lengths.size:
            self._units = part_units(lengths.size, self.symmetric_parts)
        logs, sigmas = unit_values(lengths, uncertainty, self._units)
        out = {}
        for person in self.memory.people():
            if person.lengths.size != lengths.size:
                continue
            other_logs, other_sigmas = unit_values(person.lengths, person.uncertainty,
                                                   self._units)
            out[person.person_id] = build_score(logs, sigmas, other_logs, other_sigmas,
                                                self.floor, self.trim, self.size_weight,
                                                self.min_parts, self.sigma_scale)
        return out

    def check(self, lengths: np.ndarray, uncertainty: np.ndarray) -> Optional[str]:
        """Return the id one check passes for (gate and margin), else None."""
        scores = self.scores(lengths, uncertainty)
        self.last_scores = scores
        if not scores:
            return None
        ranked = sorted(scores.items(), key=lambda item: item[1])
        best_id, best = ranked[0]
        second = ranked[1][1] if len(ranked) > 1 else math.inf
        if best < self.gate and second - best >= self.margin:
            return best_id
        return None

    def observe(self, lengths: np.ndarray, uncertainty: np.ndarray,
                frames: int) -> Optional[RetiredPerson]:
        """
        Take one solved frame of the new track; return the matched person once decided.

        ``lengths`` and ``uncertainty`` are the solver's current (P,) values, ``frames`` how
        many frames the track has solved. Returns None while undecided and ever after the
        decision (the caller takes the returned person out of memory and warm-starts).
        """
        if self.decided:
            return None
        frames = int(frames)
        if frames >= self.min_frames and (self._next_check is None
                                          or frames >= self._next_check):
            self._next_check = frames + self.check_every
            passed = self.check(lengths, uncertainty)
            if passed is not None and passed == self._streak_id:
                self._streak += 1
            else:
                self._streak_id = passed
                self._streak = 0 if passed is None else 1
            if passed is not None and self._streak >= self.agree:
                person = next((p for p in self.memory.people() if p.person_id == passed), None)
                if person is not None:
                    self._decide(f'matched:{passed}', frames)
                    return person
        if frames >= self.horizon:
            self._decide('nobody', frames)
        return None

    def _decide(self, verdict: str, frames: int) -> None:
        self.decided = True
        self.verdict = verdict
        self.decided_at = frames


# ----------------------------------------------------------------------------- warm start

LOGLIK_FLOOR = 60.0
"""As the robust solver stored them until 2026-12-17 (state files of then): log-likelihoods
clipped this far below each peak. It now stores them whole."""
MIN_SLOPE = 1e-3
"""Least fall per grid step of a curve continued past its clipped plateau (``unclip``)."""
TEMPER = 0.0
"""Relative one-sigma width the retired evidence is tempered to where sharper (0 = never)."""


def merge_robust_states(retired_state: dict, current_state: dict,
                        symmetric_parts: Sequence[Tuple[int, int]] = (),
                        temper: float = TEMPER) -> dict:
    """
    Combine a retired person's robust solver state with the new track's (both ``to_state``).

    The length evidence adds up: the per-part log-likelihoods over the length grid (each
    relative to its peak, so the sum is the joint evidence up to a constant), the frame counts
    and the distance moments. With ``temper`` > 0 the retired evidence is tempered first:
    where it is sharper than ``temper`` (relative one sigma) it is scaled down to that width,
    a prior the new track's own evidence overrules once sharper. Off by default (it gave
    worse lengths than the plain sum on the benchmark's correct matches). Each stored curve
    is first continued past its clipped plateau (``unclip``) and the sum is not clipped: the
    solver's ``to_state`` clips at ``LOGLIK_FLOOR``, and restoring clipped curves mid-track
    lets lengths the track had ruled out come back (``docs/people.md``). The
    lengths and one-sigma uncertainties are read off the sum (symmetric pairs pooled as the
    solver pools them; the solver re-reads them at its next frame anyway), the lower bounds
    are the larger of the two (never above the lengths). The keypoint and reflection tracks,
    the noise level, the measurement-sigma means and the learned torso widths are the new
    track's: it is the one being tracked now. Raise ValueError when the two are not full
    robust states on the same grid (then warm-start from the retired state alone).
    """
    for name, state in (('retired', retired_state), ('current', current_state)):
        if not isinstance(state, dict) or state.get('format') != 'robust':
            raise ValueError(f'{name} state is not a robust solver state')
    if (retired_state.get('version') != current_state.get('version')
            or retired_state.get('grid') != current_state.get('grid')):
        raise ValueError('the two robust states differ in version or length grid')
    try:
        grid_min, grid_max, size = current_state['grid']
        grid = np.geomspace(float(grid_min), float(grid_max), int(size))
        a = np.array(retired_state['loglik'], dtype=float)
        b = np.array(current_state['loglik'], dtype=float)
        count = (np.array(retired_state['count'], dtype=float)
                 + np.array(current_state['count'], dtype=float))
        moments = (np.array(retired_state['moments'], dtype=float)
                   + np.array(current_state['moments'], dtype=float))
        bounds = np.maximum(np.array(retired_state['lower_bounds'], dtype=float),
                            np.array(current_state['lower_bounds'], dtype=float))
        exact = np.maximum(np.array(retired_state['exact_lengths'], dtype=float),
                           np.array(current_state['exact_lengths'], dtype=float))
        rate = np.minimum(np.array(retired_state['length_rate'], dtype=float),
                          np.array(current_state['length_rate'], dtype=float))
        sigma_mean = np.array(current_state['sigma_mean'], dtype=float)
        retired_lengths = np.array(retired_state['lengths'], dtype=float)
        retired_stat = np.array(retired_state['uncertainty_stat'], dtype=float)
        retired_count = np.array(retired_state['count'], dtype=float)
        retired_moments = np.array(retired_state['moments'], dtype=float)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f'malformed robust state: {err}') from None
    parts = count.size
    if (a.shape != (parts, grid.size) or b.shape != a.shape or moments.shape != (parts, 4)
            or bounds.shape != (parts,) or sigma_mean.shape != (parts,)):
        raise ValueError('the two robust states differ in their number of parts')
    with np.errstate(invalid='ignore', divide='ignore'):
        relative = retired_stat / retired_lengths
    factor = np.where(np.isfinite(relative) & (temper > 0.0),
                      np.minimum((relative / max(temper, 1e-12)) ** 2, 1.0), 1.0)
    count = factor * retired_count + (count - retired_count)
    moments = factor[:, None] * retired_moments + (moments - retired_moments)
    total = factor[:, None] * unclip(a) + unclip(b)
    total -= total.max(axis=1, keepdims=True)
    pooled, pooled_count = total.copy(), count.copy()
    for p, q in symmetric_parts:
        pooled[p] += total[q]
        pooled[q] += total[p]
        pooled_count[p] += count[q]
        pooled_count[q] += count[p]
    lengths, stat = _peaks(pooled, pooled_count, grid)
    uncertainty = np.where(np.isfinite(stat), np.sqrt(stat ** 2 + (0.01 * lengths) ** 2
                                                      + (0.5 * sigma_mean) ** 2), np.nan)
    bounds = np.minimum(bounds, np.where(lengths > 0.0, lengths, np.inf))
    merged = dict(current_state)
    merged.update({
        'lengths': _plain(lengths), 'lower_bounds': _plain(bounds),
        'uncertainty': _plain(uncertainty), 'uncertainty_stat': _plain(stat),
        'loglik': [_plain(row) for row in total],
        'count': _plain(count), 'moments': [_plain(row) for row in moments],
        'exact_lengths': _plain(exact), 'length_rate': _plain(rate)})
    if isinstance(current_state.get('widths'), dict):  # the new track's learned torso widths
        merged['widths'] = {**current_state['widths'], 'measured': _plain(lengths)}
    return merged


def unclip(loglik: np.ndarray, floor: float = LOGLIK_FLOOR) -> np.ndarray:
    """
    Continue each stored log-likelihood past its clipped plateau along the edge's tangent.

    ``to_state`` clips each part's curve ``floor`` below its peak: a length it had ruled out
    by thousands of nats is stored as ruled out by 60, and a few frames of other evidence
    (noise-free or sharp tracks add tens of nats a frame) can then lift it back to the peak:
    a state restored mid-track gave lengths 4-8 times worse than the uninterrupted track.
    Beyond the last unclipped point on either side the curve goes on falling with the slope
    it had there (per grid step, at least ``MIN_SLOPE``), which for a concave curve is still
    an upper bound of the true one. Rows with fewer than 2 unclipped points (or none
    clipped) are left as they are.
    """
    out = np.array(loglik, dtype=float)
    for row in out:
        # clipped points sit exactly on the plateau (states of older versions; the solver
        # now stores its curves whole, and then there is nothing to continue)
        free = np.flatnonzero(np.abs(row + floor) > 1e-9)
        if free.size < 2 or free.size == row.size:
            continue
        low, high = int(free[0]), int(free[-1])
        if low > 0:
            slope = max(row[low + 1] - row[low], MIN_SLOPE)
            row[:low] = row[low] - slope * (low - np.arange(low))
        if high < row.size - 1:
            slope = max(row[high - 1] - row[high], MIN_SLOPE)
            row[high + 1:] = row[high] - slope * (np.arange(high + 1, row.size) - high)
    return out


def _peaks(total: np.ndarray, count: np.ndarray,
           grid: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Lengths at each row's maximum (parabolic refinement in log length) and the sigma."""
    log_grid = np.log(grid)
    step = float(log_grid[1] - log_grid[0])
    lengths = np.zeros(total.shape[0])
    sigmas = np.full(total.shape[0], np.nan)
    for part, row in enumerate(total):
        if count[part] <= 0.0:
            continue
        k = min(max(int(np.argmax(row)), 1), row.size - 2)
        left, mid, right = row[k - 1], row[k], row[k + 1]
        curvature = left - 2.0 * mid + right
        shift, sigma_log = 0.0, math.inf
        if curvature < -1e-12:
            shift = min(max(0.5 * (left - right) / curvature, -0.5), 0.5)
            sigma_log = step / math.sqrt(-curvature)
        lengths[part] = math.exp(log_grid[k] + shift * step)
        sigmas[part] = lengths[part] * min(sigma_log, 10.0)
    return lengths, sigmas

"""Solvers behind one interface: ``seed`` (the 1980 paper) and ``robust`` (ours)."""

from jointed_motion_ros.errors import ParameterError
from jointed_motion_ros.skeleton import Skeleton
from jointed_motion_ros.solvers.base import FrameObservation, FrameSolution, Solver

METHODS = ('seed', 'robust')


def make_solver(method: str, skeleton: Skeleton, **options) -> Solver:
    """Build the solver named ``method`` for ``skeleton``; ``options`` go to the robust one."""
    if method == 'seed':
        from jointed_motion_ros.solvers.seed import SeedSolver
        return SeedSolver(skeleton)
    if method == 'robust':
        from jointed_motion_ros.solvers.robust import RobustSolver
        return RobustSolver(skeleton, **options)
    raise ParameterError(f'unknown method {method!r}: choose one of {", ".join(METHODS)}')


__all__ = ['FrameObservation', 'FrameSolution', 'METHODS', 'Solver', 'make_solver']

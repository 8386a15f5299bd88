"""A DDS domain of this process's own, for the tests and the benchmarks that talk over DDS."""

import fcntl
import os
import tempfile
from typing import Any, List

_DOMAIN_LOCKS: List[Any] = []


def reserve_domain_id() -> int:
    """
    Return a DDS domain no other test or benchmark process on this machine holds, and hold it.

    Starts from the pid (so parallel runs spread out) and takes the first domain in 1..100
    whose lock file (in the temp directory) it can lock; the lock lasts as long as this
    process. When all 100 are held it returns the pid's domain without a lock.
    """
    start = os.getpid() % 100
    for offset in range(100):
        domain = 1 + (start + offset) % 100
        path = os.path.join(tempfile.gettempdir(), f'jointed_motion_ros-domain-{domain}.lock')
        handle = open(path, 'a')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _DOMAIN_LOCKS.append(handle)
        return domain
    return 1 + start

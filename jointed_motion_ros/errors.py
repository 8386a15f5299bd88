"""The package's exceptions: one small hierarchy, each message naming the problem."""


class JointedMotionError(Exception):
    """Base of every error raised by jointed_motion_ros."""


class SkeletonError(JointedMotionError, ValueError):
    """A skeleton model that cannot be used (not a tree, unknown joint, ...)."""


class CameraError(JointedMotionError, ValueError):
    """Camera intrinsics that cannot turn pixels into rays."""


class StateFileError(JointedMotionError):
    """A state file that cannot be read, written or used."""


class ParameterError(JointedMotionError, ValueError):
    """A parameter value that is refused, with the reason."""


class BagError(JointedMotionError):
    """An input bag that cannot be replayed, or an output bag that cannot be written."""


class FrameError(JointedMotionError):
    """A frame that cannot be solved; ``reason`` is a short counter key."""

    def __init__(self, reason: str, message: str) -> None:
        """Keep the counter key beside the human-readable message."""
        super().__init__(message)
        self.reason = reason

"""jointed_motion_ros: 3D joints and part lengths of moving jointed objects from 2D keypoints."""

__version__ = '0.1.0'

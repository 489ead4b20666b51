"""TorchRL transforms: Kalman waypoint fusion (:mod:`grate.transforms.kalman`)."""

from grate.transforms import kalman
from grate.transforms.kalman import *  # noqa: F403  (the names of kalman.__all__)

__all__ = list(kalman.__all__)

"""TorchRL transforms: Kalman waypoint fusion (:mod:`grate.transforms.kalman`) and teacher
labels from the simulator (:mod:`grate.transforms.teacher`)."""

from grate.transforms import kalman
from grate.transforms.kalman import *  # noqa: F403  (the names of kalman.__all__)
from grate.transforms.teacher import TeacherLabels

__all__ = [*kalman.__all__, "TeacherLabels"]

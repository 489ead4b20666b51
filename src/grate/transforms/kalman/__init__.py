"""Kalman waypoint fusion: the filter (:mod:`~grate.transforms.kalman.filter`), the env
transform that runs it (:mod:`~grate.transforms.kalman.transform`) and the fusion with a
policy (:mod:`~grate.transforms.kalman.fusion`)."""

from grate.transforms.kalman.filter import ConstantVelocityKalmanFilter, KalmanConfig
from grate.transforms.kalman.fusion import KalmanFusion, fuse, gaussian_density, with_kalman_fusion
from grate.transforms.kalman.transform import KalmanWaypointTransform

__all__ = [
    "ConstantVelocityKalmanFilter",
    "KalmanConfig",
    "KalmanFusion",
    "KalmanWaypointTransform",
    "fuse",
    "gaussian_density",
    "with_kalman_fusion",
]

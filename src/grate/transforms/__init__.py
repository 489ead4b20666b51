"""TorchRL transforms: Kalman waypoint fusion."""

from grate.transforms.kalman import (
    ConstantVelocityKalmanFilter,
    KalmanConfig,
    KalmanFusion,
    KalmanWaypointTransform,
    fuse,
    gaussian_density,
    with_kalman_fusion,
)

__all__ = [
    "ConstantVelocityKalmanFilter",
    "KalmanConfig",
    "KalmanFusion",
    "KalmanWaypointTransform",
    "fuse",
    "gaussian_density",
    "with_kalman_fusion",
]

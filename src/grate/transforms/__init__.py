"""TorchRL transforms: Kalman waypoint fusion."""

from grate.transforms.kalman import KalmanFusion, KalmanWaypointFilter, with_kalman_fusion
from grate.transforms.kalman_filter import KalmanConfig, WaypointKalmanFilter, fuse, gaussian_density

__all__ = [
    "KalmanConfig",
    "KalmanFusion",
    "KalmanWaypointFilter",
    "WaypointKalmanFilter",
    "fuse",
    "gaussian_density",
    "with_kalman_fusion",
]

"""Evaluation metrics: Fréchet distance, non-collision ratio, diversity / accuracy.

(The ERD feature extractor and MotionFID live in their own modules.)
"""

from sgm.metrics.collision import (
    NonCollisionRatio,
    cylinder_point_counts,
    dense_reference_counts,
    scene_points_from_depth,
)
from sgm.metrics.diversity import ade_fde, apd, mean_speed_error, trajectory_std_over_time
from sgm.metrics.frechet import (
    FrechetStats,
    frechet_distance,
    frechet_from_features,
    gaussian_from_features,
    gaussian_from_sums,
    trace_sqrt_product,
)

__all__ = [
    "NonCollisionRatio",
    "cylinder_point_counts",
    "dense_reference_counts",
    "scene_points_from_depth",
    "ade_fde",
    "apd",
    "mean_speed_error",
    "trajectory_std_over_time",
    "FrechetStats",
    "frechet_distance",
    "frechet_from_features",
    "gaussian_from_features",
    "gaussian_from_sums",
    "trace_sqrt_product",
]

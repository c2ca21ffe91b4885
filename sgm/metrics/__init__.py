"""Evaluation metrics: Fréchet distance, non-collision ratio, diversity / accuracy, and what a
viewer sees (foot skating, below the floor, bone-length spread, jitter, exact collisions with
stored scene geometry), multimodal ground-truth diversity and scene-agnostic reference motions.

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
from sgm.metrics.erd import (
    CPU_WIDTHS,
    ERD,
    PAPER_WIDTHS,
    ERDBundle,
    MotionNorm,
    default_bundle_path,
    load_erd_bundle,
    load_window_motions,
    save_erd_bundle,
    train_erd,
    train_erd_bundle,
)
from sgm.metrics.motion_fid import (
    MotionFID,
    extract_clip_features,
    flatten_motion_fid,
    motion_fid,
    motion_fid_from_features,
    select_motions,
)
from sgm.metrics.scene_geometry import WindowGeometry, floor_plane_from_world2cam, heights_above_floor
from sgm.metrics.motion_quality import below_floor, foot_skating, motion_quality, quality_metrics
from sgm.metrics.exact_collision import exact_collisions, segment_box_distance
from sgm.metrics.multimodal import multimodal_gt_apd, pairwise_apd
from sgm.metrics.reference_rows import REFERENCE_ROWS, reference_motions

__all__ = [
    "CPU_WIDTHS", "ERD", "PAPER_WIDTHS", "ERDBundle", "MotionNorm", "default_bundle_path", "load_erd_bundle",
    "load_window_motions", "save_erd_bundle", "train_erd", "train_erd_bundle", "MotionFID",
    "extract_clip_features", "flatten_motion_fid", "motion_fid", "motion_fid_from_features", "select_motions",
    "WindowGeometry", "floor_plane_from_world2cam", "heights_above_floor", "below_floor", "foot_skating",
    "motion_quality", "quality_metrics", "exact_collisions", "segment_box_distance", "multimodal_gt_apd",
    "pairwise_apd", "REFERENCE_ROWS", "reference_motions",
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

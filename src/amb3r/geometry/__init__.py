"""amb3r.geometry: pure, batched tensor functions (no state).

Conventions: OpenCV camera axes; ``extrinsic`` = world-to-camera ``(..., 3, 4)``; ``pose`` =
camera-to-world ``(..., 4, 4)``; intrinsics in pixels; quaternions scalar-last ``(x, y, z, w)``.
See docs/geometry.md for the function list.

The names load lazily (PEP 562): importing the package, or its torch-free modules such as
:mod:`.umeyama` (the NumPy trajectory metrics use it), does not import torch; the first use of a
torch function imports its module.
"""

from __future__ import annotations

from amb3r.utils.lazy import lazy_exports

# public name -> module of this package that defines it
_EXPORTS: dict[str, str] = {
    "align_points_scale": "alignment",
    "align_scale_l1": "alignment",
    "apply_transform": "transforms",
    "average_quaternions": "rotations",
    "average_transforms": "rotations",
    "camera_centers": "transforms",
    "compose": "transforms",
    "compute_ranking": "pose_distance",
    "depth_to_camera_points": "camera",
    "extri_intri_to_pose_encoding": "pose_encoding",
    "extrinsic_distance": "pose_distance",
    "extrinsic_to_pose": "transforms",
    "inverse_rigid": "transforms",
    "inverse_sim3": "transforms",
    "make_transform": "transforms",
    "mask_aware_nearest_resize": "resize",
    "matrix_to_quaternion": "rotations",
    "pair_indices": "pose_errors",
    "pixel_grid": "camera",
    "pose_distance_matrix": "pose_distance",
    "pose_encoding_to_extri_intri": "pose_encoding",
    "pose_to_extrinsic": "transforms",
    "project_points": "camera",
    "quaternion_multiply": "rotations",
    "quaternion_to_matrix": "rotations",
    "relative_pose_errors": "pose_errors",
    "robust_scale_alignment": "alignment",
    "rotation_angle": "rotations",
    "rotation_angle_matrix": "pose_distance",
    "rotation_magnitude": "rotations",
    "rotation_error_deg": "pose_errors",
    "scale_invariant_alignment": "alignment",
    "slerp": "rotations",
    "standardize_quaternion": "rotations",
    "to_3x4": "transforms",
    "to_homogeneous": "transforms",
    "translation_angle_deg": "pose_errors",
    "umeyama_alignment": "alignment",
    "umeyama_solve": "umeyama",
    "unproject_depth_map_to_point_map": "camera",
}

__all__ = list(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)

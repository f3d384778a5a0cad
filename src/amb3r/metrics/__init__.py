"""Evaluation metrics (pure functions over arrays/tensors), as the reference benchmark computes them.

- :mod:`.depth` — depth AbsRel / δ inlier ratios with `median`, `lstsq` and `metric` alignment,
  the monocular, RMVDB and video-depth protocols.
- :mod:`.recon` — 3-D reconstruction accuracy / completeness / Rel (scipy KD-tree).
- :mod:`.pose` — pairwise relative pose errors, RRA/RTA@τ, AUC@30 (mAA_30), SfM RRA@5/RTA@5.
- :mod:`.trajectory` — evo-style timestamp association, Umeyama alignment, ATE and RPE.

The names load lazily (PEP 562), as in :mod:`amb3r.geometry`: the trajectory metrics of a recipe or the
ATE tool do not import SciPy's spatial package (the KD-tree of :mod:`.recon`) nor torch.
"""

from __future__ import annotations

from amb3r.utils.lazy import lazy_exports

# public name -> module of this package that defines it
_EXPORTS: dict[str, str] = {
    "align_depth": "depth",
    "align_lstsq": "depth",
    "align_median": "depth",
    "depth_errors": "depth",
    "monodepth_metrics": "depth",
    "mvdepth_metrics": "depth",
    "videodepth_metrics": "depth",
    "camera_pose_metrics": "pose",
    "pose_auc": "pose",
    "relative_pose_errors": "pose",
    "sfm_pose_metrics": "pose",
    "median_norm_scale": "recon",
    "pointmap_recon_metrics": "recon",
    "recon_metrics": "recon",
    "to_first_camera": "recon",
    "align_trajectory": "trajectory",
    "associate": "trajectory",
    "ate": "trajectory",
    "ate_all_and_keyframes": "trajectory",
    "error_statistics": "trajectory",
    "rpe": "trajectory",
    "umeyama": "trajectory",
}

__all__ = list(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)

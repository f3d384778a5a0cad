"""AMB3R-SfM: feed-forward structure from motion over any base model (docs/sfm.md).

``config`` (settings), ``clustering`` (descriptor whitening, blocked feature similarities, FPS clustering,
keyframe sub-clusters), ``descriptors`` (encoder / oracle descriptors), ``memory`` (per-frame state from
the VO's pieces), ``mapping`` (coarse registration, global mapping), ``components`` (the main map, then
left-over images as further components), ``adapter`` (two-stage models such as AMB3R, with the in-model
early exit), ``outputs`` (COLMAP, PLY, JSON), ``recipe`` (the CLI's one function).
"""

from amb3r.pipelines.sfm.config import SfMConfig

__all__ = ["SfMConfig", "run_sfm"]


def run_sfm(cfg):  # noqa: ANN001, ANN201 - lazy import keeps `import amb3r.pipelines.sfm` light
    """See :func:`amb3r.pipelines.sfm.recipe.run_sfm`."""
    from amb3r.pipelines.sfm.recipe import run_sfm as _run

    return _run(cfg)

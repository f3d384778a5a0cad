"""Disjoint components: the images the main map could not register get a map of their own.

The reference builds one map; images that share nothing with it end up deferred, then unregistered
(``allow_unmapped_frames: true``) or fused unaligned (``false``). Here the images left over after the
main map (status not ``registered``) are clustered and mapped again, as a collection of their own; if
that map registers at least ``min_component_images`` of them with mean weight
``>= low_conf_frame_threshold``, it is a separate component (written as ``sparse/1``, ``sparse/2``, ...),
and what it leaves over is tried next, up to ``max_components`` maps in all. Images of a component are
taken out of the main map (they are not in ``sparse/0``), so a second scene is never fused into the first.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from amb3r.errors import Amb3rError
from amb3r.pipelines.sfm.clustering import cluster_images, feature_similarity_matrix, whiten_descriptors
from amb3r.pipelines.sfm.config import SfMConfig
from amb3r.pipelines.sfm.mapping import REGISTERED, UNREGISTERED, SfMResult, StructureFromMotion

__all__ = ["Component", "Reconstruction", "cluster_collection", "reconstruct_collection"]

log = logging.getLogger(__name__)


@dataclass
class Component:
    """One map: ``frames`` the input images it was built from (frame ``j`` of ``result`` is input image
    ``frames[j]``); ``id`` 0 is the main map. In components after the first, ``result.status`` is
    ``registered`` for the component's images and ``unregistered`` for the rest."""

    id: int
    frames: list[int]
    result: SfMResult

    def registered(self) -> list[int]:
        """Input indices of the images registered in this map."""
        return [self.frames[j] for j, s in enumerate(self.result.status) if s == REGISTERED]


@dataclass
class Reconstruction:
    """Every component of a collection (main map first) and the main map's image clusters."""

    components: list[Component]
    clusters: list[list[int]]
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def main(self) -> SfMResult:
        return self.components[0].result

    def component_of(self, n: int) -> list[int | None]:
        """Per input image (``n`` of them) the component it is registered in, else ``None``."""
        out: list[int | None] = [None] * n
        for comp in self.components:
            for f in comp.registered():
                out[f] = comp.id
        return out

    @property
    def num_calls(self) -> int:
        return sum(c.result.num_calls for c in self.components)

    def close(self) -> None:
        """Release the maps' spill files."""
        for c in self.components:
            c.result.memory.close()


def cluster_collection(features: torch.Tensor, cfg: SfMConfig, seed: int = 0) -> tuple[torch.Tensor, list]:
    """Whitened unit descriptors ``(T, C)`` and the image clusters of raw ``features (T, C)``."""
    x = whiten_descriptors(features, cfg.whitening, cfg.whitening_eps)
    clusters = cluster_images(x, cfg.min_cluster_size, cfg.max_cluster_size, cfg.cluster_runs,
                              cfg.cluster_patience, seed, cfg.cluster_refine_passes,
                              cfg.cluster_connectivity_weight, cfg.feature_block,
                              sim=feature_similarity_matrix(x, cfg.feature_block),
                              strict_max=cfg.strict_max_cluster_size)
    return x, clusters


def reconstruct_collection(model: Callable[..., dict], cfg: SfMConfig, images: np.ndarray,
                           features: torch.Tensor, frame_ids: np.ndarray | None = None,
                           device: torch.device | str = "cpu", autocast: bool = True,
                           progress: Callable[[int, str], None] | None = None, seed: int = 0,
                           spill: bool = False) -> Reconstruction:
    """Cluster, map, and map the left-over images as further components (see the module docstring).

    Args:
        model: the base model; cfg: settings; images ``(T, H, W, 3)`` uint8 at the model resolution.
        features: ``(T, C)`` raw descriptors (whitened here, per component).
        frame_ids: ``(T,)`` what the model is told for each image (default ``0 .. T-1``).
    """
    t = len(images)
    frame_ids = np.arange(t) if frame_ids is None else np.asarray(frame_ids)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    x, clusters = cluster_collection(features, cfg, seed)
    seconds["clustering"] = time.perf_counter() - t0
    sfm = StructureFromMotion(model, cfg, images, x, frame_ids, device, autocast, progress, seed, spill)
    main = sfm.run(clusters)
    seconds.update(main.stage_seconds)
    comps = [Component(0, list(range(t)), main)]
    t0 = time.perf_counter()
    left = [f for f, s in enumerate(main.status) if s != REGISTERED]
    while len(comps) < cfg.max_components and len(left) >= max(cfg.min_component_images, 2):
        sub = _map_subset(model, cfg, images, features, frame_ids, left, device, autocast, seed, spill)
        if sub is None:
            break
        comp = Component(len(comps), list(left), sub)
        members = comp.registered()
        log.info("amb3r-sfm: component %d with %d of the %d left-over images", comp.id, len(members),
                 len(left))
        for f in members:  # out of the main map: never in sparse/0 and its point cloud
            main.status[f] = UNREGISTERED
        comps.append(comp)
        done = set(members)
        left = [f for f in left if f not in done]
    seconds["components"] = time.perf_counter() - t0
    return Reconstruction(comps, clusters, seconds)


def _map_subset(model: Callable[..., dict], cfg: SfMConfig, images: np.ndarray, features: torch.Tensor,
                frame_ids: np.ndarray, frames: list[int], device: torch.device | str, autocast: bool,
                seed: int, spill: bool) -> SfMResult | None:
    """A map of ``frames`` alone, or ``None`` if it holds fewer than ``min_component_images`` confident
    images; only those stay ``registered`` in it."""
    try:
        x, clusters = cluster_collection(features[frames], cfg, seed)
        sfm = StructureFromMotion(model, cfg, images[frames], x, frame_ids[frames], device, autocast, None,
                                  seed, spill)
        res = sfm.run(clusters)
    except Amb3rError as exc:  # a failed extra map leaves the images where they were
        log.warning("amb3r-sfm: mapping %d left-over images failed (%s)", len(frames), exc)
        return None
    good = [j for j, s in enumerate(res.status)
            if s == REGISTERED and res.memory.mean_weight(j) >= cfg.low_conf_frame_threshold]
    if len(good) < max(cfg.min_component_images, 2):
        res.memory.close()
        return None
    keep = set(good)
    res.status = [REGISTERED if j in keep else UNREGISTERED for j in range(len(frames))]
    return res

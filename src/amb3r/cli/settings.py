"""The numeric and enumerated settings of every entry point, checked at start, one table per config.

A run with an impossible setting (``views=[0,0]``, a zero stride, a negative learning rate, an inverted
range, an unknown image format) must stop before any work with one line that names the key and what it
accepts, instead of crashing deep inside cv2/torch or hanging. Each schema below is the one place that
says what a config's keys accept; keys a config does not have (another model, another task) are skipped.
The algorithm constants of VO and SfM are checked by their own config classes
(:class:`amb3r.pipelines.vo.config.VOConfig`, :class:`amb3r.pipelines.sfm.config.SfMConfig`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from amb3r.errors import InputError

__all__ = ["Rule", "SCHEMAS", "validate"]

_MISSING = object()


@dataclass(frozen=True)
class Rule:
    """What one key accepts: ``check(value)`` is True when it is allowed; ``allowed`` says so in words."""

    check: Callable[[Any], bool]
    allowed: str
    nullable: bool = False


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def pos_int(nullable: bool = False) -> Rule:
    return Rule(lambda v: _int(v) and v >= 1, "an integer >= 1", nullable)


def nonneg_int(nullable: bool = False) -> Rule:
    return Rule(lambda v: _int(v) and v >= 0, "an integer >= 0", nullable)


def pos(nullable: bool = False) -> Rule:
    return Rule(lambda v: _num(v) and v > 0, "a finite number > 0", nullable)


def nonneg(nullable: bool = False) -> Rule:
    return Rule(lambda v: _num(v) and v >= 0, "a finite number >= 0", nullable)


def between(lo: float, hi: float, nullable: bool = False) -> Rule:
    return Rule(lambda v: _num(v) and lo <= v <= hi, f"a number in [{lo:g}, {hi:g}]", nullable)


def choice(*options: Any, nullable: bool = False) -> Rule:
    return Rule(lambda v: v in options, "one of " + "|".join(str(o) for o in options), nullable)


def steps_or_unbounded() -> Rule:  # Lightning's max_epochs / max_steps: -1 (or null) is "no bound"
    return Rule(lambda v: _int(v) and (v >= 1 or v == -1), "an integer >= 1, or -1 for no bound", True)


def size2(nullable: bool = False) -> Rule:
    return Rule(lambda v: _seq(v, 2) and all(_int(x) and x >= 1 for x in v),
                "[W, H] with integer sides >= 1", nullable)


def sizes() -> Rule:
    return Rule(lambda v: _seq(v) and len(v) >= 1 and all(size2().check(s) for s in v),
                "a non-empty list of [W, H] with integer sides >= 1")


def int_range(lo: int = 1) -> Rule:
    return Rule(lambda v: _seq(v, 2) and all(_int(x) for x in v) and lo <= v[0] <= v[1],
                f"[min, max] integers with {lo} <= min <= max")


def subset(*options: str) -> Rule:
    """A non-empty list of distinct values from ``options`` (the order is kept: it is the cycle order)."""
    return Rule(lambda v: _seq(v) and len(v) >= 1 and len(set(v)) == len(v) and all(x in options for x in v),
                "a non-empty list of distinct values from " + "|".join(options))


def port() -> Rule:
    return Rule(lambda v: _int(v) and 0 <= v <= 65535, "a port in [0, 65535]")


def _seq(v: Any, n: int | None = None) -> bool:
    ok = isinstance(v, (list, tuple)) or (hasattr(v, "__len__") and hasattr(v, "__getitem__")
                                          and not isinstance(v, (str, bytes, Mapping)))
    return ok and (n is None or len(v) == n)


# = amb3r.data.shards.SCENE_TYPES (tests/cli check it); not imported from there, which would load cv2 at
# every entry point's start
_SCENE_TYPES = ("indoor", "object", "driving", "outdoor")

# the shard writers' fit= (data_prep.common.fit_resolutions)
_FIT = Rule(lambda v: v in ("paper", "none") or sizes().check(v),
            "paper, none or a non-empty list of [W, H] training buckets", nullable=True)

_CONF = {"ply.conf_threshold": between(0, 1), "ply.max_points": pos_int()}

SCHEMAS: dict[str, dict[str, Rule]] = {
    "recipe/vo": {
        "stride": pos_int(), "start": nonneg_int(), "end": nonneg_int(nullable=True),
        "resolution": size2(nullable=True), "threads": pos_int(nullable=True),
        "ply.voxel_size": nonneg(), **_CONF,
        "viewer.port": port(), "viewer.max_points_per_keyframe": pos_int(),
        "align_resolution": pos_int(), "lambda_t": nonneg(), "min_weight": pos(),
    },
    "recipe/sfm": {
        "resolution": size2(nullable=True), "threads": pos_int(nullable=True), **_CONF,
        "colmap.max_points": pos_int(), "colmap.conf_threshold": between(0, 1),
        "align_resolution": pos_int(), "lambda_t": nonneg(), "min_weight": pos(),
        "keyframe_threshold": nonneg(), "affinity_alpha": between(0, 1), "affinity_top_k": pos_int(),
    },
    "recipe/reconstruct": {
        "stride": pos_int(), "resolution": size2(nullable=True),
        "preprocess": choice("crop", "resize", "vggt"),
        "device": Rule(lambda v: isinstance(v, str), "auto|cpu|cuda[:i]"),
        "use_backend": choice(True, False, "auto"), "points_from": choice("depth", "pointmap"),
        "conf_threshold": nonneg(), "conf_threshold_mode": choice("abs", "percentile"),
        "mask.edge_normal_deg": pos(), "mask.edge_rel_depth": pos(),
        "max_frames": pos_int(), "fallback": choice("auto", "vo", "none"),
        "frames_chunk_size": pos_int(nullable=True), "memory_limit_gb": pos(nullable=True),
        "max_points": pos_int(), "colmap_max_points": pos_int(), "depth_png_factor": pos(),
        "frustum_scale": pos(), "viewer_port": port(), "viewer_backend": choice("auto", "viser", "webgl"),
    },
    "eval": {
        "mode": choice("ate", "benchmark"),
        "format": choice("tum", "kitti", "euroc"), "align": choice("sim3", "se3", "none"),
        "max_diff": pos(), "offset": Rule(_num, "a finite number"), "rpe_delta": pos_int(),
        "resolution": size2(nullable=True), "max_samples": pos_int(nullable=True),
        "precision": choice("bf16", "fp32", "auto"),
    },
    "train": {
        "threads": pos_int(nullable=True),
        "data.samples_per_epoch": pos_int(), "data.val_samples": nonneg_int(), "data.batch_size": pos_int(),
        "data.num_workers": nonneg_int(), "data.views": int_range(1), "data.resolutions": sizes(),
        "data.val_views": pos_int(), "data.val_resolution": size2(), "data.shuffle_buffer": pos_int(),
        "data.sample.k_nearest": pos_int(), "data.sample.min_pose_distance": nonneg(),
        "data.sample.jitter_p": between(0, 1), "data.sample.grayscale_p": between(0, 1),
        "data.sample.depth_percentile": between(0, 100, nullable=True),
        "task.optimizer.lr": pos(), "task.optimizer.min_lr": nonneg(),
        "task.optimizer.weight_decay": nonneg(),
        "task.optimizer.warmup_epochs": nonneg(), "task.optimizer.warmup_steps": nonneg_int(),
        "task.trainable": choice("all", "heads"),  # task=frontend
        "trainer.max_epochs": steps_or_unbounded(), "trainer.max_steps": steps_or_unbounded(),
        "trainer.min_epochs": nonneg_int(nullable=True), "trainer.accumulate_grad_batches": pos_int(),
        "trainer.gradient_clip_val": nonneg(nullable=True), "trainer.devices": Rule(
            lambda v: (_int(v) and (v >= 1 or v == -1)) or isinstance(v, (str, list)) or _seq(v),
            "an integer >= 1, -1, 'auto' or a list of device ids"),
        "trainer.num_nodes": pos_int(), "trainer.log_every_n_steps": pos_int(),
        "trainer.check_val_every_n_epoch": pos_int(nullable=True),
        "trainer.num_sanity_val_steps": Rule(lambda v: _int(v) and v >= -1, "an integer >= -1", True),
        "trainer.limit_train_batches": pos(nullable=True), "trainer.limit_val_batches": nonneg(nullable=True),
        "trainer.val_check_interval": pos(nullable=True),
    },
    # python -m data_prep.synthetic (key=value, data_prep/synthetic/__main__.py)
    "data_prep.synthetic": {
        "mode": choice("sequence", "shards"), "trajectory": choice("walk", "orbit", "drive", "unordered"),
        "frames": pos_int(), "seed": nonneg_int(),
        "width": Rule(lambda v: _int(v) and v >= 8, "an integer >= 8"),
        "height": Rule(lambda v: _int(v) and v >= 8, "an integer >= 8"),
        "scene": choice(*_SCENE_TYPES, nullable=True), "stride": pos_int(),
        "fx": pos(nullable=True), "workers": nonneg_int(), "scenes": pos_int(), "chunk": pos_int(),
        "scenes_per_shard": pos_int(), "image_format": choice("jpg", "png"),
        "scene_types": subset(*_SCENE_TYPES), "fit": _FIT, "depth_format": choice("png16", "npy16"),
    },
    # the converters' shared options (data_prep/common.py)
    "data_prep.convert": {
        "chunk": pos_int(), "workers": nonneg_int(), "image_format": choice("jpg", "png"),
        "fit": _FIT, "depth_format": choice("png16", "npy16", nullable=True),
    },
}

# pairs that must be ordered: (low key, high key, what)
_ORDERED: dict[str, list[tuple[str, str]]] = {
    "recipe/vo": [("start", "end")],
    "train": [("task.optimizer.min_lr", "task.optimizer.lr"), ("trainer.min_epochs", "trainer.max_epochs")],
}


def _get(cfg: Any, dotted: str) -> Any:
    cur = cfg
    for part in dotted.split("."):
        try:
            if part not in cur:
                return _MISSING
            cur = cur[part]
        except TypeError:
            return _MISSING
    return cur


def validate(schema: str, cfg: Any) -> None:
    """Check ``cfg`` against ``SCHEMAS[schema]``; raises :class:`InputError` naming the first bad key,
    its value and what it accepts."""
    rules = SCHEMAS.get(schema, {})
    for key, rule in rules.items():
        value = _get(cfg, key)
        if value is _MISSING or (value is None and rule.nullable):
            continue
        if value is None or not rule.check(value):
            shown = list(value) if _seq(value) else value
            null = " (or null)" if rule.nullable else ""
            raise InputError(f"{key}={shown!r} is not allowed: {key} must be {rule.allowed}{null}")
    for lo_key, hi_key in _ORDERED.get(schema, []):
        lo, hi = _get(cfg, lo_key), _get(cfg, hi_key)
        if _num(lo) and _num(hi) and not (hi == -1 and hi_key.endswith("max_epochs")) and lo > hi:
            raise InputError(f"{lo_key}={lo} is above {hi_key}={hi}: the range is inverted")
    if schema.startswith("recipe/"):
        _check_weights(cfg)
    if schema == "recipe/vo":
        end, start = _get(cfg, "end"), _get(cfg, "start")
        if _int(end) and _int(start) and end <= start:
            raise InputError(f"end={end} must be above start={start} (frames [start, end) are used)")


def _check_weights(cfg: Any) -> None:
    """A full-size model (VGGT-1B front-end) with no checkpoint anywhere would run on random weights and
    return noise with exit 0: refuse it, saying how to get weights. (The tiny models stay runnable
    untrained, for tests.)"""
    if _get(cfg, "model.frontend.aggregator.embed_dim") != 1024:
        return
    given = [_get(cfg, k) for k in ("model.checkpoint", "model.frontend.checkpoint")]
    if any(v not in (None, "", _MISSING) for v in given):
        return
    raise InputError(
        "the model has no weights: pass model.checkpoint=PATH to an AMB3R checkpoint (amb3r.pt: the "
        "released one, or <run>/export/amb3r.pt of amb3r-train / make demo), or model=vggt "
        "model.frontend.checkpoint=hf://facebook/VGGT-1B (or a local model.safetensors of facebook/VGGT-1B) "
        "for the front-end alone; model=oracle runs without weights on a TUM RGB-D folder"
    )

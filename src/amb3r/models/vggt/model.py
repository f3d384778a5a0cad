"""The VGGT front-end: aggregator + camera head + DPT point and depth heads.

Loads the public VGGT-1B state dict unchanged (the tracking head's keys are skipped by name).

Interface used by AMB3R's back-end (all images ``(B, S, 3, H, W)`` in [0, 1]):

* :meth:`VGGT.encode` -> patch tokens (and DINOv2 class / register tokens);
* :meth:`VGGT.decode` -> aggregated token list, with optional additive injections;
* :meth:`VGGT.heads` -> the prediction dict;
* :meth:`VGGT.forward` = all three.

Prediction dict (first-frame camera coordinates, the model's normalised scale): ``pose_enc (B, S, 9)``,
``pose_enc_list`` (one per camera-head iteration), ``depth (B, S, H, W, 1)``, ``depth_conf (B, S, H, W)``,
``world_points (B, S, H, W, 3)``, ``world_points_conf (B, S, H, W)``, ``extrinsic (B, S, 3, 4)``
world-to-camera, ``intrinsic (B, S, 3, 3)`` pixels, ``pose (B, S, 4, 4)`` camera-to-world,
``world_points_from_depth (B, S, H, W, 3)`` (depth unprojected with the predicted cameras; also under the
reference's name ``pts3d_by_unprojection``) and, when the
depth head returns it, ``depth_feat (B, S, features / 2, 8h, 8w)``.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from amb3r.errors import InputError
from amb3r.geometry.camera import unproject_depth_map_to_point_map
from amb3r.geometry.pose_encoding import pose_encoding_to_extri_intri
from amb3r.geometry.transforms import extrinsic_to_pose
from amb3r.models.vggt.aggregator import Aggregator, BlockInjections, Injection
from amb3r.models.vggt.camera_head import CameraHead
from amb3r.models.vggt.dpt_head import DPTHead
from amb3r.utils.runtime import HALF_DTYPES

__all__ = [
    "VGGT",
    "load_vggt",
    "VGGT_1B_AGGREGATOR",
    "VGGT_1B_CAMERA_HEAD",
    "VGGT_1B_POINT_HEAD",
    "VGGT_1B_DEPTH_HEAD",
    "VGGT_SKIPPED_PREFIXES",
]

# VGGT-1B, as `VGGT(img_size=518, patch_size=14, embed_dim=1024)` builds it
VGGT_1B_AGGREGATOR: dict[str, Any] = {
    "img_size": 518,
    "patch_size": 14,
    "embed_dim": 1024,
    "depth": 24,
    "num_heads": 16,
    "mlp_ratio": 4.0,
    "num_register_tokens": 4,
    "qkv_bias": True,
    "proj_bias": True,
    "ffn_bias": True,
    "patch_embed": "dinov2_vitl14_reg",
    "aa_order": ["frame", "global"],
    "aa_block_size": 1,
    "qk_norm": True,
    "rope_freq": 100,
    "init_values": 0.01,
}
VGGT_1B_CAMERA_HEAD: dict[str, Any] = {
    "dim_in": 2048,
    "trunk_depth": 4,
    "pose_encoding_type": "absT_quaR_FoV",
    "num_heads": 16,
    "mlp_ratio": 4,
    "init_values": 0.01,
    "trans_act": "linear",
    "quat_act": "linear",
    "fl_act": "relu",
}
VGGT_1B_POINT_HEAD: dict[str, Any] = {
    "dim_in": 2048,
    "patch_size": 14,
    "output_dim": 4,
    "activation": "inv_log",
    "conf_activation": "expp1",
    "features": 256,
    "out_channels": [256, 512, 1024, 1024],
    "intermediate_layer_idx": [4, 11, 17, 23],
    "pos_embed": True,
    "feature_only": False,
    "down_ratio": 1,
    "return_feat": False,
}
VGGT_1B_DEPTH_HEAD: dict[str, Any] = {
    **VGGT_1B_POINT_HEAD,
    "output_dim": 2,
    "activation": "exp",
    "return_feat": True,
}
# checkpoint keys of parts this front-end does not build
VGGT_SKIPPED_PREFIXES = ("track_head.",)
AMB3R_FRONTEND_PREFIX = "front_end.model."

logger = logging.getLogger(__name__)

def _head_args(
    defaults: Mapping[str, Any], given: Mapping[str, Any] | None, dim_in: int, patch_size: int
) -> dict[str, Any]:
    """Defaults overridden by ``given``; ``dim_in`` / ``patch_size`` follow the aggregator unless given."""
    follow = {"dim_in": dim_in, **({"patch_size": patch_size} if "patch_size" in defaults else {})}
    return {**defaults, **follow, **dict(given or {})}


class VGGT(nn.Module):
    """VGGT front-end built from dicts of the reference constructors' arguments (defaults: VGGT-1B).

    Args:
        aggregator: :class:`Aggregator` arguments; ``patch_embed`` is ``"conv"``, ``"dinov2_vitl14_reg"``
            (or another DINOv2 name) or a dict of :class:`DinoVisionTransformer` arguments.
        camera_head, point_head, depth_head: :class:`CameraHead` / :class:`DPTHead` arguments. Missing
            keys take the VGGT-1B values; heads' ``dim_in`` defaults to ``2 * embed_dim``.
        checkpoint: optional path or ``hf://`` address loaded strictly after construction (tracking-head
            keys skipped; an AMB3R checkpoint's ``front_end.model.`` part is used).
        autocast_dtype: the aggregator runs under CUDA autocast in this dtype (``None``: off); the heads
            always run in float32. Ignored on the CPU unless ``autocast_cpu``.
        autocast_cpu: run the aggregator under CPU autocast in ``autocast_dtype`` too (off: the CPU runs
            float32, bit-identical to the official model). Faster only on CPUs with native bfloat16
            (AVX-512 BF16 / AMX); slower elsewhere (README, Performance).
        activation_checkpointing: recompute every transformer block in the backward pass (whenever
            gradients are enabled, also in eval mode).
        frames_chunk_size: the DPT heads process this many frames at a time (``None``: all).
        num_camera_iterations: camera-head refinement steps.
        track_head: accepted for the reference's config layout; the tracking head is never built (a dict
            is ignored with a warning, and its checkpoint keys are skipped).
        return_depth_feat: the reference's switch of the depth feature; overrides
            ``depth_head["return_feat"]``.
    """

    def __init__(
        self,
        aggregator: Mapping[str, Any] | None = None,
        camera_head: Mapping[str, Any] | None = None,
        point_head: Mapping[str, Any] | None = None,
        depth_head: Mapping[str, Any] | None = None,
        *,
        checkpoint: str | Path | None = None,
        track_head: Mapping[str, Any] | None = None,
        return_depth_feat: bool | None = None,
        autocast_dtype: str | None = "bfloat16",
        autocast_cpu: bool = False,
        activation_checkpointing: bool = False,
        frames_chunk_size: int | None = 8,
        num_camera_iterations: int = 4,
    ):
        super().__init__()
        agg_args = {**VGGT_1B_AGGREGATOR, **dict(aggregator or {})}
        if isinstance(agg_args.get("patch_embed"), Mapping):
            agg_args["patch_embed"] = dict(agg_args["patch_embed"])
        if autocast_dtype is not None and autocast_dtype not in HALF_DTYPES:
            raise ValueError(
                f"VGGT: autocast_dtype {autocast_dtype!r} is not one of {sorted(HALF_DTYPES)} or None"
            )
        self.aggregator = Aggregator(**agg_args)
        dim_in, patch = 2 * agg_args["embed_dim"], agg_args["patch_size"]
        self.camera_head = CameraHead(**_head_args(VGGT_1B_CAMERA_HEAD, camera_head, dim_in, patch))
        self.point_head = DPTHead(**_head_args(VGGT_1B_POINT_HEAD, point_head, dim_in, patch))
        depth_args = _head_args(VGGT_1B_DEPTH_HEAD, depth_head, dim_in, patch)
        if return_depth_feat is not None:
            depth_args["return_feat"] = bool(return_depth_feat)
        self.depth_head = DPTHead(**depth_args)
        if track_head is not None:
            logger.warning(
                "VGGT: the tracking head is not built (track_head=%r ignored); its checkpoint keys "
                "are skipped when loading",
                track_head,
            )
        self.autocast_dtype = HALF_DTYPES[autocast_dtype] if autocast_dtype else None
        self.autocast_cpu = bool(autocast_cpu)
        self.frames_chunk_size = frames_chunk_size
        self.num_camera_iterations = num_camera_iterations
        self.set_activation_checkpointing(activation_checkpointing)
        if checkpoint is not None:
            load_vggt_weights(self, checkpoint)

    # -------------------------------------------------------------------------------------- settings
    @property
    def patch_size(self) -> int:
        return self.aggregator.patch_size

    def set_activation_checkpointing(self, enabled: bool) -> None:
        """Recompute transformer blocks in backward whenever gradients are enabled.

        Independent of ``train()`` / ``eval()``: AMB3R's back-end training keeps the frozen front-end in
        eval mode while its second, gradient-carrying decode is what needs the memory saving."""
        self.activation_checkpointing = bool(enabled)
        self.aggregator.activation_checkpointing = bool(enabled)
        self.camera_head.activation_checkpointing = bool(enabled)
        if hasattr(self.aggregator.patch_embed, "activation_checkpointing"):
            self.aggregator.patch_embed.activation_checkpointing = bool(enabled)

    def kept_layers(self) -> list[int]:
        """Aggregated layers the heads read (the others need not be kept)."""
        last = self.aggregator.depth - 1
        idx = (
            set(self.point_head.intermediate_layer_idx) | set(self.depth_head.intermediate_layer_idx) | {last}
        )
        return sorted(i % self.aggregator.depth for i in idx)

    @contextlib.contextmanager
    def _aggregator_precision(self, device: torch.device) -> Iterator[None]:
        if self.autocast_dtype is not None and (
            device.type == "cuda" or (device.type == "cpu" and self.autocast_cpu)
        ):
            with torch.autocast(device.type, dtype=self.autocast_dtype):
                yield
        else:
            yield

    # -------------------------------------------------------------------------------------- checks
    def check_images(self, images: torch.Tensor) -> torch.Tensor:
        """Validate the input contract and return ``(B, S, 3, H, W)`` (a 4-d input gets B = 1).

        Raises:
            InputError (a ``ValueError``): wrong rank / channels / dtype, H or W not a multiple of the
                patch size, or values outside [0, 1].
        """
        if not isinstance(images, torch.Tensor):
            raise InputError(
                f"VGGT: images must be a tensor (B, S, 3, H, W) in [0, 1], got {type(images).__name__}"
            )
        given = tuple(images.shape)
        if images.dim() == 4:
            images = images.unsqueeze(0)
        if images.dim() != 5 or images.shape[2] != 3:
            raise InputError(f"VGGT: images must be (B, S, 3, H, W) or (S, 3, H, W) RGB, got shape {given}")
        if not images.is_floating_point():
            raise InputError(
                f"VGGT: images must be floating point in [0, 1], got dtype {images.dtype}; "
                "divide uint8 images by 255"
            )
        h, w = images.shape[-2:]
        p = self.patch_size
        if h % p or w % p or h == 0 or w == 0:
            raise InputError(
                f"VGGT: image height and width must be positive multiples of the patch size {p}, got "
                f"{h} x {w} (shape {given}); resize or crop, e.g. to 518 x 392 (W x H)"
            )
        if images.device.type != "meta" and images.numel():
            lo, hi = torch.aminmax(images.detach())
            lo, hi = float(lo), float(hi)
            if not (lo >= 0.0 and hi <= 1.0):  # also catches NaN
                raise InputError(
                    f"VGGT: image values must lie in [0, 1], got range [{lo:.4g}, {hi:.4g}] (shape "
                    f"{given}); map [-1, 1] inputs with (x + 1) / 2"
                )
        return images

    # -------------------------------------------------------------------------------------- steps
    def encode(self, images: torch.Tensor) -> dict[str, torch.Tensor | None]:
        """Images ``(B, S, 3, H, W)`` (or ``(S, 3, H, W)``) in [0, 1] -> patch tokens.

        Returns ``patch_tokens (B, S, P', C)``, ``cls_token (B, S, C)`` and ``register_tokens (B, S, R, C)``
        (the latter two ``None`` for a ``conv`` patch embed).
        """
        return self._encode(self.check_images(images))

    def _encode(self, images: torch.Tensor) -> dict[str, torch.Tensor | None]:
        with self._aggregator_precision(images.device):
            return self.aggregator.encode(images)

    def decode(
        self,
        patch_tokens: torch.Tensor,
        image_hw: Sequence[int],
        pre_injection: Injection = None,
        block_injections: BlockInjections = None,
        keep_layers: Sequence[int] | None | str = "heads",
    ) -> dict[str, Any]:
        """Patch tokens ``(B, S, P', C)`` -> aggregated tokens (see :meth:`Aggregator.decode`).

        Args:
            patch_tokens: from :meth:`encode`.
            image_hw: ``(H, W)`` of the images.
            pre_injection: ``(B, S, P', C)`` added before the first block.
            block_injections: ``2 * depth`` terms (sequence or function of the index); frame block ``i``
                gets index ``2 i``, global block ``i`` index ``2 i + 1``.
            keep_layers: ``"heads"`` keeps the layers the heads read, ``None`` all, or a list of indices.
        """
        keep = self.kept_layers() if keep_layers == "heads" else keep_layers
        with self._aggregator_precision(patch_tokens.device):
            return self.aggregator.decode(
                patch_tokens,
                image_hw,
                pre_injection=pre_injection,
                block_injections=block_injections,
                keep_layers=keep,
            )

    def heads(self, decoded: Mapping[str, Any], image_hw: Sequence[int]) -> dict[str, Any]:
        """Run the camera, depth and point heads in float32 on :meth:`decode`'s output."""
        hw = (int(image_hw[0]), int(image_hw[1]))
        tokens = [None if t is None else t.float() for t in decoded["aggregated_tokens_list"]]
        ps = decoded["patch_start_idx"]
        device = next(t for t in tokens if t is not None).device
        with torch.autocast(device.type, enabled=False):
            pose_enc_list = self.camera_head(tokens, num_iterations=self.num_camera_iterations)
            depth, depth_conf, depth_feat = self.depth_head(tokens, hw, ps, self.frames_chunk_size)
            world_points, world_points_conf, _ = self.point_head(tokens, hw, ps, self.frames_chunk_size)
            pose_enc = pose_enc_list[-1]
            extrinsic, intrinsic = pose_encoding_to_extri_intri(pose_enc, hw)
            pose = extrinsic_to_pose(extrinsic)
            from_depth = unproject_depth_map_to_point_map(depth, extrinsic, intrinsic)
        out: dict[str, Any] = {
            "pose_enc": pose_enc,
            "pose_enc_list": pose_enc_list,
            "depth": depth,
            "depth_conf": depth_conf,
            "world_points": world_points,
            "world_points_conf": world_points_conf,
            "extrinsic": extrinsic,
            "intrinsic": intrinsic,
            "pose": pose,
            "world_points_from_depth": from_depth,
            # the reference's (and the base-model protocol's) name for the same tensor
            "pts3d_by_unprojection": from_depth,
        }
        if depth_feat is not None:
            out["depth_feat"] = depth_feat
        return out

    def forward(self, images: torch.Tensor, return_tokens: bool = False) -> dict[str, Any]:
        """Images ``(B, S, 3, H, W)`` or ``(S, 3, H, W)`` in [0, 1] -> prediction dict (B = 1 for 4-d input).

        With ``return_tokens`` the dict also holds ``patch_tokens``, ``cls_token``, ``register_tokens``,
        ``aggregated_tokens_list`` and ``patch_start_idx``.
        """
        images = self.check_images(images)
        hw = images.shape[-2:]
        enc = self._encode(images)
        dec = self.decode(enc["patch_tokens"], hw)
        out = self.heads(dec, hw)
        if return_tokens:
            out.update(
                patch_tokens=dec["patch_tokens"],
                cls_token=enc["cls_token"],
                register_tokens=enc["register_tokens"],
                aggregated_tokens_list=dec["aggregated_tokens_list"],
                patch_start_idx=dec["patch_start_idx"],
            )
        return out


def load_vggt_weights(model: VGGT, source: str | Path | Mapping[str, torch.Tensor], strict: bool = True):
    """Load VGGT weights (a VGGT-1B file or an AMB3R checkpoint) into ``model``; returns the load report.

    Tracking-head keys are skipped (and reported); for an AMB3R checkpoint only ``front_end.model.*`` is
    used and the rest is reported as skipped.
    """
    from amb3r.io.checkpoints import load_into, read_state_dict

    state_dict = dict(source) if isinstance(source, Mapping) else read_state_dict(source)
    prefix = None
    if not any(k.startswith("aggregator.") for k in state_dict) and any(
        k.startswith(AMB3R_FRONTEND_PREFIX) for k in state_dict
    ):
        prefix = AMB3R_FRONTEND_PREFIX
    report = load_into(model, state_dict, prefix=prefix, skip_prefixes=VGGT_SKIPPED_PREFIXES, strict=strict)
    report.source = "<state dict>" if isinstance(source, Mapping) else str(source)
    return report


def load_vggt(
    path_or_hf_id: str | Path,
    config: Mapping[str, Any] | None = None,
    device: str | torch.device = "cpu",
    strict: bool = True,
) -> VGGT:
    """Build a VGGT (VGGT-1B unless ``config`` gives the part dicts) and load a checkpoint strictly.

    Args:
        path_or_hf_id: ``.safetensors`` / ``.pt`` / ``.pth`` path, or ``hf://facebook/VGGT-1B``.
        config: keyword arguments of :class:`VGGT` (``aggregator``, ``camera_head`` ...).
        device: where to build the model.
        strict: missing / unexpected keys raise :class:`amb3r.errors.CheckpointError`.

    Returns:
        The model in eval mode.
    """
    kwargs = dict(config or {})
    kwargs.pop("checkpoint", None)
    kwargs.pop("_target_", None)
    if strict:
        # every persistent tensor is about to be overwritten: skip the (slow, 1.26 B-parameter) random
        # init by building on meta and allocating uninitialised storage, then refill the constants
        with torch.device("meta"):
            model = VGGT(**kwargs)
        model = model.to_empty(device=device)
        model.aggregator.reset_constants()
    else:
        with torch.device(device):
            model = VGGT(**kwargs)
    load_vggt_weights(model, path_or_hf_id, strict=strict)
    return model.eval()

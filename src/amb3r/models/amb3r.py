"""AMB3R: the VGGT front-end, the metric scale head and the sparse-voxel back-end (docs/reference.md
Model §1).

``forward(images)`` runs

1. the front-end (encode → decode → heads) → prediction #0;
2. the back-end on prediction #0 (detached): voxelise, PTv3, interpolate, DownBlock; its zero-conv
   projections are added to the patch tokens before the decoder and to the patch slots before every
   decoder block; decode again with the same frozen weights → prediction #1.

Every prediction dict has the front-end keys (``pose_enc``, ``depth``, ``world_points``, ``extrinsic``,
``pose`` ...) plus ``enc`` (B, S, P', C) / ``dec`` (B, S, P', 2C) tokens, and, with the scale head,
``median_z_log`` / ``median_metric_z`` (B, S, 1), ``metric_scale_per_frame`` (B, S), ``metric_scale``
(B,), ``depth_metric``, ``world_points_metric``, ``pose_metric`` and ``extrinsic_metric`` (translations
in metres).

The model's parts are :attr:`AMB3R.frontend` (the VGGT), :attr:`AMB3R.scale_head` and
:attr:`AMB3R.backend`; "frontend" is the one name of the front-end in arguments, configs
(``conf/model/frontend``), :meth:`AMB3R.set_trainable` and the training tasks. State-dict keys are the
released checkpoint's: ``front_end.model.*`` (VGGT, tracking head aside),
``front_end.metric_scale_projector.*`` and ``backend.*``; the ``front_end`` container exists only to give
those keys (code reads ``frontend`` / ``scale_head``).

Training uses the same :meth:`AMB3R.forward` as inference: ``grad="backend"`` runs the front-end without
autograd (back-end training), ``grad="scale_head"`` runs every pass without autograd and then the scale
head with it (scale-head training); ``metric_scale=`` overrides the model's setting for one call, and
:meth:`AMB3R.prepare` casts for a precision (``cast_backend=False`` while the back-end trains).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from amb3r.errors import InputError
from amb3r.models.backend import Attn2dBackEnd, BackEnd
from amb3r.models.scale_head import ScaleProjector
from amb3r.models.vggt.model import VGGT
from amb3r.utils.config import kwargs_of
from amb3r.utils.runtime import DTYPES

BACKEND_KINDS = {"ptv3": BackEnd, "attn2d": Attn2dBackEnd}
TRAINABLE_PARTS = ("backend", "scale_head", "frontend", "all", "none")
GRAD_MODES = ("all", "backend", "scale_head")


class FrontEnd(nn.Module):
    """Container that gives the released key names: ``model`` (VGGT) and ``metric_scale_projector``
    (checkpoint layout only: use :attr:`AMB3R.frontend` and :attr:`AMB3R.scale_head`)."""

    def __init__(self, model: VGGT, metric_scale_projector: ScaleProjector):
        super().__init__()
        self.model = model
        self.metric_scale_projector = metric_scale_projector


class AMB3R(nn.Module):
    """The AMB3R model (defaults: the released architecture at full size).

    Args:
        frontend: a :class:`VGGT`, or a dict of its arguments (None: VGGT-1B).
        backend: a back-end module, a dict of :class:`BackEnd` arguments (None: the released PTv3
            back-end, sized from the front-end; ``kind: attn2d`` selects :class:`Attn2dBackEnd`), or
            ``False`` / ``{"enabled": False}`` for none.
        scale_head: a :class:`ScaleProjector` or a dict of its arguments (None: sized from the front-end).
        metric_scale: evaluate the scale head and add the metric outputs.
        iters: back-end passes in :meth:`forward` (the released model uses 1).
        checkpoint: an AMB3R checkpoint loaded after construction (see :func:`load_amb3r_weights`).
    """

    def __init__(
        self,
        frontend: VGGT | Mapping[str, Any] | None = None,
        backend: nn.Module | Mapping[str, Any] | bool | None = None,
        scale_head: ScaleProjector | Mapping[str, Any] | None = None,
        metric_scale: bool = True,
        iters: int = 1,
        checkpoint: str | Path | None = None,
    ):
        super().__init__()
        vggt = frontend if isinstance(frontend, nn.Module) else VGGT(**kwargs_of(frontend))
        agg = vggt.aggregator
        embed_dim = agg.embed_dim
        if not isinstance(scale_head, nn.Module):
            depth_feat = vggt.depth_head.scratch.output_conv1.out_channels  # the depth feature's width
            cfg = {"depth_feat_channels": depth_feat, "token_dim": embed_dim, **kwargs_of(scale_head)}
            scale_head = ScaleProjector(**cfg)
        self.front_end = FrontEnd(vggt, scale_head)
        if backend is False or (isinstance(backend, Mapping) and not backend.get("enabled", True)):
            self.backend = None
        elif isinstance(backend, nn.Module):
            self.backend = backend
        else:
            cfg = {"in_dim": 3 * embed_dim, "out_dim": embed_dim, "token_dim": embed_dim,
                   "depth": 2 * agg.depth, "patch_size": vggt.patch_size, **kwargs_of(backend)}  # fmt: skip
            cfg.pop("enabled", None)
            kind = cfg.pop("kind", "ptv3")
            if kind not in BACKEND_KINDS:
                raise InputError(f"AMB3R: backend kind must be one of {sorted(BACKEND_KINDS)}, got {kind!r}")
            self.backend = BACKEND_KINDS[kind](**cfg)
        self.metric_scale = metric_scale
        self.iters = iters
        if checkpoint is not None:
            load_amb3r_weights(self, checkpoint)

    # ----------------------------------------------------------------------------------- parts
    @property
    def frontend(self) -> VGGT:
        """The VGGT front-end (state-dict prefix ``front_end.model.``)."""
        return self.front_end.model

    @property
    def scale_head(self) -> ScaleProjector:
        """The metric scale head (state-dict prefix ``front_end.metric_scale_projector.``)."""
        return self.front_end.metric_scale_projector

    def set_trainable(self, part: str = "backend") -> None:
        """Make only ``part`` trainable (``backend``, ``scale_head``, ``frontend``, ``all``, ``none``);
        every other parameter gets ``requires_grad = False``. Training calls this."""
        if part not in TRAINABLE_PARTS:
            raise InputError(f"AMB3R.set_trainable: part must be one of {TRAINABLE_PARTS}, got {part!r}")
        self.requires_grad_(part == "all")
        chosen = {"backend": self.backend, "scale_head": self.scale_head, "frontend": self.frontend}.get(part)
        if chosen is not None:
            chosen.requires_grad_(True)
        if part in ("frontend", "all"):  # the reference keeps DINOv2's mask token frozen
            mask = getattr(self.frontend.aggregator.patch_embed, "mask_token", None)
            if isinstance(mask, nn.Parameter):
                mask.requires_grad_(False)

    def prepare(self, precision: str = "bf16", cast_backend: bool = True) -> AMB3R:
        """The reference's casting policy: the aggregator and every back-end parameter outside PTv3 in
        ``precision``; heads, scale head and PTv3 stay float32. ``cast_backend=False`` casts only the
        aggregator: back-end training (the trained back-end keeps float32 weights)."""
        if precision not in DTYPES:
            raise InputError(f"AMB3R.prepare: unknown precision {precision!r}; use one of {sorted(DTYPES)}")
        dtype = DTYPES[precision]
        self.frontend.aggregator.to(dtype)
        if cast_backend and self.backend is not None:
            for name, param in self.backend.named_parameters():
                if "point_transformer" not in name:
                    param.data = param.data.to(dtype)
        return self

    @contextlib.contextmanager
    def _backend_precision(self, device: torch.device) -> Iterator[None]:
        dtype = getattr(self.frontend, "autocast_dtype", None)
        if device.type == "cuda" and dtype is not None:
            with torch.autocast("cuda", dtype=dtype):
                yield
        else:
            yield

    # ----------------------------------------------------------------------------------- passes
    def encode(self, images: torch.Tensor) -> dict[str, Any]:
        """Images (B, S, 3, H, W) in [0, 1] -> state for the decodes: ``patch_tokens`` (B, S, P', C),
        ``cls_token``, ``register_tokens``, ``image_hw``."""
        images = self.frontend.check_images(images)
        state = dict(self.frontend.encode(images))
        state["image_hw"] = tuple(images.shape[-2:])
        return state

    def decode(
        self,
        state: Mapping[str, Any],
        patch_tokens: torch.Tensor,
        block_injections: Any = None,
        metric_scale: bool | None = None,
    ) -> dict[str, Any]:
        """Decode ``patch_tokens`` (B, S, P', C) (already injected) and run the heads, and the scale head
        when ``metric_scale`` (None: ``self.metric_scale``)."""
        hw = state["image_hw"]
        dec = self.frontend.decode(patch_tokens, hw, block_injections=block_injections)
        pred = self.frontend.heads(dec, hw)
        ps = dec["patch_start_idx"]
        pred["enc"] = dec["patch_tokens"]
        pred["dec"] = dec["aggregated_tokens_list"][-1][:, :, ps:]
        pred["cls_token"], pred["register_tokens"] = state.get("cls_token"), state.get("register_tokens")
        if self.metric_scale if metric_scale is None else metric_scale:
            self.add_metric_scale(pred)
        return pred

    def add_metric_scale(self, pred: dict[str, Any]) -> dict[str, Any]:
        """Evaluate the scale head on one prediction dict (of :meth:`decode`) and add, in place, the
        metric keys of the module docstring (``median_z_log`` (B, S, 1), ``metric_scale`` (B,),
        ``depth_metric`` ...); returns ``pred``."""
        cls, reg = pred["cls_token"], pred["register_tokens"]
        if cls is None or reg is None or "depth_feat" not in pred:
            raise InputError("AMB3R metric scale needs a DINOv2 patch embed (class/register tokens) and "
                             "a depth head with return_feat: true; or set metric_scale: false")  # fmt: skip
        enc = pred["enc"]
        B, S, P, C = enc.shape
        tokens = torch.cat([enc, cls.unsqueeze(2), reg], dim=2).reshape(B * S, -1, C).float()
        with torch.autocast(enc.device.type, enabled=False):
            z_log = self.scale_head(pred["depth_feat"].float(), tokens)  # (B, S, 1)
        depth = pred["depth"]
        median_depth = depth.reshape(B, S, -1).median(dim=-1).values  # lower median, as the reference
        per_frame = z_log.reshape(B, S).exp() / (median_depth + 1e-8)
        scale = per_frame.median(dim=-1).values  # (B,)
        s = scale.view(B, 1, 1, 1, 1)
        pose, extrinsic = pred["pose"].clone(), pred["extrinsic"].clone()
        pose[..., :3, 3] = pose[..., :3, 3] * scale.view(B, 1, 1)
        extrinsic[..., :3, 3] = extrinsic[..., :3, 3] * scale.view(B, 1, 1)
        pred.update(
            median_z_log=z_log,
            median_metric_z=z_log.exp(),
            metric_scale_per_frame=per_frame,
            metric_scale=scale,
            depth_metric=depth * s,
            world_points_metric=pred["world_points"] * s,
            pose_metric=pose,
            extrinsic_metric=extrinsic,
        )
        return pred

    def run_frontend(
        self, images: torch.Tensor, metric_scale: bool | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Front-end only: (prediction #0, decode state for :meth:`run_backend`)."""
        state = self.encode(images)
        state["injected_tokens"] = state["patch_tokens"]
        return self.decode(state, state["patch_tokens"], metric_scale=metric_scale), state

    def run_backend(
        self,
        state: dict[str, Any],
        pred: Mapping[str, Any],
        order_perms: Sequence[torch.Tensor] | None = None,
        metric_scale: bool | None = None,
    ) -> dict[str, Any]:
        """One back-end pass refining ``pred``; ``state`` keeps the accumulated pre-decoder injection
        (the reference adds it in place, so further passes stack on it)."""
        if self.backend is None:
            raise InputError("AMB3R.run_backend: this model has no back-end (backend: none)")
        tokens = state["injected_tokens"]
        with self._backend_precision(tokens.device):
            vfa = self.backend.voxel_feature_map(pred["enc"], pred["dec"], pred["world_points"], order_perms)
        return self.decode_with_voxel_features(state, vfa, metric_scale)

    def decode_with_voxel_features(
        self, state: dict[str, Any], voxel_feat_aligned: torch.Tensor, metric_scale: bool | None = None
    ) -> dict[str, Any]:
        """Inject the back-end feature map ``voxel_feat_aligned`` (B·S, C, h, w) through the zero convs
        (once before the decoder, accumulated in ``state``; once before every block) and decode."""
        tokens = state["injected_tokens"]
        with self._backend_precision(tokens.device):
            pre, block = self.backend.injections(voxel_feat_aligned, tokens.shape[0])
        dtype = tokens.dtype
        tokens = tokens + pre.to(dtype)
        state["injected_tokens"] = tokens
        return self.decode(state, tokens, block_injections=lambda i: block(i).to(dtype),
                           metric_scale=metric_scale)

    def forward(
        self,
        images: torch.Tensor,
        iters: int | None = None,
        order_perms: Sequence[torch.Tensor] | None = None,
        *,
        metric_scale: bool | None = None,
        grad: str = "all",
        backend_points: Callable[[Mapping[str, Any]], torch.Tensor] | None = None,
    ) -> list[dict[str, Any]]:
        """Images (B, S, 3, H, W) in [0, 1] -> ``[front-end prediction, back-end prediction, ...]``.

        Args:
            images: input frames; the first frame is the reference frame.
            iters: back-end passes (default ``self.iters``; 0 or no back-end: front-end only).
            order_perms: PTv3 order permutations for reproducible back-end runs: one per pooling, or
                one more first, applied before the embedding (see :class:`PointTransformerV3`).
            metric_scale: evaluate the scale head (None: ``self.metric_scale``).
            grad: what builds an autograd graph (under an enclosing ``torch.no_grad`` nothing does):
                ``all``; ``backend``: the front-end pass runs without autograd (back-end training);
                ``scale_head``: every pass runs without autograd, then the scale head with it on every
                prediction (scale-head training; implies ``metric_scale``).
            backend_points: the point map (B, S, H, W, 3) each back-end pass voxelises, as a function of
                the prediction it refines (default: that prediction's ``world_points``). A diagnostic
                hook: the ground-truth points give the back-end's upper bound (``BackendModule``'s
                ``backend_input: ground_truth``); features and tokens stay the prediction's.
        """
        if grad not in GRAD_MODES:
            raise InputError(f"AMB3R.forward: grad must be one of {GRAD_MODES}, got {grad!r}")
        iters = self.iters if iters is None else iters
        head_after = grad == "scale_head"
        metric = False if head_after else metric_scale
        with torch.no_grad() if grad != "all" else contextlib.nullcontext():
            pred, state = self.run_frontend(images, metric)
        preds = [pred]
        if self.backend is not None:
            with torch.no_grad() if head_after else contextlib.nullcontext():
                for _ in range(iters):
                    src = preds[-1]
                    if backend_points is not None:
                        src = {**src, "world_points": backend_points(src)}
                    preds.append(self.run_backend(state, src, order_perms, metric))
        if head_after:
            for p in preds:
                self.add_metric_scale(p)
        return preds


def load_amb3r_weights(model: AMB3R, source: str | Path | Mapping[str, torch.Tensor], strict: bool = True):
    """Load an AMB3R checkpoint (released ``amb3r.pt`` layout, optionally ``{"model": ...}``-wrapped).

    Tracking-head keys are skipped (this front-end has no tracking head); a missing
    ``backend.interp_v2`` loads as ``False`` (v1), as the reference does, for a back-end that has the
    flag (the PTv3 one; the 2-D back-end has none). Returns the load report.
    """
    from amb3r.io.checkpoints import load_into, read_state_dict

    state_dict = dict(source) if isinstance(source, Mapping) else read_state_dict(source)
    has_flag = model.backend is not None and "interp_v2" in dict(model.backend.named_buffers(recurse=False))
    if has_flag and any(k.startswith("backend.") for k in state_dict):
        state_dict.setdefault("backend.interp_v2", torch.tensor(False, dtype=torch.bool))
    skip = ["front_end.model.track_head."]
    if model.backend is None:
        skip.append("backend.")
    report = load_into(model, state_dict, skip_prefixes=skip, strict=strict)
    report.source = "<state dict>" if isinstance(source, Mapping) else str(source)
    return report


def load_amb3r(
    path: str | Path,
    config: Mapping[str, Any] | None = None,
    device: str | torch.device = "cpu",
    strict: bool = True,
    precision: str | None = None,
) -> AMB3R:
    """Build AMB3R (the released architecture unless ``config`` gives :class:`AMB3R` arguments), load
    ``path`` strictly and return it in eval mode; ``precision="bf16"`` applies :meth:`AMB3R.prepare`."""
    kwargs = kwargs_of(config)
    kwargs.pop("checkpoint", None)
    with torch.device(device):
        model = AMB3R(**kwargs)
    load_amb3r_weights(model, path, strict=strict)
    if precision is not None:
        model.prepare(precision)
    return model.eval()


def load_amb3r_from_vggt(
    vggt_path: str | Path, config: Mapping[str, Any] | None = None, device: str | torch.device = "cpu"
) -> AMB3R:
    """VGGT-1B weights + a freshly initialised back-end: the starting point of training."""
    from amb3r.models.vggt.model import load_vggt_weights

    kwargs = kwargs_of(config)
    kwargs.pop("checkpoint", None)
    with torch.device(device):
        model = AMB3R(**kwargs)
    load_vggt_weights(model.frontend, vggt_path)
    return model

"""LightningModules: :class:`FrontendModule`, :class:`BackendModule`, :class:`ScaleHeadModule`.

All three take the model (built from ``conf/model``) plus the ``conf/task`` keys. They share:

* the criterion :class:`amb3r.training.losses.MultitaskLoss` (``loss:`` keys), logged per term;
* AdamW with no-decay groups and a per-step warm-up + cosine schedule (``optimizer:`` keys);
* validation metrics (:mod:`amb3r.training.metrics`) logged as ``val/<part>/<metric>``: the back-end
  module logs the front-end alone (``val/frontend/...``) and with the back-end (``val/backend/...``);
* checkpoints that hold only what the run trains: the frozen parts are left out of ``state_dict`` and
  referenced by the checkpoint file they were built from (``checkpoint["amb3r"]``); the RNG states are
  stored too, so that a resumed run continues exactly as an uninterrupted one;
* frozen parts stay in eval mode and get no gradients.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn

from amb3r.errors import CheckpointError, InputError
from amb3r.geometry.alignment import scale_invariant_alignment
from amb3r.training.losses import MultitaskLoss, mean_over_iterations
from amb3r.training.metrics import METRIC_NAMES, batch_metrics, median_normalised_l1, relative_change_avg
from amb3r.training.optim import build_optimizer
from amb3r.utils.config import plain

__all__ = ["FrontendModule", "BackendModule", "ScaleHeadModule", "scale_head_targets"]

log = logging.getLogger(__name__)

def _rng_state() -> dict[str, Any]:
    # the legacy global numpy state: it is what other code draws from
    name, keys, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002
    # plain types and tensors only: Lightning loads checkpoints with weights_only=True
    numpy_state = [name, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)]
    state = {"torch": torch.get_rng_state(), "numpy": numpy_state, "python": random.getstate()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))  # noqa: NPY002
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class _TrainingModule(L.LightningModule):
    """What the three modules share (see the module docstring).

    Subclasses set :attr:`trained_prefixes` (state-dict prefixes the run trains) and implement
    :meth:`frozen_modules`, :meth:`compute_loss` and :meth:`validation_predictions`.
    """

    trained_prefixes: tuple[str, ...] = ("model.",)

    def __init__(
        self,
        model: nn.Module,
        name: str,
        monitor: str = "val/loss",
        monitor_mode: str = "min",
        loss: Mapping[str, Any] | None = None,
        optimizer: Mapping[str, Any] | None = None,
    ):
        super().__init__()
        self.model = model
        self.name = name
        self.monitor, self.monitor_mode = monitor, monitor_mode
        self.loss_cfg = plain(loss)
        self.optim_cfg = plain(optimizer)
        self.criterion = MultitaskLoss(**self.loss_cfg)
        # every constructor argument of the task (the subclass's too; ``conf/task``), not the model
        self.save_hyperparameters(ignore=["model"])
        self._pending_rng: dict[str, Any] | None = None
        self._val_rows: dict[str, list[dict[str, float]]] = {}

    # ------------------------------------------------------------------------------ frozen parts
    def frozen_modules(self) -> list[nn.Module]:
        """Modules that are frozen (kept in eval mode, no gradients)."""
        return []

    def train(self, mode: bool = True) -> _TrainingModule:
        super().train(mode)
        for m in self.frozen_modules():
            m.eval()
        return self

    def trained_state_keys(self) -> list[str]:
        return [k for k in self.state_dict() if k.startswith(self.trained_prefixes)]

    def frozen_reference(self) -> dict[str, Any]:
        """Where the frozen parts come from (stored in checkpoints instead of their weights)."""
        return {}

    # ------------------------------------------------------------------------------ optimisation
    def configure_optimizers(self) -> dict[str, Any]:
        trainer = self.trainer
        total = int(trainer.estimated_stepping_batches)
        # optimiser steps per epoch, to turn warmup_epochs into steps (max_steps-only runs: one "epoch")
        epochs = trainer.max_epochs if trainer.max_epochs and trainer.max_epochs > 0 else 1
        per_epoch = total / epochs
        opt, sched = build_optimizer(self, total, per_epoch, **self.optim_cfg)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}

    # ------------------------------------------------------------------------------ steps
    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError

    def validation_predictions(self, batch: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
        """``{part: prediction dict}`` to compute metrics on (e.g. ``frontend`` and ``backend``)."""
        raise NotImplementedError

    def _batch_size(self, batch: Mapping[str, Any]) -> int:
        return int(batch["images"].shape[0])

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor:
        loss, terms = self.compute_loss(batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"{self.name}: the training loss is not finite at step {self.global_step}"
            )
        bs = self._batch_size(batch)
        self.log("train/loss", loss, prog_bar=True, batch_size=bs)
        self.log_dict({f"train/{k}": v.detach() for k, v in terms.items()}, batch_size=bs)
        return loss

    def validation_step(self, batch: Mapping[str, Any], batch_idx: int) -> None:
        loss, terms, preds = self.validation_loss(batch)
        bs = self._batch_size(batch)
        self.log("val/loss", loss, prog_bar=True, batch_size=bs, sync_dist=True)
        self.log_dict({f"val/{k}": v for k, v in terms.items()}, batch_size=bs, sync_dist=True)
        for part, pred in preds.items():
            self._val_rows.setdefault(part, []).extend(batch_metrics(pred, batch))

    def validation_loss(
        self, batch: Mapping[str, Any]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, Mapping[str, Any]]]:
        preds = self.validation_predictions(batch)
        loss, terms = self.loss_of_predictions(preds, batch)
        return loss, terms, preds

    def loss_of_predictions(
        self, preds: Mapping[str, Mapping[str, Any]], batch: Mapping[str, Any]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError

    def on_validation_epoch_start(self) -> None:
        self._val_rows = {}

    def on_validation_epoch_end(self) -> None:
        for part, rows in self._val_rows.items():
            for key in METRIC_NAMES:
                vals = [r[key] for r in rows if not math.isnan(r[key])]
                if vals:
                    self.log(f"val/{part}/{key}", float(np.mean(vals)), sync_dist=True)
        self._val_rows = {}

    # ------------------------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        sd = checkpoint["state_dict"]
        kept = {k: v for k, v in sd.items() if k.startswith(self.trained_prefixes)}
        checkpoint["state_dict"] = kept
        checkpoint["amb3r"] = {
            "task": self.name,
            "trained_prefixes": list(self.trained_prefixes),
            "dropped_keys": len(sd) - len(kept),
            "frozen_reference": self.frozen_reference(),
            "rng": _rng_state(),
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        have = set(checkpoint.get("state_dict", {}))
        missing = [k for k in self.trained_state_keys() if k not in have]
        if missing:
            raise CheckpointError(
                f"{self.name}: the checkpoint lacks {len(missing)} trained entries (e.g. {missing[:3]}); "
                "it was written by another task or model config"
            )
        info = checkpoint.get("amb3r", {})
        self._pending_rng = info.get("rng")

    @property
    def strict_loading(self) -> bool:  # the frozen parts are not in the checkpoint
        return False

    @strict_loading.setter
    def strict_loading(self, value: bool) -> None:  # pragma: no cover - Lightning may assign it
        pass

    def on_train_start(self) -> None:
        if self._pending_rng is not None:
            _set_rng_state(self._pending_rng)
            self._pending_rng = None


# ==================================================================================================
# front-end
# ==================================================================================================


class FrontendModule(_TrainingModule):
    """Trains a VGGT-architecture front-end from scratch with VGGT's losses.

    Args:
        model: a :class:`amb3r.models.VGGT`, or an AMB3R whose front-end (``model.frontend``) is trained
            (its back-end and scale head are dropped).
        name, monitor, monitor_mode: run name and the checkpoint metric.
        loss: :class:`MultitaskLoss` arguments (VGGT trains without ROE alignment: ``scale_align:
            false`` is the default here).
        optimizer: :func:`amb3r.training.optim.build_optimizer` arguments.
        checkpoint: VGGT weights to start from (fine-tuning; ``None``: from scratch).
        trainable: ``"all"`` (the whole front-end) or ``"heads"`` (the camera, depth and point heads on a
            frozen aggregator: the fine-tuning control that adapts only what decodes the tokens).
    """

    trained_prefixes = ("model.",)
    TRAINABLE = ("all", "heads")

    def __init__(
        self,
        model: nn.Module,
        name: str = "frontend",
        monitor: str = "val/loss",
        monitor_mode: str = "min",
        loss: Mapping[str, Any] | None = None,
        optimizer: Mapping[str, Any] | None = None,
        checkpoint: str | None = None,
        trainable: str = "all",
    ):
        if trainable not in self.TRAINABLE:
            raise InputError(f"task.trainable must be one of {list(self.TRAINABLE)}, got {trainable!r}")
        frontend = getattr(model, "frontend", model)
        loss = {"scale_align": False, **plain(loss)}
        super().__init__(frontend, name, monitor, monitor_mode, loss, optimizer)
        self.checkpoint = checkpoint
        if checkpoint is not None:
            from amb3r.models.vggt.model import load_vggt_weights

            load_vggt_weights(self.model, checkpoint)
        self.trainable = trainable
        self.model.requires_grad_(trainable == "all")
        if trainable == "heads":
            for name, child in self.model.named_children():
                if name.endswith("_head") and child is not None:
                    child.requires_grad_(True)
        # DINOv2's mask token is never used (no masked inputs); the reference keeps it frozen
        mask = getattr(self.model.aggregator.patch_embed, "mask_token", None)
        if isinstance(mask, nn.Parameter):
            mask.requires_grad_(False)

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        terms = self.criterion(self.model(batch["images"]), batch)
        return terms["objective"], terms

    def validation_predictions(self, batch: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
        return {"frontend": self.model(batch["images"])}

    def loss_of_predictions(self, preds, batch):
        terms = self.criterion(preds["frontend"], batch)
        return terms["objective"], terms

    def export(self, path: str | Path) -> Path:
        """Write the front-end weights as a VGGT state dict (``.safetensors`` or ``.pt``), loadable with
        ``model.frontend.checkpoint=PATH`` / :func:`amb3r.models.load_vggt`."""
        return export_state_dict(self.model.state_dict(), path)


# ==================================================================================================
# back-end
# ==================================================================================================


BACKEND_INPUTS = ("prediction", "ground_truth")


def ground_truth_backend_points(batch: Mapping[str, Any]) -> Callable[[Mapping[str, Any]], torch.Tensor]:
    """``AMB3R.forward``'s ``backend_points`` for the oracle-input diagnostic: the batch's normalised
    ground-truth ``world_points`` (B, S, H, W, 3) where ``valid_mask``, the prediction's elsewhere (the
    front-end is trained on the same normalisation, so both live in one frame and scale)."""
    gt, valid = batch["world_points"], batch["valid_mask"].to(torch.bool)[..., None]

    def points(pred: Mapping[str, Any]) -> torch.Tensor:
        own = pred["world_points"]
        return torch.where(valid, gt.to(own.dtype), own)

    return points


class BackendModule(_TrainingModule):
    """Trains AMB3R's back-end with the front-end frozen (eval mode, no gradients, optionally bf16).

    The loss is the mean of the objectives of back-end iterations ``1..iters`` (the front-end dict is
    excluded, docs/reference.md Training §5); every prediction is ROE-aligned first unless
    ``loss.scale_align`` is false. Validation also logs ``val/loss_relative_avg``, the reference's
    checkpoint-selection metric (``monitor: val/loss_relative_avg``; docs/training.md).

    Args:
        model: an :class:`amb3r.models.amb3r.AMB3R` with a back-end.
        name, monitor, monitor_mode, loss, optimizer: see :class:`FrontendModule` (``loss.scale_align``
            defaults to true here).
        frontend_precision: ``bf16`` casts the frozen aggregator to bfloat16 on a GPU (the reference);
            ``null`` / ``fp32`` keeps float32. Ignored on the CPU.
        iters: back-end passes per training step (the reference: 1).
        log_frontend_loss: also evaluate the criterion on the front-end dict (no gradient) and log
            ``train/frontend_objective`` and ``train/objective_diff`` (back-end minus front-end).
        frontend_checkpoint: VGGT weights loaded (strictly) into the frozen front-end, e.g. VGGT-1B's
            ``VGGT.pt`` or a ``task=frontend`` export; the run's checkpoints reference this file instead of
            copying the front-end. ``None``: the model's own front-end weights (its config's checkpoint).
        backend_input: the point map the back-end voxelises: ``prediction`` (the front-end's, the model)
            or ``ground_truth`` (an oracle diagnostic, not a model: the batch's normalised ground-truth
            points where valid, the prediction's elsewhere; an upper bound on what better geometry in
            the back-end's input can give through the injection path, docs/ablations.md).
    """

    trained_prefixes = ("model.backend.",)

    def __init__(
        self,
        model: nn.Module,
        name: str = "backend",
        monitor: str = "val/loss",
        monitor_mode: str = "min",
        loss: Mapping[str, Any] | None = None,
        optimizer: Mapping[str, Any] | None = None,
        frontend_precision: str | None = "bf16",
        iters: int = 1,
        log_frontend_loss: bool = True,
        frontend_checkpoint: str | None = None,
        backend_input: str = "prediction",
    ):
        if backend_input not in BACKEND_INPUTS:
            raise InputError(
                f"BackendModule: backend_input must be one of {BACKEND_INPUTS}, got {backend_input!r}"
            )
        if getattr(model, "backend", None) is None:
            raise InputError(
                "BackendModule needs an AMB3R model with a back-end (model=amb3r or amb3r_tiny); "
                "model.backend is missing or disabled"
            )
        super().__init__(model, name, monitor, monitor_mode, loss, optimizer)
        self.frontend_precision = frontend_precision
        self.iters = int(iters)
        self.log_frontend_loss = log_frontend_loss
        self.frontend_checkpoint = frontend_checkpoint
        self.backend_input = backend_input
        if frontend_checkpoint is not None:
            from amb3r.models.vggt.model import load_vggt_weights

            load_vggt_weights(self.model.frontend, frontend_checkpoint)
        self.model.set_trainable("backend")

    def frozen_modules(self) -> list[nn.Module]:
        return [self.model.frontend, self.model.scale_head]

    def frozen_reference(self) -> dict[str, Any]:
        return {
            "frontend_checkpoint": None if self.frontend_checkpoint is None else str(self.frontend_checkpoint)
        }

    def setup(self, stage: str) -> None:
        precision = self.frontend_precision
        if precision and self.device.type == "cuda":
            self.model.prepare(str(precision), cast_backend=False)  # the trained back-end stays float32
        elif precision and str(precision) not in ("fp32", "float32"):
            log.info("BackendModule: frontend_precision=%s applies on a GPU only; keeping float32", precision)

    def forward(self, images: torch.Tensor, batch: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
        """Front-end without gradients, then ``iters`` back-end passes (with gradients when training);
        the reference trains with ``metric_scale`` off: the scale head is neither evaluated nor trained.
        ``batch`` gives the ground truth for ``backend_input: ground_truth``."""
        points = None
        if self.backend_input == "ground_truth":
            if batch is None:
                raise InputError("BackendModule: backend_input=ground_truth needs the batch's ground truth")
            points = ground_truth_backend_points(batch)
        return self.model(images, iters=self.iters, metric_scale=False, grad="backend", backend_points=points)

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        preds = self(batch["images"], batch)
        loss, terms = mean_over_iterations(self.criterion, preds, batch)
        out = dict(terms[-1])
        if self.log_frontend_loss:
            with torch.no_grad():
                front = self.criterion(preds[0], batch)["objective"]
            out["frontend_objective"] = front
            out["objective_diff"] = out["objective"].detach() - front
        return loss, out

    def validation_predictions(self, batch: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
        preds = self(batch["images"], batch)
        return {"frontend": preds[0], "backend": preds[-1]}

    def loss_of_predictions(self, preds, batch):
        back = self.criterion(preds["backend"], batch)
        front = self.criterion(preds["frontend"], batch)
        terms = dict(back)
        terms["frontend_objective"] = front["objective"]
        terms["frontend_camera"] = front["camera"]
        return back["objective"], terms

    # the reference keeps the checkpoint with the best relative change over the front-end
    # (``monitor: val/loss_relative_avg``, :func:`amb3r.training.metrics.relative_change_avg`)
    _REL_KEYS = tuple(f"{k}_{p}" for k in ("depth", "points", "camera") for p in ("frontend", "backend"))

    def validation_loss(self, batch):
        loss, terms, preds = super().validation_loss(batch)
        sums = getattr(self, "_rel_sums", None)
        if sums is None:
            sums = self._rel_sums = dict.fromkeys(self._REL_KEYS, 0.0)
        for part in ("frontend", "backend"):
            l1 = median_normalised_l1(preds[part], batch)
            sums[f"depth_{part}"] += float(l1["depth"].nan_to_num(0.0).sum())
            sums[f"points_{part}"] += float(l1["points"].nan_to_num(0.0).sum())
        bs = self._batch_size(batch)  # the camera terms are batch means: sum them as per-sample sums
        sums["camera_frontend"] += float(terms["frontend_camera"]) * bs
        sums["camera_backend"] += float(terms["camera"]) * bs
        return loss, terms, preds

    def on_validation_epoch_start(self) -> None:
        super().on_validation_epoch_start()
        self._rel_sums = None

    def on_validation_epoch_end(self) -> None:
        sums = self._rel_sums or dict.fromkeys(self._REL_KEYS, 0.0)
        values = torch.tensor([sums[k] for k in self._REL_KEYS], dtype=torch.float64, device=self.device)
        trainer = self._trainer  # None outside a Trainer (direct calls in tests)
        if trainer is not None and trainer.world_size > 1:
            values = trainer.strategy.reduce(values, reduce_op="sum")
        total = dict(zip(self._REL_KEYS, values.tolist()))
        if total["depth_frontend"] > 0:
            self.log("val/loss_relative_avg", relative_change_avg(total))
        self._rel_sums = None
        super().on_validation_epoch_end()

    def export(self, path: str | Path) -> Path:
        """Write the whole AMB3R (released ``amb3r.pt`` layout, ``{"model": state_dict}``)."""
        return export_state_dict(self.model.state_dict(), path)


# ==================================================================================================
# metric scale head
# ==================================================================================================


def scale_head_targets(
    depth: torch.Tensor,
    gt_depth_metric: torch.Tensor,
    valid: torch.Tensor,
    align_resolution: int = 64,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-frame target of the scale head (docs/reference.md Training §6): the metric log-depth of the pixel
    whose predicted depth is the (lower) median of the frame; where that pixel has no GT,
    ``log(s · median)`` with ``s`` the ROE scale between the predicted depth and the frame's valid GT.

    Args:
        depth: ``(B, S, H, W, 1)`` or ``(B, S, H, W)`` predicted (normalised-space) depth.
        gt_depth_metric: ``(B, S, H, W)`` GT depth in metres (0 = invalid).
        valid: ``(B, S, H, W)`` bool.

    Returns:
        target ``(B, S)`` log metres, its validity ``(B, S)`` (frames without any valid GT are out), and
        whether the ROE fallback was used ``(B, S)``.
    """
    if depth.dim() == 5:
        depth = depth[..., 0]
    B, S, H, W = depth.shape
    flat = depth.reshape(B, S, -1)
    median, idx = flat.median(dim=-1)  # lower median and the pixel attaining it
    valid = valid & (gt_depth_metric > 0)
    gt_at = gt_depth_metric.reshape(B, S, -1).gather(-1, idx[..., None])[..., 0]
    ok_at = valid.reshape(B, S, -1).gather(-1, idx[..., None])[..., 0]
    _, s = scale_invariant_alignment(
        depth[..., None].expand(B, S, H, W, 3), gt_depth_metric[..., None].expand(B, S, H, W, 3), valid,
        trunc=None, align_resolution=align_resolution,
    )  # fmt: skip
    fallback = s * median
    has_gt = valid.flatten(2).any(-1)
    use_fallback = ~ok_at & has_gt
    value = torch.where(ok_at, gt_at, fallback)
    ok = has_gt & (value > 0)
    target = torch.log(value.clamp_min(1e-8))
    return target, ok, use_fallback


class ScaleHeadModule(_TrainingModule):
    """Trains only AMB3R's metric scale head: L1 between the predicted log-depth of each frame's
    median-depth pixel (``median_z_log``) and its metric GT (:func:`scale_head_targets`).

    The front-end and back-end run without gradients; the head reads the prediction of the last
    back-end pass (``use_backend``; otherwise the front-end's). Only metric samples
    (``batch["metric"]``) are supervised.

    Args:
        model: an :class:`amb3r.models.amb3r.AMB3R` (trained back-end loaded through its config).
        name, monitor, monitor_mode, optimizer: see :class:`FrontendModule`.
        loss: ``align_resolution`` of the ROE fallback (the rest of :class:`MultitaskLoss` is unused).
        use_backend: feed the head the back-end's prediction.
        checkpoint: an AMB3R checkpoint (e.g. a ``task=backend`` export) loaded strictly first; the run's
            checkpoints reference it instead of copying the frozen parts.
    """

    trained_prefixes = ("model.front_end.metric_scale_projector.",)

    def __init__(
        self,
        model: nn.Module,
        name: str = "scale_head",
        monitor: str = "val/loss",
        monitor_mode: str = "min",
        loss: Mapping[str, Any] | None = None,
        optimizer: Mapping[str, Any] | None = None,
        use_backend: bool = True,
        checkpoint: str | None = None,
    ):
        if not hasattr(model, "scale_head"):
            raise InputError("ScaleHeadModule needs an AMB3R model (model=amb3r or amb3r_tiny)")
        loss_cfg = plain(loss)
        self.align_resolution = int(loss_cfg.pop("align_resolution", 64))
        super().__init__(model, name, monitor, monitor_mode, loss_cfg, optimizer)
        self.use_backend = use_backend and model.backend is not None
        self.checkpoint = checkpoint
        if checkpoint is not None:
            from amb3r.models.amb3r import load_amb3r_weights

            load_amb3r_weights(self.model, checkpoint)
        self.model.set_trainable("scale_head")

    def frozen_reference(self) -> dict[str, Any]:
        return {"checkpoint": None if self.checkpoint is None else str(self.checkpoint)}

    def frozen_modules(self) -> list[nn.Module]:
        parts = [self.model.frontend]
        if self.model.backend is not None:
            parts.append(self.model.backend)
        return parts

    def forward(self, images: torch.Tensor) -> list[dict[str, Any]]:
        """All passes without gradients, then the scale head (with gradients) on each prediction."""
        return self.model(images, iters=None if self.use_backend else 0, grad="scale_head")

    def _loss(self, pred: Mapping[str, Any], batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict]:
        gt_metric = batch["depth"] * batch["scale"].view(-1, 1, 1, 1)
        target, ok, fallback = scale_head_targets(
            pred["depth"].detach(), gt_metric, batch["valid_mask"].to(torch.bool), self.align_resolution
        )
        metric = batch.get("metric")
        if metric is not None:
            ok = ok & metric.to(torch.bool).view(-1, 1)
        z = pred["median_z_log"][..., 0]
        if not bool(ok.any()):
            zero = 0.0 * z.sum()
            return zero, {"scale_l1": zero, "fallback_fraction": zero.detach()}
        err = (z - target).abs()[ok]
        loss = err.mean()
        return loss, {"scale_l1": loss.detach(), "fallback_fraction": fallback[ok].float().mean()}

    def compute_loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        preds = self(batch["images"])
        return self._loss(preds[-1], batch)

    def validation_predictions(self, batch: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
        preds = self(batch["images"])
        out = {"frontend": preds[0]}
        if len(preds) > 1:
            out["backend"] = preds[-1]
        return out

    def loss_of_predictions(self, preds, batch):
        last = preds["backend"] if "backend" in preds else preds["frontend"]
        return self._loss(last, batch)

    def export(self, path: str | Path) -> Path:
        """Write the whole AMB3R (released ``amb3r.pt`` layout) with the trained scale head."""
        return export_state_dict(self.model.state_dict(), path)


def export_state_dict(state_dict: Mapping[str, torch.Tensor], path: str | Path) -> Path:
    """Write a flat state dict as ``.safetensors`` or as ``{"model": state_dict}`` (``.pt`` / ``.pth``),
    atomically (a full disk leaves no half-written export under the final name)."""
    from amb3r.utils.files import atomic_open

    path = Path(path)
    sd = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    if path.suffix == ".safetensors":
        from safetensors.torch import save

        with atomic_open(path) as f:
            f.write(save(sd))
    elif path.suffix in (".pt", ".pth"):
        with atomic_open(path) as f:
            torch.save({"model": sd}, f)
    else:
        raise InputError(f"export: {path} must end in .safetensors, .pt or .pth")
    return path


def trained_parameter_names(module: nn.Module) -> Sequence[str]:
    """Names of the parameters with ``requires_grad`` (for reports and tests)."""
    return [n for n, p in module.named_parameters() if p.requires_grad]

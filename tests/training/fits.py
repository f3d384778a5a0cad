"""The fit procedures of the training tests, shared with ``benchmarks/fits.py`` (which measures their
ratios over seeds and thread counts: the tests' bounds sit well outside that spread).

Each returns the per-step history of one short optimisation of a tiny module on a fixed batch.
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch

from amb3r.training import BackendModule, FrontendModule, ScaleHeadModule
from amb3r.training.optim import build_optimizer
from training.tiny import load_batch, make_amb3r, make_vggt

FIT_HW = (42, 56)  # 3 x 4 patches: the back-end injects per patch, 2 x 2 patches leave it little room


def optimizer(module, lr: float, steps: int = 1000) -> torch.optim.Optimizer:
    cfg = {**module.optim_cfg, "lr": lr, "min_lr": lr, "warmup_steps": 0}
    opt, _ = build_optimizer(module, total_steps=steps, steps_per_epoch=steps, **cfg)
    return opt


def steps(module, batch: dict, n: int, lr: float = 1e-3) -> list[dict]:
    """``n`` optimiser steps at a constant ``lr``; the loss and its terms before each step."""
    module.train()
    opt = optimizer(module, lr)
    history = []
    for _ in range(n):
        loss, terms = module.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        history.append({"loss": float(loss.detach()), **{k: float(v.detach()) for k, v in terms.items()}})
    return history


def supervision_error(h: dict) -> float:
    """Objective without the confidence terms (which may be negative): camera, regression, gradients."""
    return h["camera"] + h["depth_reg"] + h["depth_grad"] + h["pointmap_reg"] + h["pointmap_grad"]


def window_means(values: list[float], windows: int = 5) -> list[float]:
    """Means of ``windows`` equal consecutive windows of ``values``."""
    n = len(values) // windows
    return [sum(values[i * n : (i + 1) * n]) / n for i in range(windows)]


def worst_later_window(values: list[float], windows: int = 5) -> float:
    """The highest mean of the windows after the first, over the first window's mean: < 1 when the fit
    never falls back to where it started (a diverging run ends above 1)."""
    w = window_means(values, windows)
    return max(w[1:]) / w[0]


def fit_ratio(values: list[float], tail: int = 10) -> float:
    """First value over the best of the last ``tail``: how many times lower the fit ends."""
    return values[0] / min(values[-tail:])


def fitted_frontend(val_shards: Path, seed: int = 0):
    """A tiny AMB3R whose front-end was first trained (150 steps) on a held-out batch, as a back-end is
    always trained behind a trained front-end: a random front-end's DPT heads hardly react to their
    tokens (random injections move their depth by ~0.3 %), so nothing behind them could be learnt."""
    model = make_amb3r(seed)
    other = load_batch(val_shards, hw=FIT_HW)
    steps(FrontendModule(model.frontend, optimizer={"lr": 2e-3, "weight_decay": 0.0}), other, 150, lr=2e-3)
    return model


def backend_module(model, lr: float) -> BackendModule:
    return BackendModule(copy.deepcopy(model), optimizer={"lr": lr, "weight_decay": 0.0},
                         frontend_precision=None, log_frontend_loss=False)  # fmt: skip


def reachable_target(fitted, train_shards: Path, seed: int = 5) -> tuple[dict, float]:
    """Ground truth made by the same frozen front-end with a random (non-zero) injection, which the
    zero-initialised back-end can represent. Returns the batch and how far the injection moves depth."""
    batch = load_batch(train_shards)
    teacher = copy.deepcopy(fitted).eval()
    gen = torch.Generator().manual_seed(seed)
    for block in [teacher.backend.zero_conv, *teacher.backend.zero_conv_layers]:
        block.conv2.weight.data = 0.3 * torch.randn(block.conv2.weight.shape, generator=gen)
    with torch.no_grad():
        front, target = teacher(batch["images"])  # front-end, then the injected decode
    moved = float((target["depth"] - front["depth"]).abs().mean() / front["depth"].abs().mean())
    batch = {
        **batch, "depth": target["depth"][..., 0], "world_points": target["world_points"],
        "extrinsics": target["extrinsic"], "intrinsics": target["intrinsic"], "pose": target["pose"],
        "valid_mask": torch.ones_like(batch["valid_mask"]),
    }  # fmt: skip
    return batch, moved


def backend_on_reachable_target(fitted, train_shards: Path, seed: int = 5) -> list[dict]:
    batch, _ = reachable_target(fitted, train_shards, seed)
    return steps(backend_module(fitted, 2e-3), batch, 200, lr=2e-3)


def backend_on_real_target(fitted, train_shards: Path) -> list[dict]:
    batch = load_batch(train_shards, hw=FIT_HW)
    return steps(backend_module(fitted, 1e-2), batch, 200, lr=1e-2)


def frontend_on_one_batch(batch: dict, seed: int = 0) -> list[dict]:
    module = FrontendModule(make_vggt(seed), optimizer={"lr": 2e-3, "weight_decay": 0.0})
    return steps(module, batch, 200, lr=2e-3)


def scale_head_on_one_batch(batch: dict, seed: int = 0) -> list[dict]:
    module = ScaleHeadModule(make_amb3r(seed), optimizer={"lr": 1e-3, "weight_decay": 0.0})
    return steps(module, batch, 100, lr=1e-3)

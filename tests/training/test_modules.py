"""The three LightningModules: what one step trains, what stays frozen, and that each overfits a batch."""

from __future__ import annotations

import pytest
import torch

from amb3r.errors import InputError
from amb3r.training import BackendModule, FrontendModule, ScaleHeadModule
from amb3r.training.optim import build_optimizer
from training import fits
from training.fits import steps as _steps
from training.tiny import make_amb3r, make_vggt


def _snapshot(module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def _check_step(module, batch, trained_prefix: str, must_change=lambda name: True) -> set[str]:
    """One step: parameters outside ``trained_prefix`` stay bit-identical without gradients; those inside
    are trainable, have gradients, and change where ``must_change(name)``. Returns the changed names."""
    before = _snapshot(module)
    _steps(module, batch, 1)
    params = dict(module.named_parameters())
    changed, trained = set(), 0
    for name, value in module.state_dict().items():
        if not torch.equal(before[name], value):
            changed.add(name)
        if name.startswith(trained_prefix):
            trained += 1
            if name in params:
                assert params[name].requires_grad and params[name].grad is not None, name
                if must_change(name):
                    assert name in changed, f"{name} should have been trained"
        else:
            assert name not in changed, f"{name} is frozen but changed"
            if name in params:
                assert not params[name].requires_grad and params[name].grad is None, name
    assert trained > 0
    return changed


def test_frontend_step_trains_every_parameter_but_the_unused_mask_token(batch) -> None:
    module = FrontendModule(make_vggt(), optimizer={"lr": 1e-3})
    params = dict(module.named_parameters())
    before = _snapshot(module)
    _steps(module, batch, 1)
    for name, p in params.items():
        changed = not torch.equal(before[name], p.detach())
        if name.endswith("mask_token"):
            assert not p.requires_grad and p.grad is None and not changed
        else:
            assert p.requires_grad and changed, f"{name} did not change"


def test_frontend_heads_only_step_keeps_the_aggregator_frozen(batch) -> None:
    module = FrontendModule(make_vggt(), optimizer={"lr": 1e-3, "weight_decay": 0.0}, trainable="heads")
    params = dict(module.named_parameters())
    before = _snapshot(module)
    _steps(module, batch, 1)
    heads = ("model.camera_head.", "model.depth_head.", "model.point_head.")
    for name, p in params.items():
        changed = not torch.equal(before[name], p.detach())
        if name.startswith(heads):
            assert p.requires_grad and changed, f"{name} did not change"
        else:
            assert not p.requires_grad and not changed, f"{name} changed"
    with pytest.raises(InputError, match="task.trainable"):
        FrontendModule(make_vggt(), trainable="aggregator")


def test_backend_steps_train_only_the_backend(batch) -> None:
    # no weight decay here: AdamW decays every parameter that has a gradient, even a zero one
    module = BackendModule(make_amb3r(), optimizer={"lr": 1e-3, "weight_decay": 0.0}, frontend_precision=None)
    module.train()
    assert not module.model.frontend.training and module.model.backend.training
    # the zero convs' output layers start at 0: the first step moves exactly those (everything behind
    # them gets a zero gradient) ...
    changed = _check_step(module, batch, "model.backend.", must_change=lambda n: ".conv2." in n)
    assert all(".conv2." in n for n in changed)
    # ... and from the second step on the gradient flows through them into the layers behind
    loss, _ = module.compute_loss(batch)
    module.zero_grad(set_to_none=True)
    loss.backward()
    for name, p in module.named_parameters():
        if name.startswith("model.backend."):
            assert p.grad is not None, name
            if ".conv1." in name or name.startswith("model.backend.downsample."):
                assert p.grad.abs().max() > 0, name
        else:
            assert p.grad is None, name


def test_scale_head_step_trains_only_the_scale_head(batch) -> None:
    module = ScaleHeadModule(make_amb3r(), optimizer={"lr": 1e-3})
    module.train()
    assert not module.model.frontend.training and not module.model.backend.training
    _check_step(module, batch, "model.front_end.metric_scale_projector.")


# Fit bounds. A fit's ratio (first error / best of the last 10) is deterministic on one machine but moves
# with the CPU's floating-point kernels, and a lot: on one 2-core x86-64 machine the reachable-target fit
# gave 2.9-11.8x over seeds and thread counts (one seed: 5.0x at 1 thread, 2.9x at 2), the real-target
# fit 1.4-3.7x (its depth term 2.3-4.2x). `benchmarks/fits.py` measures each ratio over seeds and thread
# counts (which change reduction orders as another CPU's kernels do); every bound below sits at least
# 1.3x below the smallest ratio measured there, most near half of it (table in the benchmark's
# docstring). The reachable-target fit must also not fall back: no later fifth of the run may average
# above the first fifth (measured: at most 0.66x). Monotone fifths were required once; a 35 % bump in the
# fourth fifth of a fit that ended 4.4x lower failed that on a new machine.


@pytest.fixture(autouse=True)
def _deterministic():
    """Deterministic kernels where torch has them (warn elsewhere): the fits depend only on the CPU."""
    before = torch.are_deterministic_algorithms_enabled()
    warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    yield
    torch.use_deterministic_algorithms(before, warn_only=warn)


def _assert_fits(values: list[float], bound: float, what: str, steady: bool = False) -> None:
    if steady:
        worst = fits.worst_later_window(values)
        assert worst < 1.0, f"{what} falls back to its start (a later fifth at {worst:.2f}x the first)"
    ratio, last = fits.fit_ratio(values), min(values[-10:])
    assert ratio > bound, f"{what} {values[0]:.4f} -> {last:.4f} ({ratio:.2f}x, needs > {bound}x)"


def test_frontend_overfits_one_batch(batch) -> None:
    h = fits.frontend_on_one_batch(batch)
    _assert_fits([fits.supervision_error(x) for x in h], 5.0, "supervision error")


@pytest.fixture(scope="module")
def fitted_frontend(shards):
    return fits.fitted_frontend(shards["val"])


def test_backend_overfits_a_target_it_can_reach(fitted_frontend, shards) -> None:
    """Ground truth made by the same frozen front-end with a random (non-zero) injection, which the
    zero-initialised back-end can represent: its supervision error must fall, never back to its start,
    and end > 1.5x lower in 200 steps (the camera term keeps a floor: only the teacher's last camera-head
    iteration is the target; the ratios measured over seeds and threads are in benchmarks/fits.py)."""
    _, moved = fits.reachable_target(fitted_frontend, shards["train"])
    assert moved > 0.03, f"the teacher's injection moves depth by only {moved:.3%}"
    h = fits.backend_on_reachable_target(fitted_frontend, shards["train"])
    _assert_fits([fits.supervision_error(x) for x in h], 1.5, "supervision error", steady=True)


def test_backend_reduces_a_trained_frontends_error(fitted_frontend, shards) -> None:
    """On real ground truth the back-end corrects the frozen front-end only as far as its frozen heads
    let it (the camera head's earlier iterations and the heads' fine detail stay out of reach): the
    depth term must end > 1.5x lower in 200 steps and the supervision error (with the camera's floor)
    lower than it started (> 1.05x)."""
    h = fits.backend_on_real_target(fitted_frontend, shards["train"])
    _assert_fits([fits.supervision_error(x) for x in h], 1.05, "supervision error")
    _assert_fits([x["depth_reg"] for x in h], 1.5, "depth term")


def test_scale_head_overfits_one_batch(batch) -> None:
    h = fits.scale_head_on_one_batch(batch)
    _assert_fits([x["loss"] for x in h], 4.0, "scale L1")


def test_backend_module_needs_a_backend() -> None:
    from amb3r.errors import InputError

    with pytest.raises(InputError, match="back-end"):
        BackendModule(make_amb3r(backend=False))


def test_injection_lr_scale_gives_the_zero_convs_their_own_lr() -> None:
    module = BackendModule(make_amb3r(), frontend_precision=None)
    cfg = {"lr": 1e-3, "min_lr": 1e-5, "warmup_steps": 0}
    plain, _ = build_optimizer(module, total_steps=10, steps_per_epoch=10, **cfg)
    assert {g["lr"] for g in plain.param_groups} == {1e-3}
    opt, sched = build_optimizer(module, total_steps=10, steps_per_epoch=10, injection_lr_scale=10.0, **cfg)
    names = {id(p): n for n, p in module.named_parameters()}
    for g in opt.param_groups:
        inj = {("zero_conv" in names[id(p)] or "gate_scale" in names[id(p)]) for p in g["params"]}
        assert len(inj) == 1  # a group is all injection or none
        assert g["lr"] == pytest.approx(1e-2 if inj.pop() else 1e-3)
    ids = lambda o: sorted(id(p) for g in o.param_groups for p in g["params"])  # noqa: E731
    assert ids(opt) == ids(plain)  # the same parameters, only split differently
    opt.step()
    sched.step()  # the schedule scales every group alike
    lrs = sorted(g["lr"] for g in opt.param_groups)
    assert lrs[-1] / lrs[0] == pytest.approx(10.0)


def test_hyperparameters_are_the_task_arguments_without_the_model() -> None:
    module = ScaleHeadModule(make_amb3r(), loss={"align_resolution": 32}, use_backend=False)
    hp = dict(module.hparams)
    assert "model" not in hp and hp["name"] == "scale_head" and hp["use_backend"] is False
    assert hp["loss"] == {"align_resolution": 32} and module.align_resolution == 32
    back = BackendModule(make_amb3r(), iters=2, frontend_precision=None)
    assert back.hparams["iters"] == 2 and back.hparams["frontend_precision"] is None
    assert back.hparams["loss"] is None and back.loss_cfg == {}

"""Behaviour of the front-end beyond the fixture: frame ordering, batch independence, input contract,
the injection interface, head chunking and activation checkpointing (tiny sizes, CPU)."""

from __future__ import annotations

import pytest
import torch

from amb3r.models import VGGT

PER_FRAME = [
    "pose_enc",
    "depth",
    "depth_conf",
    "world_points",
    "world_points_conf",
    "extrinsic",
    "intrinsic",
    "pose",
    "world_points_from_depth",
    "depth_feat",
]
H, W = 56, 70


def _images(b: int, s: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, s, 3, H, W, generator=g)


@pytest.mark.parametrize("variant", ["conv", "dinov2"])
def test_first_frame_defines_the_frame_permuting_others_permutes_outputs(tiny_model, close, variant):
    model = tiny_model(variant)
    images = _images(1, 4)
    perm = torch.tensor([0, 3, 1, 2])  # frame 0 stays first
    with torch.no_grad():
        ref = model(images)
        got = model(images[:, perm])
    for key in PER_FRAME:
        assert close(got[key], ref[key][:, perm]) <= 1e-4, key
    for it, (g, r) in enumerate(zip(got["pose_enc_list"], ref["pose_enc_list"])):
        assert close(g, r[:, perm]) <= 1e-4, it


def test_swapping_the_first_frame_changes_the_result(tiny_model, close):
    """Frame 0 is special (its own camera / register tokens), so moving it is not a permutation."""
    model = tiny_model("conv")
    images = _images(1, 3)
    perm = torch.tensor([1, 0, 2])
    with torch.no_grad():
        ref, got = model(images), model(images[:, perm])
    assert close(got["pose_enc"], ref["pose_enc"][:, perm]) > 1e-3


def test_batch_elements_are_independent(tiny_model, close):
    model = tiny_model("dinov2")
    images = _images(2, 3)
    with torch.no_grad():
        both = model(images)
        singles = [model(images[i : i + 1]) for i in range(2)]
    for key in PER_FRAME:
        for i in range(2):
            assert close(both[key][i : i + 1], singles[i][key]) <= 1e-4, (key, i)


def test_four_dimensional_input_is_one_sequence(tiny_model, close):
    model = tiny_model("conv")
    images = _images(1, 2)
    with torch.no_grad():
        a, b = model(images[0]), model(images)
    assert a["depth"].shape == (1, 2, H, W, 1)
    assert close(a["world_points"], b["world_points"]) == 0.0


@pytest.mark.parametrize(
    "shape,match",
    [
        ((1, 2, 4, H, W), "shape"),
        ((2, 4, H, W), "shape"),
        ((1, 2, 3, 50, W), "multiples"),
        ((1, 2, 3, H, 64), "multiples"),
    ],
)
def test_bad_shapes_are_value_errors_naming_the_shape(tiny_model, shape, match):
    with pytest.raises(ValueError, match=match) as info:
        tiny_model("conv")(torch.rand(shape))
    assert str(tuple(shape)).replace(" ", "") in str(info.value).replace(" ", "")


@pytest.mark.parametrize("low,high", [(-1.0, 1.0), (0.0, 255.0)])
def test_values_outside_unit_range_are_value_errors(tiny_model, low, high):
    images = low + (high - low) * _images(1, 2)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        tiny_model("conv")(images)


def test_integer_images_are_refused(tiny_model):
    with pytest.raises(ValueError, match="floating"):
        tiny_model("conv")((_images(1, 2) * 255).to(torch.uint8))


# ------------------------------------------------------------------------------------------ injection
@pytest.fixture(scope="module")
def encoded(tiny_model):
    model = tiny_model("dinov2")
    images = _images(1, 3, seed=1)
    with torch.no_grad():
        enc = model.encode(images)
    return model, images, enc


def test_zero_injections_reproduce_the_plain_decode(encoded, close):
    model, images, enc = encoded
    tokens = enc["patch_tokens"]
    n = 2 * model.aggregator.depth
    with torch.no_grad():
        plain = model.heads(model.decode(tokens, images.shape[-2:]), images.shape[-2:])
        zero = model.heads(
            model.decode(
                tokens,
                images.shape[-2:],
                pre_injection=torch.zeros_like(tokens),
                block_injections=[torch.zeros_like(tokens)] * n,
            ),
            images.shape[-2:],
        )
    for key in PER_FRAME:
        assert close(zero[key], plain[key]) == 0.0, key


def test_injection_indices_frame_2i_global_2i_plus_1(encoded, close):
    """A function of the index and a list give the same result; each index lands on its own block."""
    model, images, enc = encoded
    tokens = enc["patch_tokens"]
    n = 2 * model.aggregator.depth
    g = torch.Generator().manual_seed(3)
    terms = [0.1 * torch.randn(tokens.shape, generator=g) for _ in range(n)]
    calls = []

    def fn(i: int) -> torch.Tensor:
        calls.append(i)
        return terms[i]

    with torch.no_grad():
        as_list = model.decode(tokens, images.shape[-2:], block_injections=terms, keep_layers=None)
        as_fn = model.decode(tokens, images.shape[-2:], block_injections=fn, keep_layers=None)
        # only the term of global block 0 (index 1): frame block 0's output is the same as without it
        only_g0 = model.decode(
            tokens,
            images.shape[-2:],
            keep_layers=None,
            block_injections=[terms[i] if i == 1 else None for i in range(n)],
        )
        plain = model.decode(tokens, images.shape[-2:], keep_layers=None)
    assert calls == list(range(n))  # frame 0, global 0, frame 1, global 1, ...
    for a, b in zip(as_list["aggregated_tokens_list"], as_fn["aggregated_tokens_list"]):
        assert close(a, b) == 0.0
    c = tokens.shape[-1]
    ps = model.aggregator.patch_start_idx
    first_plain, first_g0 = plain["aggregated_tokens_list"][0], only_g0["aggregated_tokens_list"][0]
    # camera/register slots of frame block 0 untouched; its patch slots carry the injection (reference)
    assert close(first_g0[..., :ps, :c], first_plain[..., :ps, :c]) == 0.0
    assert close(first_g0[..., ps:, :c], first_plain[..., ps:, :c] + terms[1]) <= 1e-6
    assert close(first_g0[..., c:], first_plain[..., c:]) > 1e-4  # the global block saw it


def test_wrong_number_of_block_injections_is_an_error(encoded):
    model, images, enc = encoded
    with pytest.raises(ValueError, match="2 \\* depth"):
        model.decode(enc["patch_tokens"], images.shape[-2:], block_injections=[None] * 3)


def test_decode_keeps_only_the_layers_the_heads_read(close):
    model = VGGT(
        aggregator={"embed_dim": 32, "depth": 6, "num_heads": 2, "patch_embed": "conv", "img_size": 28},
        camera_head={"num_heads": 2, "trunk_depth": 1},
        point_head={"features": 16, "out_channels": [8, 8, 16, 16], "intermediate_layer_idx": [0, 1, 2, 5]},
        depth_head={"features": 16, "out_channels": [8, 8, 16, 16], "intermediate_layer_idx": [0, 2, 3, 5]},
    ).eval()
    images = _images(1, 2)
    with torch.no_grad():
        enc = model.encode(images)
        lean = model.decode(enc["patch_tokens"], images.shape[-2:])
        full = model.decode(enc["patch_tokens"], images.shape[-2:], keep_layers=None)
        a, b = model.heads(lean, images.shape[-2:]), model.heads(full, images.shape[-2:])
    assert model.kept_layers() == [0, 1, 2, 3, 5]
    assert [t is None for t in lean["aggregated_tokens_list"]] == [False, False, False, False, True, False]
    assert all(t is not None for t in full["aggregated_tokens_list"])
    assert a["depth"].shape == (1, 2, H, W, 1)
    for key in PER_FRAME:
        assert close(a[key], b[key]) == 0.0, key


# ------------------------------------------------------------------------------------------ memory options
def test_heads_in_frame_chunks_equal_all_at_once(tiny_model, tiny_kwargs, close):
    model = tiny_model("conv")
    chunked = VGGT(**tiny_kwargs("conv"), frames_chunk_size=2).eval()
    chunked.load_state_dict(model.state_dict())
    images = _images(1, 5)
    model.frames_chunk_size = None
    try:
        with torch.no_grad():
            a, b = model(images), chunked(images)
    finally:
        model.frames_chunk_size = 8
    for key in PER_FRAME:
        assert close(a[key], b[key]) <= 1e-5, key


def test_activation_checkpointing_gives_the_same_gradients(tiny_kwargs, close):
    torch.manual_seed(0)
    plain = VGGT(**tiny_kwargs("dinov2")).train()
    ckpt = VGGT(**tiny_kwargs("dinov2"), activation_checkpointing=True).train()
    ckpt.load_state_dict(plain.state_dict())
    images = _images(1, 2)
    grads = []
    for model in (plain, ckpt):
        out = model(images)
        loss = out["depth"].mean() + out["world_points"].abs().mean() + out["pose_enc_list"][0].pow(2).sum()
        model.zero_grad()
        loss.backward()
        grads.append({k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and len(grads[0]) > 100
    for key in grads[0]:
        assert close(grads[1][key], grads[0][key]) <= 1e-5, key


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (bf16 autocast of the aggregator)")
def test_bf16_autocast_on_cuda_keeps_heads_in_float32(tiny_model, close):
    model = tiny_model("dinov2")
    images = _images(1, 3)
    with torch.no_grad():
        ref = model(images)
        gpu = model.cuda()
        try:
            out = gpu(images.cuda(), return_tokens=True)
        finally:
            model.cpu()
    assert out["depth"].dtype == torch.float32 and out["pose_enc"].dtype == torch.float32
    assert close(out["depth"].cpu(), ref["depth"]) <= 5e-2


def test_cpu_autocast_is_opt_in_and_keeps_heads_in_float32(tiny_model, tiny_kwargs, close):
    """``autocast_cpu``: the aggregator under CPU bf16 autocast, the heads in float32 (the reference's GPU
    precision plan); off (the default) the CPU ignores ``autocast_dtype`` and computes float32 exactly."""
    reference = tiny_model("dinov2")
    kwargs = {**tiny_kwargs("dinov2"), "autocast_dtype": "bfloat16"}
    images = _images(1, 3)
    block_dtypes: list[torch.dtype] = []
    outs = {}
    for on in (False, True):
        model = VGGT(**kwargs, autocast_cpu=on).eval()
        model.load_state_dict(reference.state_dict())
        hook = model.aggregator.frame_blocks[0].attn.qkv.register_forward_hook(
            lambda _m, _i, out: block_dtypes.append(out.dtype)
        )
        with torch.no_grad():
            outs[on] = model(images)
        hook.remove()
    with torch.no_grad():
        ref = reference(images)
    assert block_dtypes == [torch.float32, torch.bfloat16]
    for key in ("depth", "world_points", "pose_enc"):
        assert torch.equal(outs[False][key], ref[key]), key
        assert outs[True][key].dtype == torch.float32, key
        assert not torch.equal(outs[True][key], ref[key]), key
    assert close(outs[True]["depth"], ref["depth"]) < 5e-2
    assert close(outs[True]["pose_enc"], ref["pose_enc"]) < 5e-2


def test_aggregator_cast_to_bf16_runs_with_float32_heads(tiny_model, tiny_kwargs, close):
    """AMB3R casts the aggregator's weights to bf16 (prepare('bf16')); the heads stay float32."""
    reference = tiny_model("dinov2")
    model = VGGT(**tiny_kwargs("dinov2")).eval()
    model.load_state_dict(reference.state_dict())
    model.aggregator.to(torch.bfloat16)
    images = _images(1, 2)
    with torch.no_grad():
        ref, out = reference(images), model(images)
    assert out["depth"].dtype == torch.float32 and out["world_points"].dtype == torch.float32
    assert close(out["depth"], ref["depth"]) < 0.1
    assert close(out["pose_enc"], ref["pose_enc"]) < 0.1


def test_reference_call_styles(tiny_model, tiny_kwargs, close):
    """`aggregator(images)`, `head(tokens, images=..., patch_start_idx=...)` as the reference calls them."""
    model = tiny_model("conv")
    images = _images(1, 2)
    with torch.no_grad():
        tokens, ps = model.aggregator(images)
        depth, conf, feat = model.depth_head(tokens, images=images, patch_start_idx=ps)
        pred = model(images)
    assert ps == 5 and len(tokens) == model.aggregator.depth
    assert close(depth, pred["depth"]) == 0.0 and close(feat, pred["depth_feat"]) == 0.0
    no_feat = VGGT(**tiny_kwargs("conv"), return_depth_feat=False, track_head=None)
    assert not no_feat.depth_head.return_feat


def test_camera_iterations_are_stop_gradient(tiny_kwargs):
    """As the reference: the last iteration's output does not back-propagate into earlier iterations
    (here: into the empty pose token, which only the first iteration reads), the first one does."""
    model = VGGT(**tiny_kwargs("conv")).train()
    images = _images(1, 2)
    out = model(images)
    token = model.camera_head.empty_pose_tokens
    (g_last,) = torch.autograd.grad(
        out["pose_enc_list"][-1].sum(), token, retain_graph=True, allow_unused=True
    )
    (g_first,) = torch.autograd.grad(out["pose_enc_list"][0].sum(), token, allow_unused=True)
    assert g_last is None or float(g_last.abs().max()) == 0.0
    assert g_first is not None and float(g_first.abs().max()) > 0.0


def test_injection_index_follows_the_block_not_the_call_order():
    """With aa_block_size 2 the blocks run frame 0, frame 1, global 0, global 1: indices 0, 2, 1, 3."""
    model = VGGT(
        aggregator={
            "embed_dim": 32,
            "depth": 4,
            "num_heads": 2,
            "patch_embed": "conv",
            "img_size": 28,
            "aa_block_size": 2,
        },
        camera_head={"num_heads": 2, "trunk_depth": 1},
        point_head={"features": 16, "out_channels": [8, 8, 16, 16], "intermediate_layer_idx": [0, 1, 2, 3]},
        depth_head={"features": 16, "out_channels": [8, 8, 16, 16], "intermediate_layer_idx": [0, 1, 2, 3]},
    ).eval()
    images = _images(1, 2)
    calls = []
    with torch.no_grad():
        tokens = model.encode(images)["patch_tokens"]
        dec = model.decode(tokens, images.shape[-2:], block_injections=lambda i: calls.append(i))
        out = model.heads(dec, images.shape[-2:])
    assert calls == [0, 2, 1, 3, 4, 6, 5, 7]
    assert len(dec["aggregated_tokens_list"]) == 4 and out["depth"].shape == (1, 2, H, W, 1)

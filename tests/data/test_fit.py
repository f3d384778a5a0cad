"""Frames stored for their training buckets (``fit=``): read at the bucket that needs the largest scale,
the same pixels as reading the original; every bucket read without enlarging; writers and converters."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

from amb3r.data import PAPER_RESOLUTIONS, SampleConfig, build_sample
from amb3r.data.shards import Chunk, fit_chunk, iter_shard, read_index
from amb3r.data.transforms import centre_crop, crop_resize_to, fit_frame, fit_to_bucket
from data_prep.synthetic import write_synthetic_shards


def _frame(w=640, h=480, cx=None, cy=None, seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 9.0, (h, w)).astype(np.float32)
    mask = rng.random((h, w)) > 0.1
    cx = (w - 1) / 2 + 3.3 if cx is None else cx  # off-centre: the centred crop cuts a few columns
    cy = (h - 1) / 2 - 2.1 if cy is None else cy
    K = np.array([[500.0, 0, cx], [0, 505.0, cy], [0, 0, 1]])
    return rgb, depth, mask, K


def _needed_scale(depth, W, H):
    h, w = depth.shape
    return max(W / w, H / h)


def test_fit_is_a_crop_at_the_binding_bucket_and_never_enlarges_at_the_others():
    rgb, depth, mask, K = _frame()
    r, d, m, K2 = fit_frame(rgb, depth, mask, K, PAPER_RESOLUTIONS)
    assert d.shape[1] < depth.shape[1] and r.shape[:2] == d.shape == m.shape  # smaller than the original
    # 640x480 (4:3): 518x392 needs the largest scale; read there, exactly the original's pixels and K
    direct = crop_resize_to(rgb, depth, mask, K, 518, 392)
    fitted = crop_resize_to(r, d, m, K2, 518, 392, centred=True)
    for a, b in zip(direct[:3], fitted[:3], strict=True):
        assert np.array_equal(a, b)
    assert np.allclose(direct[3], fitted[3], rtol=0, atol=1e-9)
    for W, H in PAPER_RESOLUTIONS:  # every bucket: the stored frame is at least as large as it needs
        assert _needed_scale(d, W, H) <= 1 + 1e-6
        out = crop_resize_to(r, d, m, K2, W, H, centred=True)
        assert out[0].shape == (H, W, 3) and out[1].shape == (H, W)
        ref = crop_resize_to(rgb, depth, mask, K, W, H)[3]
        assert np.allclose(out[3], ref, rtol=0.02)  # the same camera up to the rounding of sizes


def test_fit_never_enlarges_a_small_frame():
    rgb, depth, mask, K = _frame(200, 150)
    r, d, m, K2 = fit_frame(rgb, depth, mask, K, [(518, 392)])
    c = centre_crop(rgb, depth, mask, K)
    assert np.array_equal(r, c[0]) and np.array_equal(d, c[1]) and np.allclose(K2, c[3])


def test_fit_keeps_room_for_both_orientations_of_a_portrait_frame():
    rgb, depth, mask, K = _frame(960, 1280)
    r, d, m, K2 = fit_frame(rgb, depth, mask, K, [(518, 392)])
    assert d.shape[0] < 0.6 * depth.shape[0]  # the unturned fit's scale (0.54), not the turned one's (0.41)
    # turned (rotate_portrait, the reference) or not, the read needs no enlarging
    assert _needed_scale(d, 392, 518) <= 1 + 1e-6 and _needed_scale(d, 518, 392) <= 1 + 1e-6
    for rng in (np.random.default_rng(0), None):
        out = fit_to_bucket(r, d, m, K2, 518, 392, rng, centred=True)
        assert out[1].shape == (392, 518)


def test_fit_chunk_leaves_out_a_frame_without_centred_crop_and_records_the_buckets():
    good, bad = _frame(64, 48, seed=1), _frame(64, 48, cx=2.0, seed=2)  # bad: principal point at the border
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.0, 1.0, 2.0]
    ch = Chunk("d", "s", "indoor", [7, 8, 9], [good[0], bad[0], good[0]], [good[1], bad[1], good[1]],
               np.stack([good[3], bad[3], good[3]]), poses, mask=[good[2], bad[2], good[2]],
               timestamps=[0.0, 0.1, 0.2])  # fmt: skip
    out = fit_chunk(ch, [(28, 21)])
    assert out.extra["fit"] == [[28, 21]] and out.frame_ids == [7, 9] and out.timestamps == [0.0, 0.2]
    assert np.array_equal(out.poses[:, 0, 3], [0.0, 2.0]) and len(out.intrinsics) == 2
    assert out.depth[0].shape == (21, 28) and out.mask is not None and out.mask[1].shape == (21, 28)
    only_bad = Chunk("d", "s", "indoor", [0], [bad[0]], [bad[1]], bad[3][None], poses[:1])
    assert fit_chunk(only_bad, [(28, 21)]) is None


def test_synthetic_shards_fitted_give_the_same_samples(tmp_path):
    kw = dict(scenes=1, seed=3, frames=6, width=112, height=84, chunk=6, scenes_per_shard=1, workers=1,
              image_format="png")  # fmt: skip
    write_synthetic_shards(tmp_path / "full", **kw)
    write_synthetic_shards(tmp_path / "fit", fit=[(56, 42), (56, 28)], **kw)
    (full,) = [c for s in read_index(tmp_path / "full")["shards"] for c in iter_shard(s["url"])]
    (fit,) = [c for s in read_index(tmp_path / "fit")["shards"] for c in iter_shard(s["url"])]
    assert fit.meta["fit"] == [[56, 42], [56, 28]] and fit.depth(0).shape == (42, 56)
    assert full.depth(0).shape == (84, 112) and "fit" not in full.meta
    done = json.loads(next((tmp_path / "fit").glob("*.done.json")).read_text())
    assert done["fit"] == [[56, 42], [56, 28]]
    cfg = SampleConfig(k_nearest=6)
    a = build_sample(full, 3, (56, 42), np.random.default_rng(0), cfg)
    b = build_sample(fit, 3, (56, 42), np.random.default_rng(0), cfg)
    for k in ("images", "depth", "world_points", "valid_mask", "intrinsics", "pose"):
        assert np.allclose(a[k].numpy(), b[k].numpy(), rtol=0, atol=1e-6), k
    c = build_sample(fit, 3, (56, 28), np.random.default_rng(0), cfg)  # the other bucket: resampled
    assert c["images"].shape == (3, 3, 28, 56)


@pytest.mark.parametrize(
    ("args", "ok"),
    [(["fit=[[20,15]]"], True), (["fit=paper", "depth_format=npy16"], True), (["fit=[[20]]"], False),
     (["fit=big"], False), (["depth_format=exr"], False)],
)  # fmt: skip
def test_converter_fit_and_depth_format_options(tmp_path, args, ok):
    from data_prep.synthetic import build_sequence, write_sequence

    spec = build_sequence("walk", 4, seed=1, width=40, height=30)
    write_sequence(spec, tmp_path / "raw" / "seq", workers=1)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "data_prep.tum", f"src={tmp_path / 'raw'}", f"out={out}", "workers=1", *args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if not ok:
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
        (line,) = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
        assert args[0].split("=")[0] in line and not out.exists()
        return
    assert p.returncode == 0, p.stderr
    (c,) = [c for s in read_index(out)["shards"] for c in iter_shard(s["url"])]
    if "fit=paper" in args:  # 40x30, smaller than every paper bucket: only its centred crop (never enlarged)
        h, w = c.depth(0).shape
        assert 29 <= h <= 30 and 39 <= w <= 40 and c.meta["fit"][0] == [518, 392]
        assert c.meta["depth_format"] == "npy16" and c.depth(0).dtype == np.float32
    else:
        assert c.depth(0).shape == (15, 20) and c.meta["fit"] == [[20, 15]]
        assert c.meta["depth_format"] == "png16"


def test_reading_fitted_frames_above_their_buckets_warns_once(tmp_path):
    """Shards stored for 56x42 read at 112x84 are upsampled: one warning naming the folder and sizes (not
    one per frame); read at a bucket they were stored for, or smaller, nothing is said."""
    from amb3r.data import views

    kw = dict(scenes=1, seed=3, frames=6, width=112, height=84, chunk=6, scenes_per_shard=1, workers=1,
              image_format="png")  # fmt: skip
    write_synthetic_shards(tmp_path / "fit", fit=[(56, 42)], **kw)
    (fit,) = [c for s in read_index(tmp_path / "fit")["shards"] for c in iter_shard(s["url"])]
    views._UPSAMPLED.clear()
    cfg = SampleConfig(k_nearest=6)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        build_sample(fit, 3, (56, 42), np.random.default_rng(0), cfg)
        build_sample(fit, 3, (42, 28), np.random.default_rng(0), cfg)
        assert not caught
        for seed in range(2):
            build_sample(fit, 3, (112, 84), np.random.default_rng(seed), cfg)
    (w,) = caught
    assert "fit" in str(w.message) and "56x42" in str(w.message) and "112x84" in str(w.message)
    assert str(tmp_path / "fit") in str(w.message)

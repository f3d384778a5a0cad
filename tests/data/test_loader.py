"""Loading: rank/worker split, mixing, view sampling, crops keep geometry, normalisation, DataModule."""

from __future__ import annotations

import copy
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from amb3r.data import EpochLoader, ShardTrainingSet, Source, build_sample, sample_views
from amb3r.data.shards import iter_shard, read_index
from amb3r.data.stream import MixedStream, consumer_chunks
from amb3r.data.transforms import crop, crop_resize_to, depth_to_world_points, normalize_gt
from data_prep.synthetic import write_synthetic_shards


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("syn")
    # 8 scenes x 2 chunks of 4 frames, 4 shards of 4 samples; PNG so that pixels are exact
    write_synthetic_shards(
        out,
        scenes=8,
        seed=0,
        frames=8,
        width=48,
        height=36,
        chunk=4,
        scenes_per_shard=2,
        workers=1,
        image_format="png",
    )
    return out


def _keys(ds: ShardTrainingSet, workers: int) -> list[str]:
    return [k for b in EpochLoader(ds, num_workers=workers) for k in b["key"]]


def test_two_ranks_two_workers_read_disjoint_samples(shards):
    n = read_index(shards)["num_samples"]
    assert n == 16
    seen = []
    for rank in (0, 1):
        ds = ShardTrainingSet(
            [Source("syn", path=str(shards))],
            samples_per_epoch=n,
            batch_size=2,
            views=(2, 2),
            resolutions=[(28, 28)],
            shuffle_buffer=3,
            seed=1,
            rank=rank,
            world_size=2,
        )
        assert len(ds) == 4  # batches per rank
        seen.append(_keys(ds, workers=2))
    assert len(seen[0]) == len(seen[1]) == n // 2
    assert not set(seen[0]) & set(seen[1])
    assert len(set(seen[0] + seen[1])) == n  # one epoch = every sample once


@pytest.mark.parametrize("n_shards_used", [1, 4])
def test_consumers_partition_each_pass(shards, n_shards_used):
    # with fewer shards than consumers the split is per sample, else per shard: disjoint either way
    urls = [s["url"] for s in read_index(shards)["shards"]][:n_shards_used]
    total = sum(1 for u in urls for _ in iter_shard(u))
    parts = [
        [c.key for c in consumer_chunks(urls, k, 4, 0, 0, 1, np.random.default_rng(k), max_passes=1)]
        for k in range(4)
    ]
    flat = [k for p in parts for k in p]
    assert len(flat) == len(set(flat)) == total


def test_epochs_reshuffle_and_have_fixed_length(shards):
    ds = ShardTrainingSet(
        [Source("syn", path=str(shards))],
        samples_per_epoch=6,
        batch_size=1,
        views=(2, 2),
        resolutions=[(28, 28)],
        shuffle_buffer=4,
        seed=0,
        rank=0,
        world_size=1,
    )
    loader = EpochLoader(ds, num_workers=0)
    e0, e1 = [k for b in loader for k in b["key"]], [k for b in loader for k in b["key"]]
    assert len(e0) == len(e1) == 6 and e0 != e1


def test_mixer_proportions_match_weights(shards, tmp_path):
    urls = [s["url"] for s in read_index(shards)["shards"]]
    sources = [
        Source("a", urls=urls[:2], weight=3.0),
        Source("b", urls=urls[2:], weight=1.0),
        Source("c", urls=urls[:1], weight=0.0),
    ]
    mix = MixedStream(sources, consumer=0, n_consumers=1, seed=0, epoch=0, shuffle_buffer=1)
    draws = np.array([mix.next()[0] for _ in range(2000)])
    frac = np.bincount(draws, minlength=3) / len(draws)
    assert abs(frac[0] - 0.75) < 0.03 and abs(frac[1] - 0.25) < 0.03 and frac[2] == 0


def test_view_sampling_by_pose_distance():
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4), (20, 1, 1))
    poses[:, 0, 3] = np.arange(20) * 0.1  # cameras on a line
    for _ in range(20):
        idx = sample_views(poses, 4, rng, k_nearest=3)
        assert len(idx) == 4 and len(set(idx)) == 4
        ref = idx[0]
        assert all(abs(i - ref) <= 3 for i in idx[1:])  # the 3 nearest lie within 3 steps on the line
    poses[5] = np.nan  # non-finite poses are never picked
    assert all(5 not in sample_views(poses, 6, rng) for _ in range(10))


def test_crop_is_exact_and_resize_updates_intrinsics_exactly(shards, reprojection_agreement):
    chunk = next(iter_shard(read_index(shards)["shards"][0]["url"]))
    a, b = 0, 2
    da, db = chunk.depth(a), chunk.depth(b)
    Ka, Kb = chunk.intrinsics[a], chunk.intrinsics[b]
    pa, pb = chunk.poses[a], chunk.poses[b]
    frac0, n0 = reprojection_agreement(da, Ka, pa, db, Kb, pb)
    assert n0 > 100 and frac0 > 0.97
    # crop: exact
    _, dca, _, Kca = crop(chunk.rgb(a), da, None, Ka, 5, 3, 30, 25)
    _, dcb, _, Kcb = crop(chunk.rgb(b), db, None, Kb, 9, 1, 33, 30)
    frac, n = reprojection_agreement(dca, Kca, pa, dcb, Kcb, pb)
    assert n > 50 and frac > 0.97
    # crop + resize: intrinsics map a 3-D point to where its pixel went (resize at half-pixel centres)
    rgb2, d2, _, K2 = crop_resize_to(chunk.rgb(a), da, None, Ka, 28, 14)
    assert d2.shape == (14, 28) and rgb2.shape == (14, 28, 3)
    # the new K maps each target pixel onto the source surface it was resampled from (same camera); depth
    # is resampled by nearest neighbour (up to half a source pixel off), so agreement is best, not perfect,
    # at the right K: shifting the principal point by one pixel either way is clearly worse (horizontally;
    # this room's walls are vertical, so depth alone barely sees a vertical shift)
    frac, n = reprojection_agreement(d2, K2, pa, da, Ka, pa, rel_tol=0.02)
    assert n > 100 and frac > 0.8
    for shift in (-1.0, 1.0):
        wrong = K2.copy()
        wrong[0, 2] += shift
        assert reprojection_agreement(d2, wrong, pa, da, Ka, pa, rel_tol=0.02)[0] < frac - 0.1
    # and the resized depth (nearest) still agrees in 3-D with another view, away from edges
    _, d2b, _, K2b = crop_resize_to(chunk.rgb(b), db, None, Kb, 28, 14)
    frac, n = reprojection_agreement(d2, K2, pa, d2b, K2b, pb, rel_tol=0.03)
    assert n > 20 and frac > 0.85


def test_training_sample_is_consistent_and_normalised(shards, reprojection_agreement):
    chunk = next(iter_shard(read_index(shards)["shards"][0]["url"]))
    s = build_sample(chunk, 3, (42, 28), np.random.default_rng(0))
    S = 3
    assert s["images"].shape == (S, 3, 28, 42) and 0 <= s["images"].min() and s["images"].max() <= 1
    assert s["extrinsics"].shape == (S, 3, 4) and s["world_points"].shape == (S, 28, 42, 3)
    # frame 0 is the reference: identity camera; points of frame 0 are its own camera points
    assert torch.allclose(s["extrinsics"][0], torch.eye(4)[:3], atol=1e-6)
    from amb3r.geometry.camera import depth_to_camera_points

    cam0 = depth_to_camera_points(s["depth"][0], s["intrinsics"][0])
    m = s["valid_mask"][0]
    assert torch.allclose(cam0[m], s["world_points"][0][m], atol=1e-4)
    # unit mean distance, and scale recovers metres
    assert (
        abs(float((s["world_points"].norm(dim=-1) * s["valid_mask"]).sum() / s["valid_mask"].sum()) - 1)
        < 1e-2
    )
    metric0 = chunk.depth(chunk.meta["frame_ids"].index(s["frame_ids"][0]))
    recovered = s["depth"][0][m] * s["scale"]  # metres again (of a crop of the frame)
    assert float(s["scale"]) > 0
    assert (
        metric0[metric0 > 0].min() - 1e-3
        <= float(recovered.min())
        <= float(recovered.max())
        <= metric0.max() + 1e-3
    )
    # views of the sample agree in 3-D in the normalised frame
    frac, n = reprojection_agreement(
        s["depth"][0].numpy(),
        s["intrinsics"][0].numpy(),
        s["pose"][0].numpy(),
        s["depth"][1].numpy(),
        s["intrinsics"][1].numpy(),
        s["pose"][1].numpy(),
        rel_tol=0.03,
    )
    assert n == 0 or frac > 0.85


def test_world_points_are_the_camera_points_moved_by_the_pose():
    from scipy.spatial.transform import Rotation

    from amb3r.geometry.camera import depth_to_camera_points

    rng = np.random.default_rng(1)
    depth = torch.tensor(rng.uniform(0.5, 3.0, size=(3, 4, 5)), dtype=torch.float32)
    depth[0, 1, 2] = 0  # invalid pixels stay at the camera centre
    K = torch.tensor([[[4.0, 0, 2.1], [0, 3.0, 1.4], [0, 0, 1]]], dtype=torch.float64).repeat(3, 1, 1)
    K[1, 0, 0], K[2, 1, 2] = 6.0, 0.3
    pose = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    pose[:, :3, :3] = torch.tensor(Rotation.from_rotvec(rng.normal(size=(3, 3))).as_matrix())
    pose[:, :3, 3] = torch.tensor(rng.normal(size=(3, 3)))
    cam = depth_to_camera_points(depth.double(), K)
    want = torch.einsum("sij,shwj->shwi", pose[:, :3, :3], cam) + pose[:, None, None, :3, 3]
    got = depth_to_world_points(depth, K, pose)
    assert got.dtype == torch.float32 and got.shape == (3, 4, 5, 3)
    assert torch.allclose(got.double(), want, atol=1e-5)


def test_normalize_gt_matches_definition():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    pose = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    pose[:, :3, :3] = torch.tensor(Rotation.from_rotvec(rng.normal(size=(2, 3))).as_matrix())
    pose[:, :3, 3] = torch.tensor(rng.normal(size=(2, 3)))
    X = torch.tensor(rng.normal(size=(2, 4, 5, 3))) * 3
    valid = torch.rand(2, 4, 5) > 0.2
    out = normalize_gt(pose, X, torch.rand(2, 4, 5) + 1, valid)
    E0 = torch.linalg.inv(pose[0])
    Xc = X @ E0[:3, :3].T + E0[:3, 3]
    sigma = (Xc.norm(dim=-1) * valid).sum() / (valid.sum() + 1e-3)
    assert torch.isclose(out["scale"].double(), sigma, rtol=1e-5)
    assert torch.allclose(out["world_points"].double(), (Xc / sigma).float().double(), atol=1e-5)
    rel = torch.linalg.inv(pose[1]) @ pose[0]
    assert torch.allclose(out["extrinsics"][1, :, :3].double(), rel[:3, :3], atol=1e-5)
    assert torch.allclose(out["extrinsics"][1, :, 3].double(), rel[:3, 3] / sigma, atol=1e-5)


def test_batches_share_views_and_resolution_and_skip_bad_shards(shards, tmp_path, caplog):
    bad = tmp_path / "bad.tar"
    data = Path(read_index(shards)["shards"][0]["url"]).read_bytes()
    bad.write_bytes(data[: len(data) // 3])
    urls = [s["url"] for s in read_index(shards)["shards"]] + [str(bad)]
    ds = ShardTrainingSet(
        [Source("syn", urls=urls)],
        samples_per_epoch=8,
        batch_size=2,
        views=(2, 4),
        resolutions=[(28, 28), (42, 28)],
        shuffle_buffer=2,
        seed=3,
        rank=0,
        world_size=1,
    )
    with caplog.at_level(logging.WARNING):
        batches = list(EpochLoader(ds, num_workers=0))
    assert len(batches) == 4
    for b in batches:
        B, S, _, H, W = b["images"].shape
        assert B == 2 and 2 <= S <= 4 and (W, H) in [(28, 28), (42, 28)]
        assert b["depth"].shape == (B, S, H, W)
    assert {b["images"].shape[1] for b in batches} | {b["images"].shape[-1] for b in batches}
    assert any("bad.tar" in r.message for r in caplog.records)
    assert batches[-1]["data_stats"]["corrupt_shards"] >= 1


def test_datamodule_from_config(shards):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from shared_data import REPO_ROOT

    cfg = OmegaConf.load(REPO_ROOT / "conf" / "data" / "synthetic.yaml")
    cfg.train[0].path = str(shards)
    cfg.val[0].path = str(shards)
    cfg.seed = 0
    cfg.num_workers = 0
    cfg.samples_per_epoch = 2
    cfg.val_samples = 1
    cfg.views = [2, 3]
    cfg.resolutions = [[28, 28]]
    cfg.val_views = 2
    cfg.val_resolution = [28, 14]
    dm = instantiate(cfg)
    dm.setup("fit")
    b = next(iter(dm.train_dataloader()))
    assert b["images"].shape[-2:] == (28, 28)
    # handed over as uint8 images and the ground truth's ingredients; after the transfer the same values
    # as a loader that builds everything in the worker
    assert b["images"].dtype == torch.uint8 and "world_points" not in b
    assert b["pose_c0"].dtype == torch.float64
    full_set = copy.copy(dm.train_set)
    full_set.uint8_images = full_set.defer_gt = False
    ref = next(iter(EpochLoader(full_set, num_workers=0)))
    moved = dm.on_after_batch_transfer(dict(b), 0)
    assert moved["images"].dtype == torch.float32
    assert sorted(k for k in moved if k != "data_stats") == sorted(k for k in ref if k != "data_stats")
    for k, v in ref.items():
        if isinstance(v, torch.Tensor):
            assert v.dtype == moved[k].dtype and torch.equal(v, moved[k]), k
    v = next(iter(dm.val_dataloader()))
    assert v["images"].shape[1:] == (2, 3, 14, 28)
    for name in ("paper_mix", "scannet", "tum"):
        c = OmegaConf.load(REPO_ROOT / "conf" / "data" / f"{name}.yaml")
        assert c._target_ == "amb3r.data.ShardDataModule"
    mix = OmegaConf.load(REPO_ROOT / "conf" / "data" / "paper_mix.yaml")
    w = {s.name: s.weight for s in mix.train}
    groups = {
        "indoor": ["scannetpp", "scannet", "aria", "hypersim"],
        "object": ["wildrgbd", "omniobject3d"],
        "driving": ["waymo", "vkitti2"],
        "outdoor": ["mapfree", "gtasfm", "mvssynth"],
    }
    got = {g: sum(w[n] for n in names) for g, names in groups.items()}
    assert np.allclose(list(got.values()), [700, 300, 600, 400], atol=0.01)

"""Shard format: lossless round trip, atomic + resumable jobs, index, corrupt/truncated shards skipped."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from amb3r.data.shards import (
    Chunk,
    ReadStats,
    build_index,
    encode_chunk,
    iter_shard,
    read_index,
    sample_key,
    write_job,
)


def _chunk(rng, n=3, h=12, w=16, scene="s0", scene_type="indoor", mask=True, far=12.0):
    rgb = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]
    depth = [rng.uniform(0.2, far, (h, w)).astype(np.float32) for _ in range(n)]
    depth[0][0, :3] = [np.nan, np.inf, -1.0]  # invalid values must come back as 0
    K = np.array([[20.0, 0, 8.0], [0, 21.0, 6.0], [0, 0, 1]])
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(n, 3))
    from scipy.spatial.transform import Rotation

    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(size=(n, 3))).as_matrix()
    masks = [rng.random((h, w)) > 0.3 for _ in range(n)] if mask else None
    return Chunk(
        "toy",
        scene,
        scene_type,
        list(range(10, 10 + n)),
        rgb,
        depth,
        np.repeat(K[None], n, 0),
        poses,
        masks,
        [0.1 * i for i in range(n)],
        True,
    )


@pytest.mark.parametrize("depth_format,tol", [("png16", 0.5 / 5000 + 1e-7), ("npy16", None)])
def test_round_trip_lossless(tmp_path, depth_format, tol):
    rng = np.random.default_rng(0)
    ch = _chunk(rng)
    key = sample_key("toy", "scene/0.1", 0)
    assert "." not in key and "/" not in key
    write_job(tmp_path, "job0", [(ch, key)], image_format="png", depth_format=depth_format)
    index = build_index(tmp_path)
    assert index["num_samples"] == 1 and index["num_frames"] == 3 and index["scene_types"] == {"indoor": 1}
    (back,) = list(iter_shard(read_index(tmp_path)["shards"][0]["url"]))
    assert back.key == key and len(back) == 3
    out = back.decode()
    for i in range(3):
        assert np.array_equal(out.rgb[i], ch.rgb[i])  # PNG: exact
        assert np.array_equal(out.mask[i], ch.mask[i])
        ref = np.where(np.isfinite(ch.depth[i]) & (ch.depth[i] > 0), ch.depth[i], 0)
        if tol is None:  # float16: relative precision 2^-11
            assert np.allclose(out.depth[i], ref, rtol=2**-11, atol=0)
        else:
            assert np.abs(out.depth[i] - ref).max() <= tol
    assert out.depth[0][0, :3].tolist() == [0, 0, 0]
    assert np.array_equal(out.intrinsics, ch.intrinsics) and np.array_equal(
        out.poses, ch.poses
    )  # float64 exact
    assert out.frame_ids == [str(f) for f in ch.frame_ids] and out.timestamps == ch.timestamps
    assert (out.dataset, out.scene, out.scene_type, out.metric) == ("toy", "s0", "indoor", True)


def test_jpeg_round_trip_close(tmp_path):
    rng = np.random.default_rng(1)
    ch = _chunk(rng, mask=False)
    ch.rgb = [np.full((12, 16, 3), (200, 100, 50), np.uint8) for _ in range(3)]
    write_job(tmp_path, "j", [(ch, "k")], image_format="jpg")
    (back,) = list(iter_shard(str(tmp_path / "j-0000.tar")))
    assert back.mask(0) is None
    assert np.abs(back.rgb(1).astype(int) - ch.rgb[1]).max() <= 3


def test_jobs_are_atomic_and_resumable(tmp_path):
    rng = np.random.default_rng(2)
    chunks = [(_chunk(rng, scene=f"s{i}"), f"k{i}") for i in range(5)]
    # an interrupted earlier run left a partial shard behind: it must not be picked up
    (tmp_path / "job-0000.tar.tmp").write_bytes(b"partial")
    rec = write_job(tmp_path, "job", chunks, max_samples=2)
    assert [s["samples"] for s in rec["shards"]] == [2, 2, 1]
    assert not list(tmp_path.glob("*.tmp"))
    assert sorted(p.name for p in tmp_path.glob("*.tar")) == ["job-0000.tar", "job-0001.tar", "job-0002.tar"]

    def boom():
        raise AssertionError("a finished job must not be recomputed")
        yield

    again = write_job(tmp_path, "job", boom())
    assert again.get("skipped") is True
    idx = build_index(tmp_path)
    assert idx["num_samples"] == 5 and idx["num_shards"] == 3

    # a job that fails half-way leaves no shard and no done-marker
    def half():
        yield chunks[0]
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_job(tmp_path, "bad", half())
    assert not list(tmp_path.glob("bad-*")) and not (tmp_path / "bad.done.json").exists()


def test_truncated_shard_is_skipped_with_warning(tmp_path, caplog):
    rng = np.random.default_rng(3)
    chunks = [(_chunk(rng, scene=f"s{i}", h=24, w=32), f"k{i}") for i in range(4)]
    write_job(tmp_path, "t", chunks, image_format="png", max_samples=10)
    tar = tmp_path / "t-0000.tar"
    data = tar.read_bytes()
    tar.write_bytes(data[: int(len(data) * 0.6)])  # cut in the middle of a member
    stats = ReadStats()
    with caplog.at_level(logging.WARNING):
        got = list(iter_shard(str(tar), stats))
    assert 1 <= len(got) < 4
    assert [c.key for c in got] == [f"k{i}" for i in range(len(got))]
    assert all(len(c) == 3 for c in got)  # only complete samples come out
    assert stats.corrupt_shards == 1 and stats.samples == len(got)
    assert any("truncated" in r.message or "corrupt" in r.message for r in caplog.records)


def test_unreadable_shard_reported_by_name(tmp_path, caplog):
    bad = tmp_path / "garbage.tar"
    bad.write_bytes(b"this is not a tar file" * 100)
    stats = ReadStats()
    with caplog.at_level(logging.WARNING):
        assert list(iter_shard(str(bad), stats)) == []
    assert stats.unreadable_shards == [str(bad)]
    assert any("garbage.tar" in r.message for r in caplog.records)


def test_sample_missing_a_frame_is_skipped(tmp_path):
    rng = np.random.default_rng(4)
    files = encode_chunk(_chunk(rng), "k0")
    files.pop("k0.0001.depth.png16")
    import io
    import tarfile

    with tarfile.open(tmp_path / "x.tar", "w") as tar:
        for name, data in list(files.items()) + list(encode_chunk(_chunk(rng), "k1").items()):
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    stats = ReadStats()
    got = list(iter_shard(str(tmp_path / "x.tar"), stats))
    assert [c.key for c in got] == ["k1"] and stats.corrupt_samples == 1


def test_synthetic_shards_mode(tmp_path):
    from data_prep.synthetic.__main__ import main

    summary = main(
        [
            f"out={tmp_path}",
            "mode=shards",
            "scenes=4",
            "frames=6",
            "chunk=4",
            "width=32",
            "height=24",
            "scenes_per_shard=2",
            "workers=1",
        ]
    )
    idx = read_index(tmp_path)
    assert summary["samples"] == idx["num_samples"] == 8  # 4 scenes x 2 chunks (4 + 2 frames)
    assert idx["scene_types"] == {"indoor": 2, "object": 2, "driving": 2, "outdoor": 2}
    assert idx["num_frames"] == 24
    metas = [c.meta for s in idx["shards"] for c in iter_shard(s["url"])]
    assert {m["scene_type"] for m in metas} == {"indoor", "object", "driving", "outdoor"}
    assert all(m["metric"] and m["has_mask"] and m["depth_unit"] == "m" for m in metas)
    json.dumps(idx)  # the index is plain JSON
    # rerun: everything is already there
    again = main(
        [
            f"out={tmp_path}",
            "mode=shards",
            "scenes=4",
            "frames=6",
            "chunk=4",
            "width=32",
            "height=24",
            "scenes_per_shard=2",
            "workers=1",
        ]
    )
    assert again["skipped_jobs"] == 2 and again["samples"] == 8


def test_synthetic_shards_scene_types(tmp_path):
    """``scene_types=`` picks the types the scenes cycle through; the record keeps it, so a rerun with
    other types is refused, and a record from before the setting reads as all four types."""
    from amb3r.errors import InputError
    from data_prep.synthetic.__main__ import SETTINGS_FILE, main

    base = [f"out={tmp_path}", "mode=shards", "scenes=3", "frames=2", "chunk=2", "width=16", "height=12",
            "workers=1"]  # fmt: skip
    summary = main([*base, "scene_types=object,driving"])
    assert summary["scene_types"] == {"object": 2, "driving": 1}
    assert {c.meta["scene_type"] for s in read_index(tmp_path)["shards"] for c in iter_shard(s["url"])} == {
        "object", "driving"}  # fmt: skip
    assert main([*base, "scene_types=[object,driving]"])["skipped_jobs"] == 1  # the same data: resumed
    with pytest.raises(InputError, match="scene_types differ"):
        main([*base, "scene_types=[object]"])
    # a folder made before the setting existed holds the four types: a plain rerun resumes it
    old = tmp_path / "old"
    main([f"out={old}", *base[1:]])
    record = json.loads((old / SETTINGS_FILE).read_text())
    record.pop("scene_types")
    (old / SETTINGS_FILE).write_text(json.dumps(record))
    assert main([f"out={old}", *base[1:]])["skipped_jobs"] == 1


def test_scene_types_agree_across_layers():
    from amb3r.cli import demo
    from amb3r.cli.settings import SCHEMAS
    from amb3r.data.shards import SCENE_TYPES
    from data_prep.synthetic import SCENE_TYPES as generated

    assert generated == SCENE_TYPES and demo.SCENE_TYPES == SCENE_TYPES
    rule = SCHEMAS["data_prep.synthetic"]["scene_types"]
    assert rule.check(list(SCENE_TYPES)) and not rule.check([]) and "|".join(SCENE_TYPES) in rule.allowed


def test_pipe_urls_stream(tmp_path):
    rng = np.random.default_rng(5)
    write_job(tmp_path, "p", [(_chunk(rng, scene=f"s{i}"), f"k{i}") for i in range(2)])
    got = list(iter_shard(f"pipe:cat {tmp_path / 'p-0000.tar'}"))
    assert [c.key for c in got] == ["k0", "k1"] and len(got[1]) == 3

"""Local shards are read lazily: a training sample reads only the frames it samples."""

from __future__ import annotations

import tarfile

import numpy as np

from amb3r.data.shards import Chunk, _ShardMembers, iter_shard, write_job
from amb3r.data.views import SampleConfig, build_sample


def _chunk(rng, n=12, h=28, w=36) -> Chunk:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.linspace(0, 1, n)  # a straight walk
    return Chunk(
        "toy",
        "s0",
        "indoor",
        list(range(n)),
        [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)],
        [rng.uniform(0.5, 5, (h, w)).astype(np.float32) for _ in range(n)],
        np.repeat(np.array([[30.0, 0, 17.5], [0, 30.0, 13.5], [0, 0, 1]])[None], n, 0),
        poses,
        [rng.random((h, w)) > 0.2 for _ in range(n)],
    )


def test_sample_reads_only_its_frames(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    write_job(tmp_path, "j", [(_chunk(rng), "k0")], image_format="png")
    (chunk,) = list(iter_shard(str(tmp_path / "j-0000.tar")))
    assert isinstance(chunk.files, _ShardMembers)
    read: list[str] = []
    orig = _ShardMembers.__getitem__

    def spy(self, suffix):
        read.append(suffix)
        return orig(self, suffix)

    monkeypatch.setattr(_ShardMembers, "__getitem__", spy)
    s = build_sample(chunk, 3, (28, 28), np.random.default_rng(1), SampleConfig())
    used = {int(f) for f in s["frame_ids"]}
    assert 1 <= len(used) <= 3
    assert {int(r.split(".")[0]) for r in read if r != "json"} == used  # nothing of the other frames


def test_local_and_streamed_reads_agree(tmp_path):
    rng = np.random.default_rng(2)
    write_job(tmp_path, "j", [(_chunk(rng, n=4), f"k{i}") for i in range(3)], image_format="png")
    tar = tmp_path / "j-0000.tar"
    local = list(iter_shard(str(tar)))
    streamed = list(iter_shard(f"pipe:cat {tar}"))
    assert [c.key for c in local] == [c.key for c in streamed] == ["k0", "k1", "k2"]
    assert not isinstance(streamed[0].files, _ShardMembers)
    for a, b in zip(local, streamed):
        da, db = a.decode(), b.decode()
        assert all(np.array_equal(x, y) for x, y in zip(da.rgb, db.rgb))
        assert all(np.array_equal(x, y) for x, y in zip(da.depth, db.depth))
        assert all(np.array_equal(x, y) for x, y in zip(da.mask, db.mask))
        assert np.array_equal(da.poses, db.poses)


def test_writer_emits_plain_ustar_members(tmp_path):
    # a float mtime makes tarfile prepend a PAX header to every member: twice the headers to parse
    write_job(tmp_path, "j", [(_chunk(np.random.default_rng(3), n=2), "k0")])
    raw = (tmp_path / "j-0000.tar").read_bytes()
    with tarfile.open(tmp_path / "j-0000.tar") as t:
        members = t.getmembers()
    assert raw[156:157] == b"0"  # the first header block is a regular file, not a PAX extension ("x")
    assert all(float(m.mtime).is_integer() and not m.pax_headers for m in members)


def test_shard_index_is_cached_per_process(tmp_path, monkeypatch):
    import os

    from amb3r.data import shards

    rng = np.random.default_rng(4)
    write_job(tmp_path, "j", [(_chunk(rng, n=3), f"k{i}") for i in range(3)], image_format="png")
    tar = str(tmp_path / "j-0000.tar")
    shards.clear_index_cache()
    headers = []
    orig_next = tarfile.TarFile.next
    monkeypatch.setattr(tarfile.TarFile, "next", lambda self: headers.append(1) or orig_next(self))
    first = [(c.key, c.decode()) for c in iter_shard(tar)]
    n_headers = len(headers)
    assert n_headers >= 3 * 10  # json + 3 x (rgb, depth, mask) per sample
    again = [(c.key, c.decode()) for c in iter_shard(tar)]
    assert len(headers) == n_headers  # the second pass parsed no tar header
    assert [k for k, _ in again] == [k for k, _ in first] == ["k0", "k1", "k2"]
    for (_, a), (_, b) in zip(first, again):
        assert all(np.array_equal(x, y) for x, y in zip(a.rgb + a.depth, b.rgb + b.depth))
    # a rewritten shard (new size / mtime) is scanned again, and its new content is read
    os.remove(tar)
    for p in tmp_path.glob("j*"):
        p.unlink()
    write_job(tmp_path, "j", [(_chunk(rng, n=3), f"z{i}") for i in range(2)], image_format="png")
    assert [c.key for c in iter_shard(tar)] == ["z0", "z1"]
    assert len(headers) > n_headers


def test_cached_truncated_shard_still_warns(tmp_path, caplog):
    from amb3r.data import shards

    rng = np.random.default_rng(5)
    write_job(tmp_path, "j", [(_chunk(rng, n=3), f"k{i}") for i in range(3)], image_format="png")
    tar = tmp_path / "j-0000.tar"
    raw = tar.read_bytes()
    tar.write_bytes(raw[: int(len(raw) * 0.8)])
    shards.clear_index_cache()
    for _ in range(2):  # the second pass replays the cached table and the truncation
        stats = shards.ReadStats()
        caplog.clear()
        keys = [c.key for c in iter_shard(str(tar), stats)]
        assert 1 <= len(keys) < 3 and stats.corrupt_shards == 1
        assert any("truncated" in r.message or "corrupt" in r.message for r in caplog.records)


def test_mask_already_in_depth_is_not_decoded(tmp_path, monkeypatch):
    rng = np.random.default_rng(6)
    redundant = _chunk(rng, n=6)
    for d, m in zip(redundant.depth, redundant.mask):
        d[~m] = 0  # e.g. synthetic sky: no depth where the mask is off
    write_job(tmp_path, "a", [(redundant, "r0")], image_format="png")
    write_job(tmp_path, "b", [(_chunk(rng, n=6), "m0")], image_format="png")
    (red,) = list(iter_shard(str(tmp_path / "a-0000.tar")))
    (msk,) = list(iter_shard(str(tmp_path / "b-0000.tar")))
    assert red.meta["mask_in_depth"] is True and msk.meta["mask_in_depth"] is False
    read: list[str] = []
    orig = _ShardMembers.__getitem__
    monkeypatch.setattr(_ShardMembers, "__getitem__", lambda self, s: read.append(s) or orig(self, s))
    build_sample(red, 3, (28, 28), np.random.default_rng(1), SampleConfig())
    assert read and not any("mask" in r for r in read)
    read.clear()
    s = build_sample(msk, 3, (36, 28), np.random.default_rng(1), SampleConfig())
    assert any("mask" in r for r in read)
    # the mask still invalidates depth where it is off (no crop or resize at the stored 36 x 28)
    for f, valid in zip(s["frame_ids"], s["valid_mask"]):
        assert np.array_equal(valid.numpy(), msk.mask(int(f)))

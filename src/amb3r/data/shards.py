"""The shard format: webdataset tars whose samples are chunks of consecutive frames of one scene.

One sample (key ``K``) holds, for frames ``i = 0 .. S-1``::

    K.json                 metadata: dataset, scene, scene_type, frame_ids, timestamps, intrinsics (S,3,3),
                           poses (S,4,4) camera-to-world, depth encoding/scale/unit, metric, size, ...
    K.0000.rgb.jpg|png     RGB
    K.0000.depth.png16     depth: 16-bit PNG (metres × depth_scale), 0 = invalid; the suffix is claimed by
                           no webdataset decoder, so ``wds.decode("rgb8")`` leaves it as bytes
    K.0000.depth.npy       or float16 NPY (metres), which webdataset's own NPY decoder reads correctly
    K.0000.mask.png        optional validity mask (uint8, 255 = valid), e.g. sky removed

A scene's chunks are written consecutively, into the shards ``{job}-0000.tar, {job}-0001.tar, …`` of
its job; readers join them (:func:`iter_scene_chunks`) so that a training sample draws views from the
whole scene. Format 1 shards (``.depth.png``) are read as before (views from one chunk) with one note.

Shards are written as ``NAME.tar.tmp`` and renamed when complete; a job (a scene or a group of scenes)
records what it wrote in ``NAME.done.json`` so an interrupted conversion resumes, and ``index.json``
gathers all jobs (shard names, sample and frame counts, scene types). See ``docs/data_format.md``.
"""

from __future__ import annotations

import errno
import io
import json
import logging
import os
import re
import tarfile
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from amb3r.errors import DataError, InputError
from amb3r.io.depth import TUM_DEPTH_FACTOR, depth_to_png16
from amb3r.io.images import decode_image, encode_image

log = logging.getLogger(__name__)

FORMAT_VERSION = "amb3r-chunk/2"
FORMAT_V1 = "amb3r-chunk/1"
# depth member suffix per (format, depth_format); format 1's ".depth.png" is decoded as an 8-bit image by
# webdataset's image handlers (wds.decode("rgb8") / "pil"), format 2's ".depth.png16" is left alone
DEPTH_SUFFIX = {
    FORMAT_V1: {"png16": "depth.png", "npy16": "depth.npy"},
    FORMAT_VERSION: {"png16": "depth.png16", "npy16": "depth.npy"},
}
RECONVERT = "re-convert it with the data_prep converter (python -m data_prep.<name> src=… out=…)"
SCENE_TYPES = ("indoor", "object", "driving", "outdoor")
INDEX_NAME = "index.json"

# zlib level 1, run-length matching and one fixed row filter (SUB): ~2x faster to write than level 1
# with adaptive filters, files ~1.2-2x larger; lossless either way, and any PNG reader decodes them
_FAST_PNG = [
    cv2.IMWRITE_PNG_COMPRESSION, 1,
    cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
    cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
]  # fmt: skip


def encode_png_fast(img: np.ndarray) -> bytes:
    """Lossless PNG bytes of ``img``: ``(H, W)`` uint8/uint16 or ``(H, W, 3)`` uint8 in **BGR** order
    (OpenCV's), written for speed (see ``_FAST_PNG``)."""
    ok, buf = cv2.imencode(".png", img, _FAST_PNG)
    if not ok:
        raise DataError(f"could not encode a {img.dtype} {img.shape} image as PNG")
    return buf.tobytes()


@dataclass
class Chunk:
    """A decoded (or to-be-encoded) chunk: ``S`` frames of one scene.

    ``rgb`` list of ``(H, W, 3)`` uint8; ``depth`` list of ``(H, W)`` float32 metres (0 = invalid);
    ``mask`` optional list of ``(H, W)`` bool; ``intrinsics (S, 3, 3)``; ``poses (S, 4, 4)`` camera-to-world.
    """

    dataset: str
    scene: str
    scene_type: str
    frame_ids: list
    rgb: list
    depth: list
    intrinsics: np.ndarray
    poses: np.ndarray
    mask: list | None = None
    timestamps: list | None = None
    metric: bool = True
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.rgb)


def _key_part(s: str) -> str:
    # webdataset splits keys at the first dot, and '/' would make folders inside the tar
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in str(s))


def sample_key(dataset: str, scene: str, chunk_index: int) -> str:
    return f"{_key_part(dataset)}__{_key_part(scene)}__{chunk_index:05d}"


def encode_chunk(
    chunk: Chunk,
    key: str,
    image_format: str = "jpg",
    depth_format: str = "png16",
    depth_scale: float = TUM_DEPTH_FACTOR,
    jpeg_quality: int = 95,
) -> dict[str, bytes]:
    """Serialise a chunk into tar members ``{name: bytes}`` (see module docstring)."""
    S = len(chunk)
    if S == 0:
        raise InputError(f"chunk {key} has no frames")
    if not (len(chunk.depth) == S and chunk.intrinsics.shape == (S, 3, 3) and chunk.poses.shape[0] == S):
        raise InputError(f"chunk {key}: rgb, depth, intrinsics and poses must all have {S} frames")
    if chunk.scene_type not in SCENE_TYPES:
        raise InputError(f"chunk {key}: scene_type must be one of {SCENE_TYPES}, got {chunk.scene_type!r}")
    if depth_format == "png16":
        max_depth = 65535 / depth_scale
        if any(float(np.nanmax(np.where(np.isfinite(d), d, 0))) > max_depth for d in chunk.depth):
            # farther depths would silently turn into "invalid": tell the caller to pick a smaller scale
            log.debug(
                "chunk %s: depths beyond %.2f m are stored as 0 (scale %s)", key, max_depth, depth_scale
            )
    H, W = chunk.rgb[0].shape[:2]
    meta = {
        "format": FORMAT_VERSION,
        "dataset": chunk.dataset,
        "scene": chunk.scene,
        "scene_type": chunk.scene_type,
        "num_frames": S,
        "frame_ids": [str(f) for f in chunk.frame_ids],
        "timestamps": None if chunk.timestamps is None else [float(t) for t in chunk.timestamps],
        "width": int(W),
        "height": int(H),
        "intrinsics": np.asarray(chunk.intrinsics, dtype=np.float64).tolist(),
        "poses": np.asarray(chunk.poses, dtype=np.float64)[:, :4, :4].tolist(),
        "image_format": image_format,
        "depth_format": depth_format,
        "depth_unit": "m",
        "depth_scale": float(depth_scale) if depth_format == "png16" else 1.0,
        "metric": bool(chunk.metric),
        "has_mask": chunk.mask is not None,
        **chunk.extra,
    }
    files = {f"{key}.json": b""}  # first member (readers find the metadata before the frames); set below
    mask_in_depth = chunk.mask is not None
    for i in range(S):
        if image_format == "png":
            rgb = np.asarray(chunk.rgb[i])
            if rgb.dtype != np.uint8 or rgb.ndim != 3:
                msg = f"chunk {key} frame {i}: RGB must be (H, W, 3) uint8, not {rgb.dtype}{rgb.shape}"
                raise InputError(msg)
            files[f"{key}.{i:04d}.rgb.png"] = encode_png_fast(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        else:
            files[f"{key}.{i:04d}.rgb.{image_format}"] = encode_image(
                chunk.rgb[i], "." + image_format, jpeg_quality
            )
        if depth_format == "png16":
            stored = depth_to_png16(chunk.depth[i], depth_scale)
            files[f"{key}.{i:04d}.depth.png16"] = encode_png_fast(stored)
        elif depth_format == "npy16":
            buf = io.BytesIO()
            d = np.asarray(chunk.depth[i], dtype=np.float32)
            stored = np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float16)
            np.save(buf, stored, allow_pickle=False)
            files[f"{key}.{i:04d}.depth.npy"] = buf.getvalue()
        else:
            raise InputError(f"depth_format must be png16 or npy16, got {depth_format!r}")
        if chunk.mask is not None:
            mask = np.asarray(chunk.mask[i], dtype=bool)
            files[f"{key}.{i:04d}.mask.png"] = encode_png_fast(mask.astype(np.uint8) * 255)
            # the stored depth is already 0 wherever the mask is (e.g. synthetic sky): readers may skip it
            mask_in_depth = mask_in_depth and not bool((~mask & (stored > 0)).any())
    meta["mask_in_depth"] = mask_in_depth
    files[f"{key}.json"] = json.dumps(meta).encode()
    return files


def fit_chunk(chunk: Chunk, resolutions: Sequence[Sequence[int]]) -> Chunk | None:
    """``chunk`` with every frame stored at the largest size that training at the buckets ``resolutions``
    reads (:func:`amb3r.data.transforms.fit_frame`), its metadata recording the buckets as ``fit`` (the
    frames are then centred crops: readers skip that step). A frame without a centred crop (its principal
    point near a border), which the loader refuses at every read, is left out with a warning; None when no
    frame is left."""
    from .transforms import fit_frame

    res = [(int(w), int(h)) for w, h in resolutions]
    keep, rgb, depth, mask, Ks = [], [], [], [], []
    for i in range(len(chunk)):
        m = None if chunk.mask is None else np.asarray(chunk.mask[i], dtype=bool)
        try:
            r, d, m, K = fit_frame(np.asarray(chunk.rgb[i]), np.asarray(chunk.depth[i], np.float32), m,
                                   np.asarray(chunk.intrinsics[i], np.float64), res)  # fmt: skip
        except DataError as exc:
            log.warning("%s/%s frame %s left out: %s", chunk.dataset, chunk.scene, chunk.frame_ids[i], exc)
            continue
        keep.append(i)
        rgb.append(np.ascontiguousarray(r))
        depth.append(np.ascontiguousarray(d))
        mask.append(None if m is None else np.ascontiguousarray(m))
        Ks.append(K)
    if not keep:
        return None
    return replace(
        chunk,
        frame_ids=[chunk.frame_ids[i] for i in keep],
        rgb=rgb,
        depth=depth,
        mask=None if chunk.mask is None else mask,
        intrinsics=np.stack(Ks),
        poses=np.asarray(chunk.poses)[keep],
        timestamps=None if chunk.timestamps is None else [chunk.timestamps[i] for i in keep],
        extra={**chunk.extra, "fit": [list(r) for r in res]},
    )


class RawChunk:
    """A chunk read from a shard, decoded lazily frame by frame (so samplers decode only what they use).

    ``scene``: the :class:`RawScene` of all chunks of this scene that the reader joined (None for format 1
    shards and for :func:`iter_shard`), and ``scene_offset`` the scene index of this chunk's frame 0."""

    def __init__(self, key: str, files: Mapping[str, bytes], source: str = ""):
        self.key, self.files, self.source = key, files, source
        self.scene: RawScene | None = None
        self.scene_offset = 0
        if "json" not in files:
            raise DataError(f"{source}: sample {key} has no metadata (.json)")
        try:
            self.meta = json.loads(files["json"])
        except (ValueError, UnicodeDecodeError) as exc:
            raise DataError(f"{source}: sample {key} has unreadable metadata ({exc})") from exc
        fmt = self.meta.get("format")
        if fmt not in DEPTH_SUFFIX:
            raise DataError(f"{source}: sample {key} has format {fmt!r}, not one this reader knows "
                            f"({', '.join(DEPTH_SUFFIX)}); {RECONVERT}")  # fmt: skip
        S = int(self.meta["num_frames"])
        ext = self.meta["image_format"]
        self._depth_suffix = DEPTH_SUFFIX[fmt][self.meta["depth_format"]]
        for i in range(S):
            for name in (f"{i:04d}.rgb.{ext}", f"{i:04d}.{self._depth_suffix}") + (
                (f"{i:04d}.mask.png",) if self.meta["has_mask"] else ()
            ):
                if name not in files:
                    raise DataError(f"{source}: sample {key} lacks {name} (truncated or incomplete sample)")
        self.intrinsics = np.asarray(self.meta["intrinsics"], dtype=np.float64).reshape(S, 3, 3)
        self.poses = np.asarray(self.meta["poses"], dtype=np.float64).reshape(S, 4, 4)

    def __len__(self) -> int:
        return int(self.meta["num_frames"])

    @property
    def scene_type(self) -> str:
        return self.meta["scene_type"]

    @property
    def frame_ids(self) -> list:
        return self.meta["frame_ids"]

    def frame_meta(self, i: int) -> dict:
        """Metadata that applies to frame ``i`` (as :meth:`RawScene.frame_meta`)."""
        return self.meta

    @property
    def version(self) -> int:
        """The shard format version (1 or 2)."""
        return 1 if self.meta["format"] == FORMAT_V1 else 2

    def rgb(self, i: int) -> np.ndarray:
        """Frame ``i``'s ``(H, W, 3)`` uint8 RGB."""
        return decode_image(self.files[f"{i:04d}.rgb.{self.meta['image_format']}"])

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i``'s ``(H, W)`` float32 depth in metres (0 = invalid)."""
        data = self.files[f"{i:04d}.{self._depth_suffix}"]
        if self.meta["depth_format"] == "png16":
            q = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            if q is None or q.ndim != 2 or q.dtype != np.uint16:
                raise DataError(f"{self.source}: sample {self.key} frame {i:04d}: depth is not a 16-bit PNG")
            # = amb3r.io.depth.png16_to_depth (q as float32 / scale), in one pass
            return np.divide(q, np.float32(self.meta["depth_scale"]), dtype=np.float32)
        return np.load(io.BytesIO(data), allow_pickle=False).astype(np.float32)

    def mask(self, i: int) -> np.ndarray | None:
        """Frame ``i``'s ``(H, W)`` bool validity mask, or None."""
        if not self.meta["has_mask"]:
            return None
        data = self.files[f"{i:04d}.mask.png"]
        m = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)  # one channel: no RGB copy
        if m is None:
            raise DataError(f"{self.source}: sample {self.key} has an undecodable mask {i:04d}")
        return m > 127

    def decode(self) -> Chunk:
        """All frames decoded into a :class:`Chunk`."""
        S = len(self)
        m = self.meta
        known = {
            "format",
            "dataset",
            "scene",
            "scene_type",
            "num_frames",
            "frame_ids",
            "timestamps",
            "width",
            "height",
            "intrinsics",
            "poses",
            "image_format",
            "depth_format",
            "depth_unit",
            "depth_scale",
            "metric",
            "has_mask",
            "mask_in_depth",
        }
        return Chunk(
            m["dataset"],
            m["scene"],
            m["scene_type"],
            list(m["frame_ids"]),
            [self.rgb(i) for i in range(S)],
            [self.depth(i) for i in range(S)],
            self.intrinsics,
            self.poses,
            [self.mask(i) for i in range(S)] if m["has_mask"] else None,
            m.get("timestamps"),
            bool(m["metric"]),
            {k: v for k, v in m.items() if k not in known},
        )


class RawScene:
    """The chunks of one scene joined by a reader: frame ``i`` of the scene is frame ``i - offset`` of the
    chunk that holds it. ``poses (N, 4, 4)``, ``intrinsics (N, 3, 3)`` and ``frame_ids`` cover all ``N``
    frames; frames are decoded lazily through their chunk (only the frames a sample draws are read)."""

    def __init__(self, chunks: list[RawChunk]):
        if not chunks:
            raise DataError("a scene needs at least one chunk")
        self.chunks = list(chunks)
        self.starts = np.cumsum([0] + [len(c) for c in chunks])
        self.poses = np.concatenate([c.poses for c in chunks])
        self.intrinsics = np.concatenate([c.intrinsics for c in chunks])
        self.frame_ids = [f for c in chunks for f in c.meta["frame_ids"]]
        self.meta = chunks[0].meta  # dataset, scene, scene_type and metric are the scene's
        for c, start in zip(chunks, self.starts[:-1]):
            c.scene, c.scene_offset = self, int(start)

    def __len__(self) -> int:
        return int(self.starts[-1])

    def locate(self, i: int) -> tuple[RawChunk, int]:
        """(chunk, frame index in it) of scene frame ``i``."""
        j = int(np.searchsorted(self.starts, i, side="right")) - 1
        if not 0 <= i < len(self):
            raise IndexError(f"scene frame {i} out of range 0..{len(self) - 1}")
        return self.chunks[j], i - int(self.starts[j])

    def frame_meta(self, i: int) -> dict:
        """Metadata of the chunk holding frame ``i`` (its depth format, ``mask_in_depth``, ...)."""
        return self.locate(i)[0].meta

    def rgb(self, i: int) -> np.ndarray:
        c, j = self.locate(i)
        return c.rgb(j)

    def depth(self, i: int) -> np.ndarray:
        c, j = self.locate(i)
        return c.depth(j)

    def mask(self, i: int) -> np.ndarray | None:
        c, j = self.locate(i)
        return c.mask(j)


def depth_png16_handler(key: str, data: bytes) -> np.ndarray | None:
    """A webdataset decoder handler for format 2's ``*.depth.png16`` members: ``(H, W)`` uint16 (metres ×
    the sample's ``depth_scale``, 0 = invalid); None for other members, which the next handlers decode.
    Use it before the standard ones: ``wds.WebDataset(url).decode(depth_png16_handler, "rgb8")``."""
    if not key.lower().endswith(".depth.png16"):
        return None
    q = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if q is None or q.ndim != 2 or q.dtype != np.uint16:
        raise DataError(f"{key}: not a 16-bit single-channel PNG")
    return q


# ------------------------------------------------------------------------------------------- writing


class ShardWriter:
    """Writes encoded samples into ``{out}/{prefix}-{k:04d}.tar``, a new shard every ``max_samples``
    samples or ``max_bytes`` bytes; each shard is written under a ``.tmp`` name and renamed when closed."""

    def __init__(self, out: str | Path, prefix: str, max_samples: int = 64, max_bytes: int = 1 << 30):
        self.out, self.prefix = Path(out), prefix
        self.max_samples, self.max_bytes = max_samples, max_bytes
        self.out.mkdir(parents=True, exist_ok=True)
        self.shards: list[dict] = []
        self._tar: tarfile.TarFile | None = None
        self._cur: dict | None = None

    def _open(self) -> None:
        name = f"{self.prefix}-{len(self.shards):04d}.tar"
        self._tmp = self.out / (name + ".tmp")
        self._tar = tarfile.open(self._tmp, "w")
        self._cur = {"name": name, "samples": 0, "frames": 0, "bytes": 0, "scene_types": {}, "datasets": {},
                     "scenes": {}}  # fmt: skip

    def _close_current(self) -> None:
        if self._tar is None:
            return
        self._tar.close()
        with open(self._tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(self._tmp, self.out / self._cur["name"])
        self._cur["bytes"] = (self.out / self._cur["name"]).stat().st_size
        self.shards.append(self._cur)
        self._tar, self._cur = None, None

    def write(
        self, files: dict[str, bytes], scene_type: str, num_frames: int, dataset: str = "", scene: str = ""
    ) -> None:
        """Add one sample (``{member name: bytes}``, all names starting with the same key). A scene's
        samples must be written one after another (readers join consecutive chunks of a scene)."""
        size = sum(len(b) for b in files.values())
        if self._tar is not None and (
            self._cur["samples"] >= self.max_samples or self._cur["bytes"] + size > self.max_bytes
        ):
            self._close_current()
        if self._tar is None:
            self._open()
        now = int(time.time())  # an integer: a float mtime makes tarfile add a PAX header to every member
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), now, 0o644
            self._tar.addfile(info, io.BytesIO(data))
        c = self._cur
        c["samples"] += 1
        c["frames"] += int(num_frames)
        c["bytes"] += size
        c["scene_types"][scene_type] = c["scene_types"].get(scene_type, 0) + 1
        if dataset:
            c["datasets"][dataset] = c["datasets"].get(dataset, 0) + 1
        if scene:  # frames of each scene in this shard (the shard's part of the scene index)
            c["scenes"][scene] = c["scenes"].get(scene, 0) + int(num_frames)

    def close(self) -> list[dict]:
        self._close_current()
        return self.shards

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, *_) -> None:
        if exc_type is None:
            self.close()
        elif self._tar is not None:  # failed: leave no partial shard behind
            self._tar.close()
            self._tmp.unlink(missing_ok=True)


def _atomic_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    os.replace(tmp, path)


def _done_record(out: str | Path, job: str) -> dict | None:
    """The job's done record if it finished in the current format (an older one is redone)."""
    done = Path(out) / f"{job}.done.json"
    if not done.is_file():
        return None
    rec = json.loads(done.read_text())
    if rec.get("format") != FORMAT_VERSION:
        log.info("job %s was written in format %s: rewriting it as %s", job, rec.get("format", FORMAT_V1),
                 FORMAT_VERSION)  # fmt: skip
        return None
    return rec


def job_done(out: str | Path, job: str) -> bool:
    """Whether ``job`` finished in the current format (a job of an older format is written again)."""
    return _done_record(out, job) is not None


def write_job(
    out: str | Path,
    job: str,
    chunks: Iterable[tuple[Chunk, str]],
    image_format: str = "jpg",
    depth_format: str = "png16",
    depth_scale: float = TUM_DEPTH_FACTOR,
    max_samples: int = 64,
    max_bytes: int = 1 << 30,
    info: dict | None = None,
    fit: Sequence[Sequence[int]] | None = None,
) -> dict:
    """Write the ``(chunk, key)`` pairs of one job into shards ``{job}-NNNN.tar`` and mark it done.

    A finished job (``{job}.done.json`` present) is skipped; leftovers of an interrupted one are removed.
    ``fit`` ``[(W, H), ...]``: the training buckets the shards are for; every frame is stored at the
    largest size they read (:func:`fit_chunk`). Returns the job record (shards, counts, and ``info``).
    """
    out = Path(out)
    done = out / f"{job}.done.json"
    rec = _done_record(out, job)
    if rec is not None:
        return rec | {"skipped": True}
    for stale in list(out.glob(f"{job}-*.tar")) + list(out.glob(f"{job}-*.tar.tmp")):
        stale.unlink()
    with ShardWriter(out, job, max_samples, max_bytes) as w:
        for chunk, key in chunks:
            if fit is not None and (chunk := fit_chunk(chunk, fit)) is None:
                continue
            w.write(
                encode_chunk(chunk, key, image_format, depth_format, depth_scale),
                chunk.scene_type,
                len(chunk),
                chunk.dataset,
                chunk.scene,
            )
    record = {"job": job, "format": FORMAT_VERSION, "shards": w.shards, **(info or {})}
    if fit is not None:
        record["fit"] = [list(map(int, r)) for r in fit]
    _atomic_json(done, record)
    return record


def build_index(out: str | Path) -> dict:
    """Gather every ``*.done.json`` of ``out`` into ``index.json`` (written atomically) and return it."""
    out = Path(out)
    shards, jobs = [], []
    for done in sorted(out.glob("*.done.json")):
        rec = json.loads(done.read_text())
        jobs.append({k: v for k, v in rec.items() if k != "shards"})
        shards.extend(rec["shards"])
    totals: dict[str, int] = {}
    for s in shards:
        for t, n in s["scene_types"].items():
            totals[t] = totals.get(t, 0) + n
    scenes = {sc for s in shards for sc in s.get("scenes", {})}
    index = {
        "format": FORMAT_VERSION,
        "num_shards": len(shards),
        "num_scenes": len(scenes),
        "num_samples": sum(s["samples"] for s in shards),
        "num_frames": sum(s["frames"] for s in shards),
        "scene_types": totals,
        "shards": shards,
        "jobs": jobs,
    }
    _atomic_json(out / INDEX_NAME, index)
    return index


def run_jobs(
    out: str | Path, jobs: list[Any], fn: Callable[[Any], dict], workers: int = 1, desc: str = "jobs"
) -> list[dict]:
    """Run ``fn(job) -> record`` for every job (in processes when ``workers > 1``) with a progress bar;
    a failed job is reported and skipped. Returns the records (failed ones as ``{"error": ...}``)."""
    from tqdm import tqdm

    records: list[dict] = []
    if workers <= 1:
        for job in tqdm(jobs, desc=desc, disable=len(jobs) < 2):
            records.append(_safe(fn, job))
    else:
        with ProcessPoolExecutor(workers) as ex:
            futs = [ex.submit(_safe, fn, job) for job in jobs]
            for f in tqdm(as_completed(futs), total=len(futs), desc=desc):
                records.append(f.result())
    build_index(out)
    return records


# output-side I/O faults: every later job would fail the same way, so they stop the run (one line)
_STOP_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EDQUOT}


def _safe(fn: Callable[[Any], dict], job: Any) -> dict:
    try:
        return fn(job)
    except OSError as exc:
        if exc.errno in _STOP_ERRNOS:
            raise
        log.error("job %s failed: %s", job, exc)
        return {"job": str(job), "error": f"{type(exc).__name__}: {exc}"}
    except Exception as exc:  # noqa: BLE001 - one bad scene must not stop a conversion
        log.error("job %s failed: %s", job, exc)
        return {"job": str(job), "error": f"{type(exc).__name__}: {exc}"}


# ------------------------------------------------------------------------------------------- reading


def read_index(root: str | Path) -> dict:
    """``index.json`` of a shard folder, with each shard's ``url`` filled in."""
    root = Path(root)
    path = root / INDEX_NAME if root.is_dir() else root
    if not path.is_file():
        raise InputError(f"no shard index at {path}; write shards with data_prep (it creates {INDEX_NAME})")
    index = json.loads(path.read_text())
    for s in index["shards"]:
        s.setdefault("url", str(path.parent / s["name"]))
    return index


def _open_url(url: str):
    if url.startswith("pipe:") or "://" in url:
        from webdataset.gopen import gopen

        return gopen(url, "rb")
    return open(url, "rb")


@dataclass
class ReadStats:
    """Counters of what the readers skipped (per process)."""

    samples: int = 0
    corrupt_samples: int = 0
    corrupt_shards: int = 0
    unreadable_shards: list = field(default_factory=list)


STATS = ReadStats()


class _ShardMembers(Mapping):
    """Member bytes of one sample of a local shard, read on access: a sample holds up to 64 frames, of
    which a training sample decodes ~8, so the others are never read. ``lookup`` maps a member suffix to
    its row in ``offsets`` / ``sizes`` (data offset and size in the tar)."""

    def __init__(
        self, path: str, lookup: dict[str, int], offsets: list[int], sizes: list[int], eager: dict[str, bytes]
    ):
        self.path, self.lookup, self.offsets, self.sizes, self.eager = path, lookup, offsets, sizes, eager

    def __getitem__(self, suffix: str) -> bytes:
        if suffix in self.eager:
            return self.eager[suffix]
        j = self.lookup[suffix]
        off, size = self.offsets[j], self.sizes[j]
        with open(self.path, "rb") as f:
            f.seek(off)
            data = f.read(size)
        if len(data) != size:
            raise DataError(f"{self.path}: member {suffix} is cut short (shard changed or truncated)")
        return data

    def __iter__(self) -> Iterator[str]:
        return iter(self.lookup)

    def __len__(self) -> int:
        return len(self.lookup)

    def __contains__(self, suffix: object) -> bool:
        return suffix in self.lookup


@dataclass
class _ShardIndex:
    """The member table of one local shard, as scanned from its tar headers: per sample ``(key, lookup,
    offsets, sizes)``, and the error that ended the scan (truncation), if any."""

    samples: list
    error: BaseException | None
    members: int


# Per process: local shards' member tables keyed by (path, size, mtime), so that each pass of an epoch
# does not parse every tar header again. Bounded by the number of members held (LRU).
_INDEX_CACHE: OrderedDict[tuple, _ShardIndex] = OrderedDict()
INDEX_CACHE_MAX_MEMBERS = 4_000_000
_LAYOUTS: dict[tuple, dict[str, int]] = {}  # suffix tuple -> lookup, shared by samples of one layout


def _lookup_for(suffixes: tuple) -> dict[str, int]:
    lk = _LAYOUTS.get(suffixes)
    if lk is None:
        lk = {sfx: j for j, sfx in enumerate(suffixes)}
        if len(_LAYOUTS) < 4096:
            _LAYOUTS[suffixes] = lk
    return lk


def clear_index_cache() -> None:
    """Forget all cached shard member tables (they are also dropped when a shard's size or mtime changes)."""
    _INDEX_CACHE.clear()
    _LAYOUTS.clear()


def _cache_index(key: tuple, index: _ShardIndex) -> None:
    _INDEX_CACHE[key] = index
    total = sum(v.members for v in _INDEX_CACHE.values())
    while total > INDEX_CACHE_MAX_MEMBERS and len(_INDEX_CACHE) > 1:
        _, old = _INDEX_CACHE.popitem(last=False)
        total -= old.members


def _is_local(url: str) -> bool:
    return not (url.startswith("pipe:") or "://" in url) and os.path.isfile(url)


def iter_shard(url: str, stats: ReadStats | None = None) -> Iterator[RawChunk]:
    """Stream the samples of one shard. A corrupt sample is logged and skipped; a truncated or
    corrupt tar ends the shard with a warning (and is reported by name when nothing could be read).

    Local shards are indexed by their tar headers only and each frame's bytes are read when it is decoded;
    ``pipe:`` / URL shards are streamed and their member bytes held in memory (decoded lazily too)."""
    stats = stats or STATS
    n = 0
    try:
        groups = _local_groups(url) if _is_local(url) else _stream_groups(url)
        for key, group in groups:
            chunk = _make(key, group, url, stats)
            if chunk is not None:
                n += 1
                yield chunk
    except (tarfile.TarError, OSError, EOFError, ValueError) as exc:
        stats.corrupt_shards += 1
        if n == 0:
            stats.unreadable_shards.append(url)
            log.warning("shard %s is unreadable (%s: %s); skipped", url, type(exc).__name__, exc)
        else:
            log.warning(
                "shard %s is corrupt or truncated after %d samples (%s: %s); rest skipped",
                url,
                n,
                type(exc).__name__,
                exc,
            )


_SHARD_NUMBER = re.compile(r"-(\d{4,})\.tar(?=$|[\s?#'\"])")


def shard_groups(urls: list[str]) -> list[list[str]]:
    """The shards of ``urls`` grouped by the job that wrote them (``{job}-NNNN.tar``, also inside a
    ``pipe:`` command or URL), each group in written order; a name without the pattern is its own group.
    A scene's chunks all lie in one group, so a reader of a whole group sees whole scenes."""
    groups: dict[str, list[tuple[int, str]]] = {}
    for k, url in enumerate(urls):
        m = list(_SHARD_NUMBER.finditer(url))
        if m:
            last = m[-1]
            gkey, num = url[: last.start()] + "-*" + url[last.end(1) :], int(last.group(1))
        else:
            gkey, num = f"<ungrouped {k}>", 0
        groups.setdefault(gkey, []).append((num, url))
    return [[u for _, u in sorted(g)] for g in groups.values()]


_V1_NOTED: set = set()


def iter_scene_chunks(urls: list[str], stats: ReadStats | None = None) -> Iterator[RawChunk]:
    """The chunks of the shards ``urls`` (read in this order, e.g. one :func:`shard_groups` group), each
    with ``.scene`` set to the :class:`RawScene` of the consecutive chunks of its scene. A scene's chunks
    come out once the scene is complete (its last chunk is read): local shards hold only member tables
    until then, ``pipe:``/URL shards the scene's member bytes. Format 1 chunks are not joined (views then
    come from one chunk, as before); one note per process says so."""
    pending: list[RawChunk] = []

    def flush():
        if pending:
            RawScene(pending)
            yield from pending
            pending.clear()

    for url in urls:
        for c in iter_shard(url, stats):
            if c.version == 1:
                if not _V1_NOTED:
                    _V1_NOTED.add(url)
                    log.warning("shard %s is in format %s: its views are drawn from one chunk (<= its %d "
                                "frames), not the whole scene; to sample whole scenes, %s", url, FORMAT_V1,
                                len(c), RECONVERT)  # fmt: skip
                yield from flush()
                yield c
                continue
            if pending and (c.meta["dataset"], c.meta["scene"]) != (
                pending[-1].meta["dataset"],
                pending[-1].meta["scene"],
            ):
                yield from flush()
            pending.append(c)
    yield from flush()


def _stream_groups(url: str) -> Iterator[tuple[str, dict[str, bytes]]]:
    """``(key, {suffix: bytes})`` of consecutive members sharing a key, from a sequential stream."""
    group: dict[str, bytes] = {}
    key = None
    with _open_url(url) as f, tarfile.open(fileobj=f, mode="r|*") as tar:
        for member in tar:
            if not member.isfile():
                continue
            k, _, suffix = os.path.basename(member.name).partition(".")
            data = tar.extractfile(member).read()
            if k != key and key is not None:
                yield key, group
                group = {}
            key = k
            group[suffix] = data
    if key is not None:
        yield key, group


def _local_groups(path: str) -> Iterator[tuple[str, _ShardMembers]]:
    """Like :func:`_stream_groups` for a local tar, but reading only headers (and the small ``.json``);
    a member whose data runs past the end of the file, or a missing end-of-archive marker, is truncation:
    the samples before it come out, then ``tarfile.ReadError`` is raised. The member table is cached per
    process (:data:`_INDEX_CACHE`), so later passes only read the ``.json`` members and the frames used."""
    st = os.stat(path)
    ck = (path, st.st_size, st.st_mtime_ns)
    index = _INDEX_CACHE.get(ck)
    if index is None:
        yield from _scan_local(path, st.st_size, ck)
        return
    _INDEX_CACHE.move_to_end(ck)
    with open(path, "rb") as f:
        for key, lookup, offsets, sizes in index.samples:
            yield key, _ShardMembers(path, lookup, offsets, sizes, _read_json(f, lookup, offsets, sizes))
    if index.error is not None:  # a fresh exception each time (re-raising one object grows its traceback)
        raise type(index.error)(*index.error.args)


def _scan_local(path: str, file_size: int, cache_key: tuple) -> Iterator[tuple[str, _ShardMembers]]:
    samples: list = []
    members = 0
    names: list[str] = []
    offsets: list[int] = []
    sizes: list[int] = []
    key = None

    def close_sample(f):
        lookup = _lookup_for(tuple(names))
        samples.append((key, lookup, offsets, sizes))
        return key, _ShardMembers(path, lookup, offsets, sizes, _read_json(f, lookup, offsets, sizes))

    try:
        with open(path, "rb") as f, tarfile.open(fileobj=f, mode="r:") as tar:
            end = 0
            while True:
                member = tar.next()
                if member is None:
                    break
                end = member.offset_data + member.size
                if end > file_size:
                    raise tarfile.ReadError(f"member {member.name} runs past the end of the file (truncated)")
                if not member.isfile():
                    continue
                k, _, suffix = os.path.basename(member.name).partition(".")
                if k != key and key is not None:
                    yield close_sample(f)
                    names, offsets, sizes = [], [], []
                key = k
                names.append(suffix)
                offsets.append(member.offset_data)
                sizes.append(member.size)
                members += 1
            # a complete archive ends with two zero blocks after the last member's (512-padded) data
            if file_size < -(-end // 512) * 512 + 1024:
                raise tarfile.ReadError("no end-of-archive marker (truncated)")
        if key is not None:
            with open(path, "rb") as f:
                yield close_sample(f)
    except (tarfile.TarError, EOFError, ValueError) as exc:  # deterministic for this file content: cached
        _cache_index(cache_key, _ShardIndex(samples, exc, members))
        raise
    _cache_index(cache_key, _ShardIndex(samples, None, members))


def _read_json(f, lookup: dict[str, int], offsets: list[int], sizes: list[int]) -> dict[str, bytes]:
    j = lookup.get("json")
    if j is None:
        return {}
    pos = f.tell()
    f.seek(offsets[j])
    data = f.read(sizes[j])
    f.seek(pos)
    return {"json": data}


def _make(key: str, group: dict[str, bytes], url: str, stats: ReadStats) -> RawChunk | None:
    try:
        chunk = RawChunk(key, group, url)
    except (DataError, KeyError, ValueError, TypeError) as exc:
        stats.corrupt_samples += 1
        log.warning("skipping corrupt sample %s in %s: %s", key, url, exc)
        return None
    stats.samples += 1
    return chunk

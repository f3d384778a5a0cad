"""Streaming shards: shard shuffling, shuffle buffer, rank/worker split, weighted mixing, bucketed batches.

Every consumer (``rank * num_workers + worker``) reads a disjoint part of each pass over a source: whole
shard groups (the shards of one writer job, which hold whole scenes) when there are at least as many
groups as consumers, otherwise every n-th sample of the stream. The group order of a pass is the same
permutation on every consumer (seeded by seed, epoch and pass), so the split needs no communication.
A consumer reads a group's shards in written order and joins each scene's chunks, so that a sample's
views come from the whole scene. An epoch is a fixed number of batches per rank.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from amb3r.errors import DataError, InputError

from .shards import STATS, RawChunk, iter_scene_chunks, read_index, shard_groups
from .views import PAPER_RESOLUTIONS, SampleConfig, build_sample, collate

log = logging.getLogger(__name__)

# DataLoader worker processes of a loader that is not told otherwise (EpochLoader, ShardDataModule): a
# sample's decoding, crops and ground truth run in parallel processes, not in the training process
DEFAULT_NUM_WORKERS = 2


@dataclass
class Source:
    """One dataset: a shard folder with ``index.json`` (``path``) or explicit ``urls`` (local paths,
    ``pipe:`` commands, http), and its mixing weight."""

    name: str
    path: str | None = None
    urls: list[str] = field(default_factory=list)
    weight: float = 1.0

    def shard_urls(self) -> list[str]:
        if self.urls:
            return list(self.urls)
        if self.path is None:
            raise InputError(f"data source {self.name!r} needs a path (shard folder with index.json) or urls")
        return [s["url"] for s in read_index(self.path)["shards"]]


def distributed_info(rank: int | None = None, world_size: int | None = None) -> tuple[int, int]:
    """(rank, world size) from the arguments, torch.distributed, or the RANK / WORLD_SIZE variables."""
    if rank is not None and world_size is not None:
        return rank, world_size
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def consumer_chunks(
    urls: list[str],
    consumer: int,
    n_consumers: int,
    seed: int,
    epoch: int,
    shuffle_buffer: int,
    rng: np.random.Generator,
    max_passes: int | None = None,
) -> Iterator[RawChunk]:
    """Endless (or ``max_passes``) stream of this consumer's chunks from ``urls``, shuffled; each chunk
    carries its whole scene (``chunk.scene``, format 2 shards)."""
    if not urls:
        raise InputError("a data source has no shards")
    groups = shard_groups(urls)
    buf: list[RawChunk] = []
    p = 0
    while max_passes is None or p < max_passes:
        order = np.random.default_rng([seed, epoch, p]).permutation(len(groups))
        got = 0
        if len(groups) >= n_consumers:
            stream = (c for j in order[consumer::n_consumers] for c in iter_scene_chunks(groups[j]))
        else:
            stream = (
                c
                for k, c in enumerate(c for j in order for c in iter_scene_chunks(groups[j]))
                if k % n_consumers == consumer
            )
        for c in stream:
            got += 1
            if shuffle_buffer <= 1:
                yield c
                continue
            if len(buf) < shuffle_buffer:
                buf.append(c)
                continue
            j = int(rng.integers(len(buf)))
            buf[j], c = c, buf[j]
            yield c
        if got == 0:
            raise DataError(
                f"no readable sample for consumer {consumer} in {len(urls)} shard(s) "
                f"(unreadable: {STATS.unreadable_shards[-5:]})"
            )
        # flush at the end of each pass so that a pass is exactly this consumer's share (disjoint from the
        # other consumers' shares even when an epoch needs more than one pass)
        rng.shuffle(buf)
        yield from buf
        buf = []
        p += 1


class MixedStream:
    """Weighted mixture of sources: each draw picks a source with probability ∝ weight."""

    def __init__(
        self,
        sources: list[Source],
        consumer: int,
        n_consumers: int,
        seed: int,
        epoch: int,
        shuffle_buffer: int,
    ):
        self.sources = sources
        w = np.array([s.weight for s in sources], dtype=np.float64)
        if (w < 0).any() or w.sum() <= 0:
            raise InputError(f"mixing weights must be non-negative with a positive sum, got {w.tolist()}")
        self.p = w / w.sum()
        self.rng = np.random.default_rng([seed, epoch, consumer, 17])
        self.iters = [
            consumer_chunks(
                s.shard_urls(),
                consumer,
                n_consumers,
                seed + 1000 * k,
                epoch,
                shuffle_buffer,
                np.random.default_rng([seed, epoch, consumer, k]),
            )
            for k, s in enumerate(sources)
        ]

    def next(self) -> tuple[int, RawChunk]:
        k = int(self.rng.choice(len(self.sources), p=self.p))
        return k, next(self.iters[k])


class ShardTrainingSet(IterableDataset):
    """Batches of ``batch_size`` samples sharing one (frame count, resolution) bucket.

    Args:
        sources: datasets to mix (weights from config).
        samples_per_epoch: samples per epoch over all ranks (the reference: 2000).
        batch_size: samples per batch (per rank).
        views: ``(min, max)`` frames per sample, inclusive.
        resolutions: ``[(W, H), ...]`` buckets (each batch picks one).
        shuffle_buffer: chunks held for shuffling per source and consumer.
        seed: base seed; the epoch is set with :meth:`set_epoch` (done by :class:`EpochLoader`).
        rank, world_size: override the distributed setting (tests).
        sample: :class:`SampleConfig` fields.
        uint8_images: batches carry ``images`` as uint8 (the consumer converts them with
            :func:`amb3r.data.views.float_images`; :class:`amb3r.data.ShardDataModule` does on the device).
        defer_gt: batches carry what the ground truth is made of (``build_sample(defer_gt=True)``); the
            consumer completes them with :func:`amb3r.data.views.complete_ground_truth` (the DataModule
            does on the device).
    """

    def __init__(
        self,
        sources: list[Source | dict],
        samples_per_epoch: int = 2000,
        batch_size: int = 1,
        views: tuple[int, int] = (5, 16),
        resolutions=PAPER_RESOLUTIONS,
        shuffle_buffer: int = 16,
        seed: int = 0,
        rank: int | None = None,
        world_size: int | None = None,
        sample: SampleConfig | dict | None = None,
        max_retries: int = 20,
        uint8_images: bool = False,
        defer_gt: bool = False,
    ):
        super().__init__()
        self.uint8_images, self.defer_gt = bool(uint8_images), bool(defer_gt)
        self.sources = [s if isinstance(s, Source) else Source(**s) for s in sources]
        self.samples_per_epoch, self.batch_size = int(samples_per_epoch), int(batch_size)
        self.views = (int(views[0]), int(views[1]))
        self.resolutions = [tuple(int(x) for x in r) for r in resolutions]
        for w, h in self.resolutions:
            if w % 14 or h % 14:
                log.warning("resolution %dx%d is not a multiple of 14 (the patch size)", w, h)
        self.shuffle_buffer, self.seed = int(shuffle_buffer), int(seed)
        self._rank, self._world = rank, world_size
        self.sample_cfg = sample if isinstance(sample, SampleConfig) else SampleConfig(**(sample or {}))
        self.max_retries = max_retries
        self.epoch = 0
        self.skipped = 0
        self.skip_reasons: Counter[str] = Counter()
        # a bound on draws in a row without a sample (data that is all unusable would otherwise spin)
        self.max_consecutive_failures = max(10 * int(max_retries), 1)
        self.skip_batches = 0  # batches of this rank's epoch already consumed (mid-epoch resume)

    def _skip(self, key: str, exc: Exception) -> None:
        """Count a skipped sample by reason; log the first few of each reason (not one line per draw)."""
        self.skipped += 1
        reason = type(exc).__name__
        self.skip_reasons[reason] += 1
        if self.skip_reasons[reason] <= 5:
            log.warning("skipping sample %s: %s%s", key, exc,
                        " (further skips of this kind are counted, not logged)"
                        if self.skip_reasons[reason] == 5 else "")

    def set_epoch(self, epoch: int, skip_batches: int = 0) -> None:
        """Iterate epoch ``epoch`` next, without its first ``skip_batches`` batches on this rank."""
        self.epoch, self.skip_batches = int(epoch), int(skip_batches)

    def batches_per_rank(self) -> int:
        _, world = distributed_info(self._rank, self._world)
        return max(self.samples_per_epoch // (self.batch_size * world), 1)

    def __len__(self) -> int:
        return self.batches_per_rank()

    def __iter__(self) -> Iterator[dict]:
        # read the epoch and skip now (not when the generator first runs): the loader resets the skip
        return self._iterate(self.epoch, self.skip_batches)

    def _iterate(self, epoch: int, skip_batches: int) -> Iterator[dict]:
        rank, world = distributed_info(self._rank, self._world)
        info = get_worker_info()
        worker, n_workers = (info.id, info.num_workers) if info else (0, 1)
        total = self.batches_per_rank()
        skip_batches = min(skip_batches, total)
        # The DataLoader takes batches from its workers in turn, starting with worker 0, so batch i of an
        # epoch comes from worker i mod n. Resuming at batch `skip_batches`, worker w therefore plays the
        # part (stream, draws) of the original worker (w + skip_batches) mod n, and skips the batches that
        # part had made.
        worker = (worker + skip_batches) % n_workers
        consumer, n_consumers = rank * n_workers + worker, world * n_workers
        mine = total // n_workers + (1 if worker < total % n_workers else 0)
        skip = len(range(worker, skip_batches, n_workers))
        mix = MixedStream(self.sources, consumer, n_consumers, self.seed, epoch, self.shuffle_buffer)
        rng = np.random.default_rng([self.seed, epoch, consumer, 99])
        failures = 0  # draws in a row that gave no sample: nothing usable -> stop, not spin
        for b in range(mine):
            dry = b < skip  # replayed (same draws, same retries) but not built nor yielded
            n_views = int(rng.integers(self.views[0], self.views[1] + 1))
            size = self.resolutions[int(rng.integers(len(self.resolutions)))]
            batch = []
            while len(batch) < self.batch_size:
                k, chunk = mix.next()
                for _attempt in range(self.max_retries):
                    try:
                        s = build_sample(chunk, n_views, size, rng, self.sample_cfg, dry, self.uint8_images,
                                         self.defer_gt)  # fmt: skip
                        if not dry:
                            s["source"] = self.sources[k].name
                        batch.append(s)
                        failures = 0
                        break
                    except (DataError, ValueError, KeyError, OSError) as exc:
                        # the reference retries a bad sample; a chunk that keeps failing is dropped
                        self._skip(chunk.key, exc)
                        failures += 1
                        if failures >= self.max_consecutive_failures:
                            raise DataError(
                                f"no usable training sample in {failures} draws in a row (sources "
                                f"{[src.name for src in self.sources]}; skipped {self.skipped} samples: "
                                f"{dict(self.skip_reasons)}); last: {chunk.key}: {exc}. Check the shards "
                                "(e.g. depth that is all NaN or zero) or data.views / data.resolutions"
                            ) from None
                        k, chunk = mix.next()
            if dry:
                continue
            out = collate(batch)
            # per-worker counters of what was skipped so far (workers cannot share a counter)
            out["data_stats"] = {
                "skipped_samples": self.skipped,
                "corrupt_samples": STATS.corrupt_samples,
                "corrupt_shards": STATS.corrupt_shards,
                "unreadable_shards": len(STATS.unreadable_shards),
                "skip_reasons": dict(self.skip_reasons),
                "worker": consumer,
            }
            yield out


class EpochLoader(DataLoader):
    """A DataLoader that advances its dataset's epoch every time it is iterated (new shuffles each epoch,
    workers included, without a callback), and knows where it is for an exact resume.

    The resume API (what :class:`amb3r.data.ShardDataModule` stores in checkpoints):

    * :attr:`next_epoch` / :attr:`epoch`: the epoch the next / the latest iteration runs;
    * :meth:`count_batch` (called once per batch the training step consumed) and :attr:`batches_done`:
      the batches of :attr:`epoch` this rank has trained on, the skipped ones included;
    * :meth:`resume`: the next iteration runs epoch ``epoch`` without its first ``skip_batches`` batches
      of this rank, exactly those an earlier run of the epoch consumed (same samples, same order).

    Args:
        dataset: the training set (its epoch is set on every iteration).
        start_epoch, skip_batches: the first iteration (as :meth:`resume`).
        fixed_epoch: iterate this epoch every time instead of advancing (validation: the same samples).
        num_workers: defaults to :data:`DEFAULT_NUM_WORKERS` (0: samples are built in this process).
        **kw: :class:`torch.utils.data.DataLoader` arguments (``batch_size`` is the dataset's).
    """

    def __init__(
        self,
        dataset: ShardTrainingSet,
        start_epoch: int = 0,
        skip_batches: int = 0,
        fixed_epoch: int | None = None,
        num_workers: int = DEFAULT_NUM_WORKERS,
        **kw,
    ):
        super().__init__(dataset, batch_size=None, num_workers=num_workers, **kw)
        self.fixed_epoch = None if fixed_epoch is None else int(fixed_epoch)
        self._next, self._skip = int(start_epoch), int(skip_batches)
        self._epoch: int | None = None
        self._done = 0

    @property
    def next_epoch(self) -> int:
        """The epoch the next iteration runs."""
        return self._next if self.fixed_epoch is None else self.fixed_epoch

    @property
    def epoch(self) -> int | None:
        """The epoch of the latest iteration (None before the first)."""
        return self._epoch

    @property
    def batches_done(self) -> int:
        """Batches of :attr:`epoch` consumed on this rank: those skipped on resume plus those counted."""
        return self._done

    def count_batch(self) -> None:
        """One more batch of the current epoch was consumed (trained on)."""
        self._done += 1

    def resume(self, epoch: int, skip_batches: int = 0) -> None:
        """The next iteration runs epoch ``epoch`` without its first ``skip_batches`` batches (this rank)."""
        self._next, self._skip = int(epoch), int(skip_batches)

    def __iter__(self):
        epoch, skip = self.next_epoch, self._skip
        self.dataset.set_epoch(epoch, skip)
        self._epoch, self._done = epoch, skip
        if self.fixed_epoch is None:
            self._next += 1
        try:
            return super().__iter__()  # workers get a copy of the dataset, skip included
        finally:
            self._skip = 0
            self.dataset.skip_batches = 0


def shard_folder_sources(root: str | Path) -> list[Source]:
    """Every sub-folder of ``root`` with an ``index.json`` as a source of weight 1."""
    root = Path(root)
    return [Source(p.parent.name, path=str(p.parent)) for p in sorted(root.glob("*/index.json"))]

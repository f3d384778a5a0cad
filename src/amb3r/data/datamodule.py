"""The LightningDataModule that training uses, configured from ``conf/data/*.yaml``."""

from __future__ import annotations

import logging
from typing import Any

import lightning as L

from .stream import DEFAULT_NUM_WORKERS, EpochLoader, ShardTrainingSet, Source
from .views import PAPER_RESOLUTIONS, complete_ground_truth, float_images

log = logging.getLogger(__name__)


class ShardDataModule(L.LightningDataModule):
    """Train (and optional validation) streams of mixed shard sources.

    Args:
        train: sources ``[{name, path | urls, weight}, ...]`` of the training mixture.
        val: sources of the validation set (optional; no mixing weights needed).
        samples_per_epoch / val_samples: samples per epoch over all ranks.
        batch_size, num_workers, views ``[min, max]``, resolutions ``[[W, H], ...]``, val_views,
        val_resolution, shuffle_buffer, seed, sample (``SampleConfig`` fields), pin_memory.
    """

    def __init__(
        self,
        train: list[dict],
        val: list[dict] | None = None,
        samples_per_epoch: int = 2000,
        val_samples: int = 64,
        batch_size: int = 1,
        num_workers: int = DEFAULT_NUM_WORKERS,
        views: tuple[int, int] = (5, 16),
        resolutions: Any = PAPER_RESOLUTIONS,
        val_views: int = 8,
        val_resolution: tuple[int, int] = (518, 392),
        shuffle_buffer: int = 16,
        seed: int = 0,
        sample: dict | None = None,
        pin_memory: bool = False,
    ):
        super().__init__()
        self.save_hyperparameters()  # -> self.hparams, stored in checkpoints and logged
        self.train_set: ShardTrainingSet | None = None
        self.val_set: ShardTrainingSet | None = None
        self._train_loader: EpochLoader | None = None
        self._resume_at: tuple[int, int] = (0, 0)  # (epoch, batches done) from load_state_dict

    def _sources(self, items: list[dict]) -> list[Source]:
        return [Source(**dict(s)) for s in items]

    def setup(self, stage: str | None = None) -> None:
        c = self.hparams
        sample = dict(c["sample"] or {})
        self.train_set = ShardTrainingSet(
            self._sources(c["train"]),
            c["samples_per_epoch"],
            c["batch_size"],
            tuple(c["views"]),
            [tuple(r) for r in c["resolutions"]],
            c["shuffle_buffer"],
            c["seed"],
            sample=sample,
            uint8_images=True,
            defer_gt=True,
        )
        if c["val"]:
            # validation: fixed frame count and resolution, no jitter, the same samples every epoch
            vs = {k: v for k, v in sample.items() if k not in ("jitter_p", "grayscale_p")}
            self.val_set = ShardTrainingSet(
                self._sources(c["val"]),
                c["val_samples"],
                c["batch_size"],
                (c["val_views"], c["val_views"]),
                [tuple(c["val_resolution"])],
                1,
                c["seed"] + 1,
                sample=vs,
                uint8_images=True,
                defer_gt=True,
            )

    def _loader(self, ds: ShardTrainingSet, **resume: Any) -> EpochLoader:
        c = self.hparams
        return EpochLoader(ds, num_workers=c["num_workers"], pin_memory=c["pin_memory"],
                           persistent_workers=False, **resume)  # fmt: skip

    def train_dataloader(self) -> EpochLoader:
        if self.train_set is None:
            self.setup("fit")
        # a re-created loader (reload_dataloaders_every_n_epochs) continues where the last one stopped
        if self._train_loader is not None:
            start, skip = self._train_loader.next_epoch, 0
        else:
            start, skip = self._resume_at
        self._train_loader = self._loader(self.train_set, start_epoch=start, skip_batches=skip)
        return self._train_loader

    def on_after_batch_transfer(self, batch: Any, dataloader_idx: int) -> Any:
        """Count the training batches (Lightning calls this once per batch, right before its step), and
        finish the batch where it is (on the GPU in a GPU run): the images, handed over as uint8, into
        float32 in [0, 1], and the ground truth made from the depth and poses (the points never cross
        between processes; 4x fewer bytes from the workers and to the device in all)."""
        trainer = self.trainer
        if self._train_loader is not None and (trainer is None or trainer.training):
            self._train_loader.count_batch()
        if isinstance(batch, dict) and "images" in batch:
            batch["images"] = float_images(batch["images"])
            complete_ground_truth(batch)
        return batch

    def _epoch_length(self) -> float:
        """Training batches in an epoch of this rank (``limit_train_batches`` may shorten it)."""
        assert self.train_set is not None
        total = float(self.train_set.batches_per_rank())
        trainer = self.trainer
        if trainer is not None and trainer.num_training_batches is not None:
            total = min(total, float(trainer.num_training_batches))
        return total

    def state_dict(self) -> dict[str, Any]:
        """What defines the training order from here on: the next epoch the loader starts (its shard
        permutations, shuffle buffers and view draws are all seeded by ``(seed, epoch)``), the seed, and
        for a checkpoint taken mid-epoch the epoch in progress and how many of its batches this rank has
        trained on (:attr:`EpochLoader.batches_done`). Lightning stores this in checkpoints and restores
        it before calling :meth:`train_dataloader`; a mid-epoch resume then replays the epoch's draws
        without building the consumed batches (same samples, same order as an uninterrupted run)."""
        seed = int(self.hparams["seed"])
        loader = self._train_loader
        if loader is None:  # restored but not iterated yet: the restored position
            epoch, done = self._resume_at
            extra = {"epoch_in_progress": epoch, "batches_done": done} if done else {}
            return {"next_epoch": epoch + 1 if done else epoch, "seed": seed, **extra}
        state = {"next_epoch": loader.next_epoch, "seed": seed}
        if loader.epoch is not None and 0 < loader.batches_done < self._epoch_length():
            state.update(epoch_in_progress=loader.epoch, batches_done=loader.batches_done)
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Resume the data order (see :meth:`state_dict`)."""
        if "next_epoch" not in state_dict:
            log.warning("datamodule state has no 'next_epoch' (older checkpoint); data order restarts at 0")
            return
        seed = int(self.hparams["seed"])
        if int(state_dict.get("seed", seed)) != seed:
            log.warning("resuming with data seed %s but the checkpoint used %s: the data order differs",
                        seed, state_dict["seed"])  # fmt: skip
        if "epoch_in_progress" in state_dict:
            self._resume_at = (int(state_dict["epoch_in_progress"]), int(state_dict["batches_done"]))
        else:
            self._resume_at = (int(state_dict["next_epoch"]), 0)
        if self._train_loader is not None:
            self._train_loader.resume(*self._resume_at)

    def val_dataloader(self) -> EpochLoader | list:
        if self.train_set is None:
            self.setup("validate")
        if self.val_set is None:
            return []
        return self._loader(self.val_set, fixed_epoch=0)  # validation: the same epoch every time

"""The training loop: AdamW with warm-up and cosine decay, checkpoints with resume, a CSV scalar
log, a progress bar, DDP under ``torchrun`` (gloo on CPU, nccl on GPU) and bfloat16 autocast on
GPU.

Output folder: ``config.json`` (resolved configuration), ``log.csv`` (scalars every
``log_every`` steps), ``last.pt`` (latest checkpoint; a rerun with the same folder resumes).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from vsrd.data.sequence import Sequence
from vsrd.detector.checkpoint import (
    CHECKPOINT_NAME,
    checkpoint_state,
    read_checkpoint,
    save_checkpoint,
)
from vsrd.detector.config import DetectorConfig, TrainConfig, config_to_dict
from vsrd.detector.dataset import DetectionDataset, find_labelled_frames, select_fraction
from vsrd.detector.loss import detector_loss
from vsrd.detector.model import MonocularDetector

log = logging.getLogger(__name__)

LOGGED_TERMS: tuple[str, ...] = (
    "loss", "heatmap", "box", "size", "location", "orientation", "depth", "offset", "box2d",
    "orientation_bin", "orientation_residual", "confidence", "positives",
)
"""Loss terms written to ``log.csv`` (means over the logging interval)."""


@dataclass(frozen=True)
class Process:
    """Where this process runs in a (possibly single-process) job."""

    rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def start_process() -> Process:
    """Join the ``torchrun`` process group when ``WORLD_SIZE`` > 1 (nccl on GPU, gloo on CPU)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if torch.cuda.is_available():
        torch.cuda.set_device(local_rank)
        device = torch.device("cuda", local_rank)
    else:
        device = torch.device("cpu")
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return Process(rank, world_size, device)


def learning_rate_factor(step: int, config: TrainConfig) -> float:
    """Linear warm-up to 1, then cosine decay to ``final_lr_fraction`` at ``steps``."""
    if config.warmup_steps > 0 and step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    span = max(config.steps - config.warmup_steps, 1)
    progress = min(max(step - config.warmup_steps, 0) / span, 1.0)
    cosine = 0.5 * (1 + math.cos(math.pi * progress))
    return config.final_lr_fraction + (1 - config.final_lr_fraction) * cosine


def _batches(
    loader: DataLoader, sampler: DistributedSampler, dataset: DetectionDataset, epoch: int
) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
    """Endless batches, re-shuffling and re-drawing augmentation every epoch."""
    while True:
        sampler.set_epoch(epoch)
        dataset.set_epoch(epoch)
        for batch in loader:
            yield epoch, batch
        epoch += 1


def train_detector(
    sequences: list[Sequence],
    labels_root: Path,
    out: Path,
    config: DetectorConfig,
    train: TrainConfig,
    init: Path | None = None,
) -> Path:
    """Train on the labelled frames of ``sequences``; returns the final checkpoint path.

    Resumes from ``out/last.pt`` when present (same run continued); otherwise starts from the
    weights of ``init`` (fine-tuning) or from scratch.
    """
    process = start_process()
    out = Path(out)
    torch.manual_seed(train.seed)
    frames = select_fraction(
        find_labelled_frames(sequences, labels_root), train.fraction, train.fraction_seed
    )
    dataset = DetectionDataset(
        sequences, frames, config.input, config.model, config.targets, config.augment, train.seed,
        cache_images=train.cache_images,
    )
    if process.is_main:
        log.info("training on %d frames, input %dx%d", len(frames), *dataset.input_size)
    sampler = DistributedSampler(
        dataset, num_replicas=process.world_size, rank=process.rank, shuffle=True,
        seed=train.seed, drop_last=False,
    )
    loader = DataLoader(
        dataset, batch_size=train.batch_size, sampler=sampler, num_workers=train.workers,
        pin_memory=process.device.type == "cuda", drop_last=False,
        persistent_workers=False,
    )

    model = MonocularDetector(config.model).to(process.device)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=train.learning_rate, weight_decay=train.weight_decay
    )
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: learning_rate_factor(step, train)
    )
    checkpoint_path = out / CHECKPOINT_NAME
    step, epoch = 0, 0
    if checkpoint_path.is_file():
        state = read_checkpoint(checkpoint_path)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        step, epoch = int(state["step"]), int(state.get("epoch", 0))
        model.frozen_batch_norm = bool(state.get("frozen_batch_norm", False))
        if process.is_main:
            log.info("resuming %s at step %d", checkpoint_path, step)
    elif init is not None:
        state = read_checkpoint(init)
        model.load_state_dict(state["model"])
        model.frozen_batch_norm = bool(state.get("frozen_batch_norm", False))
        if process.is_main:
            log.info("initialised from %s", init)
    elif model.load_pretrained_backbone() and process.is_main:
        log.info("backbone initialised from the EfficientNet-Lite0 ImageNet weights")

    if process.is_main:
        out.mkdir(parents=True, exist_ok=True)
        resolved = {"detector": config_to_dict(config), "train": config_to_dict(train),
                    "labels": str(labels_root), "init": str(init) if init else None,
                    "sequences": [s.name for s in sequences], "frames": len(frames)}
        (out / "config.json").write_text(json.dumps(resolved, indent=2))

    network: torch.nn.Module = model
    if process.world_size > 1:
        network = DistributedDataParallel(
            model, device_ids=[process.device.index] if process.device.type == "cuda" else None
        )
    autocast = process.device.type == "cuda" and train.mixed_precision
    logger = _ScalarLog(out / "log.csv", enabled=process.is_main)
    progress = tqdm(total=train.steps, initial=step, disable=not (train.progress and process.is_main),
                    desc="train", dynamic_ncols=True)
    batches = _batches(loader, sampler, dataset, epoch)
    network.train()
    started = time.perf_counter()
    images_seen = 0
    while step < train.steps:
        epoch, batch = next(batches)
        batch = {k: v.to(process.device, non_blocking=True) for k, v in batch.items()}
        with torch.autocast(process.device.type, dtype=torch.bfloat16, enabled=autocast):
            outputs = network(batch["image"])
        terms = detector_loss(
            outputs, batch, batch["intrinsics"], config.model, config.loss,
            confidence_weighting=train.confidence_weighting,
        )
        optimizer.zero_grad(set_to_none=True)
        terms["loss"].backward()
        if train.gradient_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), train.gradient_clip)
        optimizer.step()
        scheduler.step()
        step += 1
        images_seen += batch["image"].shape[0] * process.world_size
        logger.accumulate({name: float(terms[name].detach()) for name in LOGGED_TERMS})
        if step % train.log_every == 0 or step == train.steps:
            elapsed = time.perf_counter() - started
            row = logger.flush(step, scheduler.get_last_lr()[0], images_seen / max(elapsed, 1e-9))
            progress.set_postfix(loss=f"{row['loss']:.3f}")
        progress.update(1)
        if process.is_main and (step % train.checkpoint_every == 0 or step == train.steps):
            save_checkpoint(
                checkpoint_path,
                checkpoint_state(model, config, step, optimizer, scheduler,
                                 {"epoch": epoch, "frozen_batch_norm": model.frozen_batch_norm}),
            )
    progress.close()
    if process.world_size > 1:
        dist.barrier()
    return checkpoint_path


class _ScalarLog:
    """Means of scalars over each logging interval, appended as rows of a CSV file."""

    def __init__(self, path: Path, enabled: bool) -> None:
        self.path = path
        self.enabled = enabled
        self.sums: dict[str, float] = {}
        self.count = 0

    def accumulate(self, values: dict[str, float]) -> None:
        for name, value in values.items():
            self.sums[name] = self.sums.get(name, 0.0) + value
        self.count += 1

    def flush(self, step: int, learning_rate: float, images_per_second: float) -> dict[str, float]:
        row = {name: value / max(self.count, 1) for name, value in self.sums.items()}
        self.sums, self.count = {}, 0
        if self.enabled:
            fields = ["step", "learning_rate", "images_per_second", *LOGGED_TERMS]
            new = not self.path.is_file()
            with self.path.open("a", newline="") as stream:
                writer = csv.DictWriter(stream, fieldnames=fields)
                if new:
                    writer.writeheader()
                writer.writerow({"step": step, "learning_rate": learning_rate,
                                 "images_per_second": round(images_per_second, 3), **row})
        return row

"""The data a stage trains and validates on: its datasets, their DataLoaders, and the workers' setup.

A stage's dataset reads the maps its task needs (and edge labels for stage 1, ground truth when
the supervised loss is on or for validation); a loader batches a given order of sample indices
(prism.train.schedule.epoch_order's, for training) in spawned workers that leave Ctrl-C to the
main process.
"""

from __future__ import annotations

import signal

import torch
from torch.utils.data import DataLoader

from prism.train.config import TrainConfig
from prism.train.data import ManifestDataset, collate
from prism.train.task import EdgeNetTask


def worker_init(_: int) -> None:
    """A DataLoader worker's setup: one thread for OpenCV and torch, Ctrl-C ignored."""
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    # Ctrl-C reaches the whole process group: a worker that died of it would break the loader
    # before the main process could save last.pt. The main process alone handles it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def stage_dataset(manifest, task: torch.nn.Module, config: TrainConfig, ground_truth: bool = False) -> ManifestDataset:
    """The samples of `manifest` as `task` reads them, with ground truth when the supervised loss
    is on or `ground_truth` asks (validation measures depth against it)."""
    return ManifestDataset(
        manifest,
        maps=task.required_maps,
        size=config.data.size,
        ground_truth=config.loss.supervised_weight > 0 or ground_truth,
        edge_labels=isinstance(task, EdgeNetTask),
    )


def stage_loader(dataset: ManifestDataset, order: list[int], config: TrainConfig, device: torch.device,
                 train: bool = True) -> DataLoader:
    """Batches of `order`; training drops a last partial batch (BatchNorm), validation keeps it."""
    workers = config.data.workers
    return DataLoader(
        dataset,
        batch_size=config.optim.batch_size,
        sampler=order,
        num_workers=workers,
        collate_fn=collate,
        pin_memory=device.type == "cuda",
        drop_last=train and len(order) >= config.optim.batch_size,
        worker_init_fn=worker_init if workers else None,
        multiprocessing_context="spawn" if workers else None,
        persistent_workers=False,
    )

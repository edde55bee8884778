"""Training checkpoints: network weights, optimiser state, progress and the label spaces, resumable anywhere.

A *compact* checkpoint (the one committed under services/perception/models/) keeps the optimiser moments
in bfloat16 so weights + state fit the repository's 20 MB file limit; they are restored as float32.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from services.perception.training.network import NetConfig

FORMAT = "timesight-sg-checkpoint/1"


@dataclass
class Checkpoint:
    net_config: NetConfig
    model_state: dict[str, torch.Tensor]
    class_names: list[str]
    thing_class_ids: list[int]
    predicate_names: list[str]
    input_size: tuple[int, int]  # (height, width) pixels
    step: int = 0
    epoch: int = 0
    images_seen: int = 0
    optimizer_state: dict[str, Any] | None = None
    train_args: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, float]] = field(default_factory=list)


def _cast_optimizer(state: dict[str, Any], dtype: torch.dtype) -> dict[str, Any]:
    out = {"param_groups": state["param_groups"], "state": {}}
    for k, v in state["state"].items():
        out["state"][k] = {
            name: t.to(dtype) if isinstance(t, torch.Tensor) and t.is_floating_point() and t.ndim > 0 else t
            for name, t in v.items()
        }
    return out


def save_checkpoint(ckpt: Checkpoint, path: Path, compact: bool = False) -> Path:
    """Write atomically (temp file + rename) so an interrupted save never corrupts the last checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    optim = ckpt.optimizer_state
    if optim is not None and compact:
        optim = _cast_optimizer(optim, torch.bfloat16)
    payload = {
        "format": FORMAT,
        "net_config": ckpt.net_config.to_dict(),
        "model_state": ckpt.model_state,
        "class_names": ckpt.class_names,
        "thing_class_ids": ckpt.thing_class_ids,
        "predicate_names": ckpt.predicate_names,
        "input_size": list(ckpt.input_size),
        "step": ckpt.step,
        "epoch": ckpt.epoch,
        "images_seen": ckpt.images_seen,
        "optimizer_state": optim,
        "train_args": ckpt.train_args,
        "history": ckpt.history,
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: Path) -> Checkpoint:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not a {FORMAT} checkpoint (format {payload.get('format')!r})")
    optim = payload["optimizer_state"]
    if optim is not None:
        optim = _cast_optimizer(optim, torch.float32)
    return Checkpoint(
        net_config=NetConfig.from_dict(payload["net_config"]),
        model_state=payload["model_state"],
        class_names=list(payload["class_names"]),
        thing_class_ids=list(payload["thing_class_ids"]),
        predicate_names=list(payload["predicate_names"]),
        input_size=(int(payload["input_size"][0]), int(payload["input_size"][1])),
        step=int(payload["step"]),
        epoch=int(payload["epoch"]),
        images_seen=int(payload["images_seen"]),
        optimizer_state=optim,
        train_args=dict(payload["train_args"]),
        history=list(payload["history"]),
    )

"""Train the scene-graph network on timesight-psg exports, with checkpoints, resume and shipping.

``python -m services.perception.training.train --data data/psg-train`` (``make train ARGS=...``) resumes
from ``--run``/latest.pt, else from the committed ``services/perception/models/checkpoint.pt``, else
starts fresh; it saves every ``--checkpoint-minutes`` and, with ``--ship``, refreshes the committed
checkpoint and the exported fp32 ONNX model every ``--ship-minutes`` and at the end.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from services.perception.training.cache import TrainArrays, build_cache
from services.perception.training.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from services.perception.training.export import contract_metadata, export_onnx
from services.perception.training.losses import LossWeights, Target, set_loss
from services.perception.training.network import NetConfig, SceneGraphNet, count_parameters
from shared.vocabulary import CLASSES, PREDICATES, THING_CLASSES

log = logging.getLogger(__name__)

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"
SHIPPED_CHECKPOINT = MODELS_DIR / "checkpoint.pt"
SHIPPED_FP32 = MODELS_DIR / "scene_graph_fp32.onnx"
DEFAULT_TOTAL_STEPS = 30000
DEFAULT_SIZE = (384, 480)  # the shipped model's input: `make train` resumes from its checkpoint


def parse_size(text: str) -> tuple[int, int]:
    h, _, w = text.lower().partition("x")
    size = (int(h), int(w))
    if size[0] % 32 or size[1] % 32:
        raise argparse.ArgumentTypeError(f"--size {text}: height and width must be multiples of 32")
    return size


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.perception.training.train", description=__doc__)
    p.add_argument("--data", type=Path, action="append", help="export dir (repeatable; default data/psg-train)")
    p.add_argument("--run", type=Path, default=Path("runs/sg"), help="run dir: latest.pt and the frame cache")
    p.add_argument(
        "--size", type=parse_size, default=DEFAULT_SIZE, help="input HxW, multiples of 32 (default: %(default)s)"
    )
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument(
        "--total-steps",
        type=int,
        help=f"cosine learning-rate horizon and last step (default: the resumed run's, else {DEFAULT_TOTAL_STEPS})",
    )
    p.add_argument("--warmup-steps", type=int, default=300)
    p.add_argument("--max-steps", type=int, help="stop after this many steps in this invocation")
    p.add_argument("--max-minutes", type=float, help="stop after this many minutes in this invocation")
    p.add_argument("--checkpoint-minutes", type=float, default=5.0)
    p.add_argument("--resume", default="auto", help="auto | none | PATH")
    p.add_argument("--ship", action="store_true", help="refresh the committed checkpoint + fp32 ONNX model")
    p.add_argument("--ship-dir", type=Path, default=MODELS_DIR)
    p.add_argument("--ship-minutes", type=float, default=40.0)
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--queries", type=int, default=32)
    p.add_argument("--no-progress", action="store_true")
    return p


def lr_at(step: int, args: argparse.Namespace) -> float:
    if step < args.warmup_steps:
        return float(args.lr * (step + 1) / args.warmup_steps)
    t = min(1.0, (step - args.warmup_steps) / max(1, args.total_steps - args.warmup_steps))
    return float(args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t))))


def make_batch(arrays: TrainArrays, idx: np.ndarray, rng: np.random.Generator) -> tuple[torch.Tensor, list[Target]]:
    """Images (B, 3, H, W) float 0..255 with flip and photometric jitter, and their targets."""
    images = np.asarray(arrays.images[idx], dtype=np.float32)
    segs = np.asarray(arrays.seg[idx])
    flip = rng.random(len(idx)) < 0.5
    images[flip] = images[flip, :, ::-1]
    segs[flip] = segs[flip, :, ::-1]
    gain = rng.uniform(0.75, 1.25, (len(idx), 1, 1, 3)).astype(np.float32)
    bias = rng.uniform(-20, 20, (len(idx), 1, 1, 1)).astype(np.float32)
    images = np.clip(images * gain + bias, 0, 255)
    targets = []
    for b, i in enumerate(idx.tolist()):
        seg = segs[b]
        present = np.unique(seg[seg >= 0]).astype(np.int64)
        classes = arrays.classes_of(i).astype(np.int64)[present]
        masks = (seg[None] == present[:, None, None]).astype(np.float32)
        remap = np.full(len(arrays.classes_of(i)) + 1, -1, np.int64)
        remap[present] = np.arange(present.size)
        rels = arrays.relations_of(i).astype(np.int64)
        if rels.size:
            s, o = remap[rels[:, 0]], remap[rels[:, 2]]
            ok = (s >= 0) & (o >= 0)
            rels = np.stack([s[ok], rels[ok, 1], o[ok]], axis=1)
        targets.append(
            Target(torch.from_numpy(classes), torch.from_numpy(masks), torch.from_numpy(rels.reshape(-1, 3)))
        )
    x = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2)))
    return x, targets


def initial_checkpoint(args: argparse.Namespace) -> Checkpoint | None:
    if args.resume == "none":
        return None
    if args.resume != "auto":
        return load_checkpoint(Path(args.resume))
    for path in (args.run / "latest.pt", args.ship_dir / "checkpoint.pt"):
        if path.exists():
            ckpt = load_checkpoint(path)
            if ckpt.input_size == tuple(args.size) and ckpt.net_config.num_queries == args.queries:
                log.info("resuming from %s (step %d, %d images seen)", path, ckpt.step, ckpt.images_seen)
                return ckpt
            log.warning("not resuming from %s: it was trained at %s", path, ckpt.input_size)
    return None


def ship(net: SceneGraphNet, ckpt: Checkpoint, ship_dir: Path) -> None:
    """Write the compact checkpoint and the fp32 ONNX export into ``ship_dir`` (the committed model dir)."""
    save_checkpoint(ckpt, ship_dir / "checkpoint.pt", compact=True)
    h, w = ckpt.input_size
    meta = contract_metadata(
        net, ckpt.class_names, ckpt.thing_class_ids, ckpt.predicate_names, h, w, f"timesight-sg-{h}x{w}"
    )
    export_onnx(net, ship_dir / SHIPPED_FP32.name, h, w, meta)
    net.train()
    log.info("shipped step %d to %s", ckpt.step, ship_dir)


def train(args: argparse.Namespace) -> Checkpoint:
    """Run the loop until --max-steps/--max-minutes/--total-steps; returns the final checkpoint (blocks)."""
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    roots = args.data or [Path("data/psg-train")]
    class_names, predicate_names = list(CLASSES), list(PREDICATES)
    thing_ids = [class_names.index(c) for c in THING_CLASSES]
    h, w = args.size
    arrays = build_cache(
        roots, h, w, 4, class_names, predicate_names, args.run / "cache", progress=not args.no_progress
    )
    ckpt = initial_checkpoint(args)
    if args.total_steps is None:
        args.total_steps = int((ckpt.train_args.get("total_steps") if ckpt else None) or DEFAULT_TOTAL_STEPS)
    cfg = ckpt.net_config if ckpt else NetConfig(len(class_names), len(predicate_names), num_queries=args.queries)
    net = SceneGraphNet(cfg)
    if ckpt:
        net.load_state_dict(ckpt.model_state)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    if ckpt and ckpt.optimizer_state:
        opt.load_state_dict(ckpt.optimizer_state)
    step = ckpt.step if ckpt else 0
    epoch = ckpt.epoch if ckpt else 0
    seen = ckpt.images_seen if ckpt else 0
    history: list[dict[str, float]] = ckpt.history if ckpt else []
    train_args = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    train_args["data"] = [str(r) for r in roots]
    log.info("training %d params on %d frames at %dx%d from step %d", count_parameters(net), len(arrays), h, w, step)

    def snapshot() -> Checkpoint:
        return Checkpoint(
            net_config=cfg,
            model_state={k: v.detach().clone() for k, v in net.state_dict().items()},
            class_names=class_names,
            thing_class_ids=thing_ids,
            predicate_names=predicate_names,
            input_size=(h, w),
            step=step,
            epoch=epoch,
            images_seen=seen,
            optimizer_state=opt.state_dict(),
            train_args=train_args,
            history=history,
        )

    weights = LossWeights()
    rng = np.random.default_rng([args.seed, epoch])
    order = rng.permutation(len(arrays))
    pos = (seen % max(len(arrays), 1)) // args.batch * args.batch
    start = time.monotonic()
    last_ckpt = last_ship = start
    stop_step = args.total_steps if args.max_steps is None else min(args.total_steps, step + args.max_steps)
    bar = tqdm(total=stop_step, initial=step, desc="train", disable=args.no_progress, unit="step")
    running: dict[str, float] = {}
    net.train()
    with _stop_on_signals() as stop:
        while step < stop_step and not stop.is_set():
            if args.max_minutes is not None and time.monotonic() - start > args.max_minutes * 60:
                break
            if pos + args.batch > len(order):
                epoch += 1
                rng = np.random.default_rng([args.seed, epoch])
                order, pos = rng.permutation(len(arrays)), 0
            idx = np.sort(order[pos : pos + args.batch])
            pos += args.batch
            x, targets = make_batch(arrays, idx, rng)
            for group in opt.param_groups:
                group["lr"] = lr_at(step, args)
            cls, masks, pairs, rel, aux = net(x, aux=True)
            loss, parts = set_loss(cls, masks, pairs, rel, targets, weights)
            for a_cls, a_masks, a_rel in aux:
                loss = loss + set_loss(a_cls, a_masks, pairs, a_rel, targets, weights)[0]
            opt.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            step += 1
            seen += len(idx)
            parts["loss"] = float(loss.detach())
            running = {k: 0.95 * running.get(k, v) + 0.05 * v for k, v in parts.items()}
            bar.update()
            bar.set_postfix(loss=f"{running['loss']:.3f}", rel=f"{running['rel']:.3f}", epoch=epoch)
            if step % 50 == 0:
                history.append({"step": step, "images": seen, **running})
            now = time.monotonic()
            if now - last_ckpt > args.checkpoint_minutes * 60:
                save_checkpoint(snapshot(), args.run / "latest.pt")
                last_ckpt = now
            if args.ship and now - last_ship > args.ship_minutes * 60:
                ship(net, snapshot(), args.ship_dir)
                last_ship = now
    bar.close()
    if stop.is_set():
        log.info("stopping at step %d on a signal; saving the checkpoint to resume from", step)
    final = snapshot()
    save_checkpoint(final, args.run / "latest.pt")
    if args.ship:
        ship(net, final, args.ship_dir)
    elapsed = time.monotonic() - start
    log.info("stopped at step %d (epoch %d, %d images) after %.1f min", step, epoch, seen, elapsed / 60)
    return final


@contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """While training, SIGINT (Ctrl-C) and SIGTERM end the loop after the current step, and the run then
    saves its checkpoint. Only in the main thread (elsewhere signals keep their handlers); restored after."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    signals = (signal.SIGINT, signal.SIGTERM)
    before = {sig: signal.getsignal(sig) for sig in signals}
    for sig in signals:
        signal.signal(sig, lambda *_: stop.set())
    try:
        yield stop
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    train(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

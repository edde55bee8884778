"""Dataset reader, matcher, losses, metrics, and a few-step train -> resume -> export -> INT8 smoke run."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from services.perception.model import SceneGraphModel
from services.perception.postprocess import SceneGraph, SGEntity, SGRelation
from services.perception.training.checkpoint import load_checkpoint
from services.perception.training.dataset import DatasetError, PSGExport
from services.perception.training.evaluate import SceneGraphEvaluator
from services.perception.training.export import (
    ENTITY_SCORES,
    activation_matmuls,
    calibration_images,
    quantize_int8,
    tune_thresholds,
)
from services.perception.training.losses import LossWeights, Target, relation_targets, set_loss
from services.perception.training.matcher import hungarian_match
from services.perception.training.network import NetConfig, SceneGraphNet
from services.perception.training.synthetic import write_synthetic_export
from services.perception.training.train import SHIPPED_CHECKPOINT, build_parser, train
from shared.vocabulary import CLASSES, PREDICATES, THING_CLASSES

H, W = 64, 96


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_export(tmp_path_factory.mktemp("psg"), 12, H, W, np.random.default_rng(7))


def test_reader_maps_labels_merges_stuff_and_relations(export_dir: Path) -> None:
    ds = PSGExport(export_dir, list(CLASSES), list(PREDICATES))
    assert len(ds) == 12 and ds.meta.camera.width == W
    frame = ds.frame(0)
    assert frame.rgb.shape == (H, W, 3) and frame.depth_m.shape == (H, W)
    labels = [s.label for s in frame.segments]
    assert labels[:3] == ["wall", "floor", "table"]
    stack = np.stack([s.mask for s in frame.segments])
    assert stack.sum(0).max() == 1  # panoptic: each pixel in at most one segment
    on = PREDICATES.index("on")
    assert (2, on, 1) in frame.relations  # table on floor
    assert np.nanmax(frame.depth_m) == pytest.approx(4.0)


def test_reader_merges_stuff_segments_and_drops_unknown_labels(export_dir: Path) -> None:
    ds = PSGExport(export_dir, list(CLASSES), list(PREDICATES))
    pan = np.array([[1, 2, 3, 4]], np.uint16)
    ann = {
        "segments": [
            {"id": 1, "label": "wall", "isthing": False},
            {"id": 2, "label": "wall", "isthing": False},
            {"id": 3, "label": "unicorn", "isthing": True},
            {"id": 4, "label": "cup", "isthing": True},
        ],
        "relations": [
            {"subject": 4, "predicate": "next to", "object": 2},
            {"subject": 3, "predicate": "on", "object": 1},
        ],
    }
    seg_map, merged, rels = ds.labelled_segments(ann, pan)
    assert seg_map.tolist() == [[0, 0, -1, 1]]
    assert [m[0] for m in merged] == [CLASSES.index("wall"), CLASSES.index("cup")]
    assert rels == [(1, PREDICATES.index("next to"), 0)]


def test_reader_refuses_wrong_format(tmp_path: Path) -> None:
    (tmp_path / "meta.json").write_text(json.dumps({"format": "coco", "version": 1}))
    with pytest.raises(DatasetError, match="expected timesight-psg"):
        PSGExport(tmp_path, list(CLASSES), list(PREDICATES))
    with pytest.raises(DatasetError, match="does not exist"):
        PSGExport(tmp_path / "missing", list(CLASSES), list(PREDICATES))


def test_hungarian_match_recovers_a_permutation() -> None:
    rng = np.random.default_rng(1)
    gt_masks = torch.from_numpy(rng.random((3, 8, 8)) > 0.5).float()
    gt_cls = torch.tensor([2, 0, 1])
    perm = [4, 0, 2]  # gt k is predicted by query perm[k]
    cls = torch.full((5, 4), -5.0)
    masks = torch.full((5, 8, 8), -5.0)
    for k, q in enumerate(perm):
        cls[q, gt_cls[k]] = 5.0
        masks[q] = gt_masks[k] * 10 - 5
    rows, cols = hungarian_match(cls, masks, gt_cls, gt_masks)
    assert dict(zip(cols.tolist(), rows.tolist(), strict=True)) == dict(enumerate(perm))


def test_relation_targets() -> None:
    pairs = torch.tensor([[0, 1], [1, 0], [0, 2], [2, 0], [1, 2], [2, 1]])
    q_of_gt = torch.tensor([2, 0])  # gt 0 -> query 2, gt 1 -> query 0; query 1 unmatched
    rels = torch.tensor([[0, 1, 1], [0, 0, 1]])  # gt0 (pred 1) gt1 and gt0 (pred 0) gt1
    target, both = relation_targets(3, 2, pairs, q_of_gt, rels)
    assert torch.allclose(target[3], torch.tensor([0.0, 0.5, 0.5]))  # slot (2, 0)
    assert torch.allclose(target[0], torch.tensor([1.0, 0.0, 0.0]))
    assert both.tolist() == [False, False, True, True, False, False]


def test_perfect_prediction_has_lower_loss_than_random() -> None:
    torch.manual_seed(0)
    gt = Target(torch.tensor([1, 3]), (torch.rand(2, 8, 8) > 0.5).float(), torch.tensor([[0, 0, 1]]))
    pairs = torch.tensor([[0, 1], [1, 0], [0, 2], [2, 0], [1, 2], [2, 1]])
    cls = torch.full((1, 3, 5), -8.0)
    cls[0, 0, 1] = cls[0, 1, 3] = cls[0, 2, 4] = 8.0
    masks = torch.stack([gt.masks[0] * 16 - 8, gt.masks[1] * 16 - 8, torch.full((8, 8), -8.0)])[None]
    rel = torch.full((1, 6, 3), -8.0)
    rel[0, :, 0] = 8.0
    rel[0, 0] = torch.tensor([-8.0, 8.0, -8.0])
    good, _ = set_loss(cls, masks, pairs, rel, [gt], LossWeights())
    bad, _ = set_loss(torch.randn(1, 3, 5), torch.randn(1, 3, 8, 8), pairs, torch.randn(1, 6, 3), [gt], LossWeights())
    assert float(good) < 0.1 < float(bad)


def test_evaluator_scores_ground_truth_as_perfect(export_dir: Path) -> None:
    ds = PSGExport(export_dir, list(CLASSES), list(PREDICATES))
    things = {CLASSES.index(c) for c in THING_CLASSES}
    perfect = SceneGraphEvaluator(list(CLASSES), list(PREDICATES), things, ds.meta.camera)
    empty = SceneGraphEvaluator(list(CLASSES), list(PREDICATES), things, ds.meta.camera)
    mute = SceneGraphEvaluator(list(CLASSES), list(PREDICATES), things, ds.meta.camera)  # entities, no relations
    for i in range(len(ds)):
        f = ds.frame(i)
        ents = [SGEntity(s.label, s.class_id, 1.0, s.mask, s.isthing) for s in f.segments]
        rels = [SGRelation(s, PREDICATES[p], o, 1.0) for s, p, o in f.relations]
        perfect.add(f, SceneGraph(ents, rels))
        empty.add(f, SceneGraph())
        mute.add(f, SceneGraph(ents, []))
    good, bad, silent = perfect.summary(), empty.summary(), mute.summary()
    assert good["pq"] == pytest.approx(1.0) and good["rel_recall_at_20"] == pytest.approx(1.0)
    # the relation ceiling counts detected pairs, whatever the relation head said
    assert good["rel_pairs_detected"] == pytest.approx(1.0) and bad["rel_pairs_detected"] == 0.0
    assert silent["rel_pairs_detected"] == pytest.approx(1.0) and silent["rel_recall_at_20"] == 0.0
    assert good["per_class_iou"]["table"] == pytest.approx(1.0)
    assert good["centroid_error_m_mean"] == pytest.approx(0.0, abs=1e-9)
    assert bad["pq"] == 0.0 and bad["rel_recall_at_20"] == 0.0
    # every object read as itself, or missed by a model that sees nothing
    assert good["object_labels"] and all(list(row) == [gt] for gt, row in good["object_labels"].items())
    assert {gt: list(row) for gt, row in bad["object_labels"].items()} == {
        gt: ["missed"] for gt in good["object_labels"]
    }


def test_make_train_resumes_the_shipped_model_at_its_own_size() -> None:
    """`make train` passes no --size: the default must be the shipped checkpoint's, or it starts from scratch."""
    assert build_parser().parse_args([]).size == load_checkpoint(SHIPPED_CHECKPOINT).input_size


def test_train_resume_export_and_quantise(export_dir: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    ship_dir = tmp_path / "models"
    argv = ["--data", str(export_dir), "--run", str(run), "--size", f"{H}x{W}", "--batch", "2"]
    argv += ["--max-steps", "3", "--no-progress", "--ship", "--ship-dir", str(ship_dir), "--queries", "8"]
    first = train(build_parser().parse_args(argv))
    assert first.step == 3 and np.isfinite(first.history[-1]["loss"] if first.history else 0.0)
    second = train(build_parser().parse_args(argv))
    assert second.step == 6 and second.images_seen == 12  # resumed from run/latest.pt

    compact = load_checkpoint(ship_dir / "checkpoint.pt")
    assert compact.step == 6 and compact.optimizer_state is not None
    # a fresh run dir resumes from the shipped (compact) checkpoint
    third = train(build_parser().parse_args([*argv[:2], "--run", str(tmp_path / "run2"), *argv[4:]]))
    assert third.step == 9

    model = SceneGraphModel.load(ship_dir / "scene_graph_fp32.onnx")
    assert (model.input_height, model.input_width, model.num_entities) == (H, W, 8)
    assert model.num_relation_slots == 8 * 7 and model.class_names == list(CLASSES)
    ds = PSGExport(export_dir, list(CLASSES), list(PREDICATES))
    raw = model.infer(ds.rgb(0))
    net = SceneGraphNet(NetConfig.from_dict(third.net_config.to_dict()))
    net.load_state_dict(third.model_state)
    net.eval()
    with torch.no_grad():
        ref = net(torch.from_numpy(ds.rgb(0).transpose(2, 0, 1)[None].astype(np.float32)))
    np.testing.assert_allclose(raw.mask_logits, ref[1][0].numpy(), rtol=1e-3, atol=1e-3)

    images = calibration_images([export_dir], H, W, 4, seed=0)
    fa = raw.mask_logits.ravel()
    for method in ("minmax", "percentile"):
        int8 = quantize_int8(ship_dir / "scene_graph_fp32.onnx", tmp_path / f"{method}.onnx", images, method)
        q = SceneGraphModel.load(int8)
        assert q.class_names == model.class_names
        qa = q.infer(ds.rgb(0)).mask_logits.ravel()
        assert np.dot(qa, fa) / (np.linalg.norm(qa) * np.linalg.norm(fa)) > 0.95, method
    assert (tmp_path / "minmax.onnx").read_bytes() != (tmp_path / "percentile.onnx").read_bytes()
    # with attention_fp32, attention's activation-by-activation MatMuls stay fp32: its weights (the softmax
    # outputs) are not quantised, while the convolutions still are
    fp32_attention = quantize_int8(
        ship_dir / "scene_graph_fp32.onnx", tmp_path / "attention.onnx", images, attention_fp32=True
    )
    attention = activation_matmuls(onnx.load(str(ship_dir / "scene_graph_fp32.onnx")))
    assert attention and all("/cross/" in n or "/self_attn/" in n for n in attention)
    kept, quantised = quantised_outputs(fp32_attention), quantised_outputs(tmp_path / "minmax.onnx")
    assert kept["Softmax"] == [False] * 6 and quantised["Softmax"] == [True] * 6  # 3 layers, 2 attentions each
    assert kept["Conv"] == quantised["Conv"] and any(kept["Conv"])

    tuned, figures = tune_thresholds(ship_dir / "scene_graph_fp32.onnx", export_dir, frames=3)
    assert tuned.entity_score in ENTITY_SCORES and 0.0 <= figures["pq"] <= 1.0


def quantised_outputs(path: Path) -> dict[str, list[bool]]:
    """For each op type of the QDQ model at ``path``: whether each node's output goes through a QuantizeLinear."""
    graph = onnx.load(str(path)).graph
    quantised = {i for n in graph.node if n.op_type == "QuantizeLinear" for i in n.input}
    out: dict[str, list[bool]] = {}
    for n in graph.node:
        out.setdefault(n.op_type, []).append(bool(quantised.intersection(n.output)))
    return out


def test_a_signal_stops_training_after_the_step_and_saves_the_checkpoint(export_dir: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    argv = ["--data", str(export_dir), "--run", str(run), "--size", f"{H}x{W}", "--batch", "2", "--queries", "8"]
    argv += ["--total-steps", "100000", "--checkpoint-minutes", "60", "--no-progress", "--resume", "none"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.perception.training.train", *argv],
        cwd=Path(__file__).resolve().parents[2], stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if "training" in line and "params" in line:
                break  # the loop starts now
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=60)[1]
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert "stopping at step" in out
    saved = load_checkpoint(run / "latest.pt")
    assert 0 < saved.step < 100000

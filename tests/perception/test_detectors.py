"""Detector adapters against the frameworks' own post-processing, on real exports built here from random weights."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from services.perception.detector import load_detector
from services.perception.maskrcnn import MaskRCNNDetector
from services.perception.postprocess import Thresholds
from services.perception.session import ModelContractError
from services.perception.yolo import YoloSegDetector
from tests.conftest import ROOT
from tests.perception.colour_model import write_colour_model
from tests.perception.exports import (
    build_maskrcnn,
    export_maskrcnn,
    export_yolo_seg,
    match,
    noisy_frame,
    noisy_view,
    score_gap_threshold,
    ultralytics_predict,
)

MR_H, MR_W = 240, 320


@dataclass(frozen=True)
class Exports:
    folder: Path
    yolo: Path
    yolo_end2end: Path
    yolo_nms: Path
    maskrcnn: Path
    maskrcnn_model: Any


@pytest.fixture(scope="session")
def exports(tmp_path_factory: pytest.TempPathFactory) -> Exports:
    pytest.importorskip("ultralytics", reason="the test extra (make test) installs ultralytics")
    pytest.importorskip("torchvision.models.detection", reason="the test extra installs the torch/torchvision pair")
    folder = tmp_path_factory.mktemp("exports")
    model = build_maskrcnn(MR_H, MR_W)
    return Exports(
        folder=folder,
        yolo=export_yolo_seg(folder, "yolo11n-seg.yaml", 640),
        yolo_end2end=export_yolo_seg(folder, "yolo26n-seg.yaml", 320, nms=False),
        yolo_nms=export_yolo_seg(folder, "yolo11n-seg.yaml", 320, nms=True),
        maskrcnn=export_maskrcnn(model, folder / "maskrcnn.onnx", MR_H, MR_W),
        maskrcnn_model=model,
    )


@pytest.mark.parametrize(("which", "imgsz"), [("yolo", 640), ("yolo_end2end", 320), ("yolo_nms", 320)])
def test_yolo_seg_matches_the_ultralytics_predictor(exports: Exports, which: str, imgsz: int) -> None:
    path = getattr(exports, which)
    detector = load_detector(path)
    assert isinstance(detector, YoloSegDetector) and detector.input_hw == (imgsz, imgsz)
    assert detector.end2end == (which != "yolo") and len(detector.class_names) == 80
    rgb = noisy_view(seed=5)  # 480x640: letterboxed with padding above and below
    thresholds = Thresholds(entity_score=0.25, nms_iou=0.7, max_detections=300, min_area_px=1)
    ours = detector.detect(detector.infer(rgb), thresholds)
    theirs = ultralytics_predict(path, rgb, imgsz, 0.25, 0.7)
    masks = theirs.masks.data.numpy().astype(bool)
    assert masks.shape[1:] == rgb.shape[:2]
    assert len(ours.scores) == len(masks) >= 10
    rows, cols, ious = match(ours, masks)
    assert ious.min() >= 0.98, f"instance {rows[ious.argmin()]}: mask IoU {ious.min():.4f}"
    np.testing.assert_array_equal(ours.class_ids[rows], theirs.boxes.cls.numpy().astype(np.int64)[cols])
    np.testing.assert_allclose(ours.boxes_xyxy[rows], theirs.boxes.xyxy.numpy()[cols], atol=0.5)
    np.testing.assert_allclose(ours.scores[rows], theirs.boxes.conf.numpy()[cols], atol=1e-4)


def test_maskrcnn_matches_torchvision_in_eval_mode(exports: Exports) -> None:
    import torch

    detector = load_detector(exports.maskrcnn)
    assert isinstance(detector, MaskRCNNDetector) and detector.input_hw is None
    rgb = noisy_view(seed=5)[::2, ::2].copy()  # 240x320: the size the model was built for
    with torch.no_grad():
        ref = exports.maskrcnn_model([torch.from_numpy(rgb).permute(2, 0, 1).float() / 255])[0]
    ref_scores = ref["scores"].numpy()
    threshold = score_gap_threshold(ref_scores, below=len(ref_scores) - 1)
    keep = ref_scores > threshold
    ours = detector.detect(detector.infer(rgb), Thresholds(entity_score=threshold, mask_threshold=0.5))
    ref_masks = ref["masks"].numpy()[keep, 0] > 0.5
    assert len(ours.scores) == int(keep.sum()) >= 4
    rows, cols, ious = match(ours, ref_masks)
    assert ious.min() >= 0.98, f"instance {rows[ious.argmin()]}: mask IoU {ious.min():.4f}"
    np.testing.assert_array_equal(ours.class_ids[rows], ref["labels"].numpy()[keep][cols])
    np.testing.assert_allclose(ours.boxes_xyxy[rows], ref["boxes"].numpy()[keep][cols], atol=0.5)
    graph = detector.postprocess(detector.infer(rgb), Thresholds(entity_score=threshold, min_area_px=1))
    assert {e.label for e in graph.entities} <= set(detector.class_names) and all(e.isthing for e in graph.entities)


def test_a_resized_input_gives_masks_and_boxes_at_camera_size(exports: Exports) -> None:
    detector = load_detector(exports.maskrcnn, input_hw=(MR_H, MR_W))
    rgb = noisy_view(seed=5)
    raw = detector.infer(rgb)
    assert raw.input_hw == (MR_H, MR_W) and raw.image_hw == (480, 640)
    ours = detector.detect(raw, Thresholds(entity_score=0.0))
    assert ours.masks.shape[1:] == (480, 640) and len(ours.scores) > 0
    assert ours.boxes_xyxy[:, 2].max() > MR_W  # scaled back to the 640-wide camera image


def test_the_kind_is_recognised_from_the_graph(exports: Exports, tmp_path: Path) -> None:
    assert load_detector(exports.yolo).kind == "yolo-seg"
    assert load_detector(write_colour_model(tmp_path / "own.onnx")).kind == "scene-graph"
    with pytest.raises(ModelContractError, match=r"configured for a maskrcnn detector, but .* holds a yolo-seg one"):
        load_detector(exports.yolo, kind="maskrcnn")
    with pytest.raises(ModelContractError, match=r"input_size \[480, 640\] differs from the export's fixed input"):
        load_detector(exports.yolo, input_hw=(480, 640))


def tiny_graph(path: Path, metadata: dict[str, str]) -> Path:
    """A valid ONNX file (one Identity) that is no detector."""
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 64, 64])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 64, 64])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "tiny", [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    for key, value in metadata.items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, path)
    return path


def test_an_unknown_graph_fails_naming_what_was_expected(tmp_path: Path) -> None:
    with pytest.raises(ModelContractError) as err:
        load_detector(tiny_graph(tmp_path / "identity.onnx", {}))
    message = str(err.value)
    for expected in ("sg.contract", "task=segment", "masks [N, 1, H, W]", "outputs [y tensor(float) [1, 3, 64, 64]]"):
        assert expected in message, message
    with pytest.raises(ModelContractError, match=r"an Ultralytics 'detect' export; perception needs instance masks"):
        load_detector(tiny_graph(tmp_path / "boxes.onnx", {"task": "detect", "names": "{0: 'person'}"}))
    not_onnx = tmp_path / "weights.pt"
    not_onnx.write_bytes(b"PK\x03\x04 a torch zip, not ONNX")
    with pytest.raises(ModelContractError, match="is not a loadable ONNX model"):
        load_detector(not_onnx)


def test_the_runtime_imports_neither_torch_nor_ultralytics() -> None:
    code = (
        "import sys; import services.perception.service, services.perception.detector, services.perception.yolo, "
        "services.perception.maskrcnn, services.perception.labels, services.perception.relations; "
        "print(sorted(m for m in ('torch', 'torchvision', 'ultralytics') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stderr


@pytest.mark.integration
@pytest.mark.parametrize("which", ["yolo", "maskrcnn"])
def test_the_service_runs_a_detector_export_into_labelled_3d_entities(
    exports: Exports, which: str, router: str, spawn: Any
) -> None:
    import msgspec
    import zenoh

    from services.perception.labels import LabelMap, UnmappedLabels
    from shared.bus import Bus
    from shared.config import CommonSettings, ZenohSettings
    from shared.messages import Detections
    from shared.topics import DETECTIONS, RGBD
    from shared.vocabulary import COLOURS

    path = getattr(exports, which)
    env = {"TIMESIGHT_PERCEPTION__UNMAPPED_LABELS": "keep"}  # random weights name random COCO classes
    if which == "maskrcnn":
        env["TIMESIGHT_PERCEPTION__INPUT_SIZE"] = f"[{MR_H}, {MR_W}]"  # a quarter of the camera's pixels
    proc = spawn(["perception", "--connect", router, "--robot", "r1", "--model", str(path)], env)
    settings = CommonSettings(robot="r1", zenoh=ZenohSettings(mode="client", connect=[router]))
    with Bus.open(settings) as bus:
        box = bus.inbox(DETECTIONS)
        assert bus.wait_for_services({"perception"}, 60) == set(), proc.log()
        payload = msgspec.msgpack.encode(noisy_frame(seed=7))
        bus.session.put(bus.key(RGBD), payload, congestion_control=zenoh.CongestionControl.BLOCK)  # never dropped
        det: Detections | None = box.get(timeout=60)
    assert det is not None, proc.log()
    assert det.model == path.stem and det.seq == 7
    detector = load_detector(path)
    labels = LabelMap.load(None, UnmappedLabels.KEEP)
    names = {labels.label(n) for n in detector.class_names}  # type: ignore[attr-defined]
    assert det.entities and {e.label for e in det.entities} <= names
    assert all(e.attributes["colour"] in COLOURS for e in det.entities)
    assert {r.predicate for r in det.relations} <= {"on", "inside", "next to"}  # geometry's: the detector gives none

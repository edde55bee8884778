"""Loading, validating and running contract-v1 ONNX models built here with onnx.helper."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from services.perception.model import DEFAULT_MODEL_PATH, ModelContractError, SceneGraphModel, resolve_providers
from services.perception.postprocess import Thresholds
from shared.vocabulary import CLASSES as SHARED_CLASSES
from shared.vocabulary import PREDICATES as SHARED_PREDICATES
from shared.vocabulary import THING_CLASSES

CLASSES = ["cup", "table", "floor"]
PREDICATES = ["on", "next to"]
H, W, S = 64, 96, 4
BIG = 12.0


def metadata(**overrides: str | None) -> dict[str, str]:
    meta = {
        "sg.contract": "1",
        "sg.class_names": json.dumps(CLASSES),
        "sg.thing_class_ids": json.dumps([0, 1]),
        "sg.predicate_names": json.dumps(PREDICATES),
        "sg.input_height": str(H),
        "sg.input_width": str(W),
        "sg.mask_stride": str(S),
        "sg.postprocess": "maskformer",
        "sg.name": "tiny-test",
    }
    for k, v in overrides.items():
        key = "sg." + k
        if v is None:
            meta.pop(key, None)
        else:
            meta[key] = v
    return meta


def maskformer_outputs() -> dict[str, np.ndarray]:
    """q0 cup (on q1), q1 table, q2 floor, q3 no-entity; all ordered pairs."""
    ent = np.full((1, 4, 4), -BIG, np.float32)
    ent[0, [0, 1, 2, 3], [0, 1, 2, 3]] = BIG
    masks = np.full((1, 4, H // S, W // S), -BIG, np.float32)
    masks[0, 0, 2:5, 2:5] = BIG
    masks[0, 1, 5:10, :] = BIG
    masks[0, 2, 10:, :] = BIG
    i, j = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    off = i != j
    pairs = np.stack([i[off], j[off]], 1).astype(np.int64)
    rel = np.full((1, len(pairs), 3), -BIG, np.float32)
    rel[0, :, 0] = BIG
    rel[0, np.flatnonzero((pairs[:, 0] == 0) & (pairs[:, 1] == 1))[0]] = [-BIG, BIG, -BIG]
    return {"entity_logits": ent, "mask_logits": masks, "rel_pairs": pairs, "rel_logits": rel}


def psgtr_outputs() -> dict[str, np.ndarray]:
    """N=2 triplets: cup on table, table on floor (E = 4: subjects 0,1 then objects 2,3)."""
    ent = np.full((1, 4, 4), -BIG, np.float32)
    for e, c in enumerate([0, 1, 1, 2]):
        ent[0, e, c] = BIG
    masks = np.full((1, 4, H // S, W // S), -BIG, np.float32)
    masks[0, 0, 2:5, 2:5] = BIG
    masks[0, 1, 5:10, :] = BIG
    masks[0, 2, 5:10, :] = BIG
    masks[0, 3, 10:, :] = BIG
    pairs = np.array([[0, 2], [1, 3]], np.int64)
    rel = np.full((1, 2, 3), -BIG, np.float32)
    rel[0, :, 1] = BIG
    return {"entity_logits": ent, "mask_logits": masks, "rel_pairs": pairs, "rel_logits": rel}


def write_model(
    path: Path,
    outputs: dict[str, np.ndarray],
    meta: dict[str, str],
    input_name: str = "image",
    input_shape: tuple[int, ...] = (1, 3, H, W),
    drop_output: str | None = None,
    cast_output: str | None = None,
) -> Path:
    """A graph whose outputs are constants (entity_logits also adds 0 x mean(image), so the input is used)."""
    nodes, inits, outs = [], [], []
    inits.append(numpy_helper.from_array(np.zeros((), np.float32), "zero"))
    nodes.append(helper.make_node("ReduceMean", [input_name], ["mean"], keepdims=0))
    nodes.append(helper.make_node("Mul", ["mean", "zero"], ["nothing"]))
    for name, value in outputs.items():
        if name == drop_output:
            continue
        inits.append(numpy_helper.from_array(value, name + "_const"))
        if name == "entity_logits":
            nodes.append(helper.make_node("Add", [name + "_const", "nothing"], [name]))
        elif name == cast_output:
            nodes.append(helper.make_node("Cast", [name + "_const"], [name], to=TensorProto.DOUBLE))
        else:
            nodes.append(helper.make_node("Identity", [name + "_const"], [name]))
        elem = TensorProto.INT64 if value.dtype == np.int64 else TensorProto.FLOAT
        if name == cast_output:
            elem = TensorProto.DOUBLE
        outs.append(helper.make_tensor_value_info(name, elem, list(value.shape)))
    graph = helper.make_graph(
        nodes, "sg", [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, list(input_shape))], outs, inits
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def test_maskformer_model_loads_infers_any_size_and_postprocesses(tmp_path: Path) -> None:
    model = SceneGraphModel.load(write_model(tmp_path / "m.onnx", maskformer_outputs(), metadata()))
    assert (model.input_height, model.input_width, model.mask_stride) == (H, W, S)
    assert model.class_names == CLASSES and model.thing_class_ids == [0, 1] and model.predicate_names == PREDICATES
    assert model.name == "tiny-test" and model.providers == ["CPUExecutionProvider"]
    image = np.random.default_rng(0).integers(0, 255, (37, 53, 3), dtype=np.uint8)
    raw = model.infer(image)
    assert raw.mask_logits.shape == (4, H // S, W // S) and (raw.image_height, raw.image_width) == (37, 53)
    sg = model.postprocess(raw, model.default_thresholds)
    assert [e.label for e in sg.entities] == ["cup", "table", "floor"]
    assert sg.entities[0].mask.shape == (H // S, W // S)
    assert [(r.subject_idx, r.predicate, r.object_idx) for r in sg.relations] == [(0, "on", 1)]


def test_onnxruntime_threads_do_not_busy_wait_unless_asked(tmp_path: Path) -> None:
    path = write_model(tmp_path / "m.onnx", maskformer_outputs(), metadata())
    for kwargs, want in [({}, "0"), ({"spinning": True}, "1")]:
        options = SceneGraphModel.load(path, **kwargs)._session.get_session_options()  # type: ignore[arg-type]
        assert options.get_session_config_entry("session.intra_op.allow_spinning") == want


def test_psgtr_model_layout(tmp_path: Path) -> None:
    model = SceneGraphModel.load(
        write_model(tmp_path / "p.onnx", psgtr_outputs(), metadata(postprocess="psgtr")), intra_op_threads=1
    )
    assert model.default_thresholds.mask_threshold == 0.85
    sg = model(np.zeros((H, W, 3), np.uint8))
    assert sorted(e.label for e in sg.entities) == ["cup", "floor", "table"]
    names = {(sg.entities[r.subject_idx].label, r.predicate, sg.entities[r.object_idx].label) for r in sg.relations}
    assert names == {("cup", "on", "table"), ("table", "on", "floor")}


def test_thresholds_from_metadata(tmp_path: Path) -> None:
    meta = metadata(thresholds=json.dumps({"entity_score": 0.9, "min_area_px": 2}))
    model = SceneGraphModel.load(write_model(tmp_path / "t.onnx", maskformer_outputs(), meta))
    assert model.default_thresholds == Thresholds(entity_score=0.9, min_area_px=2)


@pytest.mark.parametrize(
    ("meta", "message"),
    [
        (metadata(contract=None), "sg.contract is missing"),
        (metadata(contract="2"), "sg.contract is '2'"),
        (metadata(class_names=None), "sg.class_names is missing"),
        (metadata(class_names="[1, 2]"), "sg.class_names must be a JSON list of str"),
        (metadata(predicate_names="not json"), "sg.predicate_names is not JSON"),
        (metadata(thing_class_ids="[0, 7]"), "sg.thing_class_ids holds [7]"),
        (metadata(input_height=None), "sg.input_height is missing"),
        (metadata(input_width="90"), "multiples of 32"),
        (metadata(mask_stride="5"), "sg.mask_stride=5 does not divide"),
        (metadata(postprocess="detr"), "sg.postprocess is 'detr'"),
        (metadata(thresholds='{"entity_score": 3}'), "sg.thresholds is invalid"),
        (metadata(thresholds='{"bogus": 1}'), "sg.thresholds is invalid"),
    ],
)
def test_bad_metadata_is_refused_by_name(tmp_path: Path, meta: dict[str, str], message: str) -> None:
    path = write_model(tmp_path / "bad.onnx", maskformer_outputs(), meta)
    with pytest.raises(ModelContractError, match=message.replace("[", r"\[").replace("]", r"\]")):
        SceneGraphModel.load(path)


def test_bad_graphs_are_refused_by_name(tmp_path: Path) -> None:
    good = maskformer_outputs()
    cases: list[tuple[Path, str]] = [
        (write_model(tmp_path / "a.onnx", good, metadata(), input_name="pixels"), "expected exactly \\['image'\\]"),
        (write_model(tmp_path / "b.onnx", good, metadata(), input_shape=(1, 3, 32, 32)), "input image has shape"),
        (write_model(tmp_path / "c.onnx", good, metadata(), drop_output="rel_pairs"), "lack \\['rel_pairs'\\]"),
        (write_model(tmp_path / "d.onnx", good, metadata(), cast_output="mask_logits"), "mask_logits has type"),
    ]
    wrong_classes = dict(good, entity_logits=np.zeros((1, 4, 6), np.float32))
    cases.append((write_model(tmp_path / "e.onnx", wrong_classes, metadata()), "entity_logits has shape"))
    wrong_masks = dict(good, mask_logits=np.zeros((1, 4, H // 8, W // 8), np.float32))
    cases.append((write_model(tmp_path / "f.onnx", wrong_masks, metadata()), "mask_logits has shape"))
    wrong_pairs = dict(good, rel_pairs=good["rel_pairs"] + 10)
    cases.append((write_model(tmp_path / "g.onnx", wrong_pairs, metadata()), "rel_pairs holds entity indices"))
    wrong_rel = dict(good, rel_logits=np.zeros((1, 12, 5), np.float32))
    cases.append((write_model(tmp_path / "h.onnx", wrong_rel, metadata()), "rel_logits has shape"))
    odd = dict(good, entity_logits=good["entity_logits"][:, :3], mask_logits=good["mask_logits"][:, :3])
    odd["rel_pairs"] = np.array([[0, 1]], np.int64)
    odd["rel_logits"] = np.zeros((1, 1, 3), np.float32)
    cases.append((write_model(tmp_path / "i.onnx", odd, metadata(postprocess="psgtr")), "even number"))
    for path, message in cases:
        with pytest.raises(ModelContractError, match=message):
            SceneGraphModel.load(path)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ModelContractError, match="does not exist"):
        SceneGraphModel.load(tmp_path / "nope.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelContractError, match="not a loadable ONNX model"):
        SceneGraphModel.load(junk)


def test_resolve_providers() -> None:
    have = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert resolve_providers(None, have) == ["CPUExecutionProvider"]
    assert resolve_providers(["auto"], have) == have
    assert resolve_providers(["auto"], ["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    assert resolve_providers(["CUDAExecutionProvider"], ["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    assert resolve_providers(["CPUExecutionProvider", "CUDAExecutionProvider"], have) == [
        "CUDAExecutionProvider",
        "CPUExecutionProvider",
    ]


def test_shipped_model_satisfies_the_contract() -> None:
    model = SceneGraphModel.load(DEFAULT_MODEL_PATH)
    assert model.class_names == list(SHARED_CLASSES) and model.predicate_names == list(SHARED_PREDICATES)
    # the file's metadata as written (read here with onnx, not onnxruntime): what the benchmarks record
    written = {p.key: p.value for p in onnx.load(str(DEFAULT_MODEL_PATH), load_external_data=False).metadata_props}
    assert model.metadata == written and model.metadata["sg.training_step"].isdigit()
    assert [model.class_names[i] for i in model.thing_class_ids] == list(THING_CLASSES)
    raw = model.infer(np.zeros((480, 640, 3), np.uint8))
    assert raw.mask_logits.shape[1:] == (model.input_height // 4, model.input_width // 4)
    sg = model.postprocess(raw)
    for e in sg.entities:
        assert e.mask.shape == raw.mask_logits.shape[1:] and e.label in SHARED_CLASSES

"""Loading and running an ONNX scene-graph model that satisfies contract v1 (DESIGN.md), with onnxruntime."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import cv2
import msgspec
import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from services.perception.postprocess import (
    POSTPROCESSORS,
    PostprocessKind,
    RawOutputs,
    SceneGraph,
    SGEntity,
    SGRelation,
    Thresholds,
    Vocabulary,
)
from services.perception.session import ModelContractError, open_session, resolve_providers

__all__ = [
    "DEFAULT_MODEL_PATH",
    "ModelContractError",
    "RawOutputs",
    "SGEntity",
    "SGRelation",
    "SceneGraph",
    "SceneGraphModel",
    "Thresholds",
    "resolve_providers",
]

log = logging.getLogger(__name__)

DEFAULT_MODEL_PATH = Path(__file__).resolve().parent / "models" / "scene_graph.onnx"
CONTRACT_VERSION = "1"
INPUT_NAME = "image"
OUTPUT_NAMES = ("entity_logits", "mask_logits", "rel_pairs", "rel_logits")
OUTPUT_TYPES = {
    "entity_logits": "tensor(float)",
    "mask_logits": "tensor(float)",
    "rel_pairs": "tensor(int64)",
    "rel_logits": "tensor(float)",
}


@dataclass(frozen=True, slots=True)
class ModelSpec:
    """What a model's metadata states, validated."""

    name: str
    input_height: int
    input_width: int
    mask_stride: int
    class_names: list[str]
    thing_class_ids: list[int]
    predicate_names: list[str]
    postprocess: PostprocessKind
    thresholds: Thresholds


def _json_list(meta: dict[str, str], key: str, item: type) -> list[Any]:
    if key not in meta:
        raise ModelContractError(f"metadata {key} is missing")
    try:
        value = json.loads(meta[key])
    except json.JSONDecodeError as e:
        raise ModelContractError(f"metadata {key} is not JSON: {e}") from e
    if not isinstance(value, list) or not all(isinstance(v, item) and not isinstance(v, bool) for v in value):
        raise ModelContractError(f"metadata {key} must be a JSON list of {item.__name__}, got {meta[key][:80]!r}")
    return value


def _positive_int(meta: dict[str, str], key: str) -> int:
    if key not in meta:
        raise ModelContractError(f"metadata {key} is missing")
    try:
        value = int(meta[key])
    except ValueError as e:
        raise ModelContractError(f"metadata {key}={meta[key]!r} is not an integer") from e
    if value <= 0:
        raise ModelContractError(f"metadata {key}={value} must be positive")
    return value


def parse_metadata(meta: dict[str, str], default_name: str) -> ModelSpec:
    """Validate ``sg.*`` metadata_props; raises ModelContractError naming the missing or wrong key."""
    if meta.get("sg.contract") != CONTRACT_VERSION:
        got = meta.get("sg.contract")
        raise ModelContractError(
            f"metadata sg.contract is {got!r}, expected {CONTRACT_VERSION!r}"
            if got is not None
            else "metadata sg.contract is missing"
        )
    classes = _json_list(meta, "sg.class_names", str)
    predicates = _json_list(meta, "sg.predicate_names", str)
    things = _json_list(meta, "sg.thing_class_ids", int)
    if not classes or len(set(classes)) != len(classes):
        raise ModelContractError("metadata sg.class_names must be a non-empty list of distinct names")
    if not predicates or len(set(predicates)) != len(predicates):
        raise ModelContractError("metadata sg.predicate_names must be a non-empty list of distinct names")
    bad = [t for t in things if not 0 <= t < len(classes)]
    if bad:
        raise ModelContractError(f"metadata sg.thing_class_ids holds {bad}, outside 0..{len(classes) - 1}")
    height, width = _positive_int(meta, "sg.input_height"), _positive_int(meta, "sg.input_width")
    if height % 32 or width % 32:
        raise ModelContractError(f"metadata sg.input_height/width {height}x{width} must be multiples of 32")
    stride = _positive_int(meta, "sg.mask_stride")
    if height % stride or width % stride:
        raise ModelContractError(f"metadata sg.mask_stride={stride} does not divide the input {height}x{width}")
    kind = meta.get("sg.postprocess")
    if kind not in POSTPROCESSORS:
        raise ModelContractError(f"metadata sg.postprocess is {kind!r}, expected one of {sorted(POSTPROCESSORS)}")
    overrides: dict[str, Any] = {}
    if "sg.thresholds" in meta:
        try:
            overrides = json.loads(meta["sg.thresholds"])
            thresholds = Thresholds.for_kind(cast(PostprocessKind, kind), overrides)
        except (json.JSONDecodeError, msgspec.ValidationError, ValueError, TypeError) as e:
            raise ModelContractError(f"metadata sg.thresholds is invalid: {e}") from e
    else:
        thresholds = Thresholds.for_kind(cast(PostprocessKind, kind))
    return ModelSpec(
        name=meta.get("sg.name", default_name),
        input_height=height,
        input_width=width,
        mask_stride=stride,
        class_names=classes,
        thing_class_ids=sorted(set(things)),
        predicate_names=predicates,
        postprocess=cast(PostprocessKind, kind),
        thresholds=thresholds,
    )


def _check_dims(what: str, shape: list[Any], expected: list[int | None]) -> None:
    """Compare a declared ONNX shape with the expected one; None or symbolic dims match anything."""
    if len(shape) != len(expected):
        raise ModelContractError(f"{what} has rank {len(shape)} (shape {shape}), expected rank {len(expected)}")
    for axis, (got, want) in enumerate(zip(shape, expected, strict=True)):
        if want is not None and isinstance(got, int) and got != want:
            raise ModelContractError(f"{what} has shape {shape}: axis {axis} is {got}, expected {want}")


class SceneGraphModel:
    """An onnxruntime session over a contract-v1 scene-graph model; build it with :meth:`load`.

    ``infer`` (blocking, releases the GIL inside onnxruntime) and ``postprocess`` (pure numpy) are separate
    so a service can run them in different threads. Both are safe to call from one thread at a time each.
    """

    def __init__(
        self,
        session: ort.InferenceSession,
        spec: ModelSpec,
        num_entities: int,
        num_slots: int,
        metadata: dict[str, str] | None = None,
    ) -> None:
        self._session = session
        self.kind: Literal["scene-graph"] = "scene-graph"
        self.spec = spec
        self.metadata = dict(metadata or {})  # the file's metadata_props as written, sg.* keys and any others
        self.name = spec.name
        self.input_height = spec.input_height
        self.input_width = spec.input_width
        self.mask_stride = spec.mask_stride
        self.class_names = list(spec.class_names)
        self.thing_class_ids = list(spec.thing_class_ids)
        self.predicate_names = list(spec.predicate_names)
        self.postprocess_kind: PostprocessKind = spec.postprocess
        self.default_thresholds = spec.thresholds
        self.num_entities = num_entities
        self.num_relation_slots = num_slots
        self.providers = list(session.get_providers())
        self._vocab = Vocabulary(self.class_names, frozenset(self.thing_class_ids), self.predicate_names)
        self._postprocess = POSTPROCESSORS[spec.postprocess]

    @property
    def input_hw(self) -> tuple[int, int]:
        """(height, width) of the network input in pixels; ``infer`` resizes any image to it."""
        return self.input_height, self.input_width

    @classmethod
    def load(
        cls, path: Path, providers: list[str] | None = None, intra_op_threads: int = 2, spinning: bool = False
    ) -> SceneGraphModel:
        """Open ``path``, validate inputs, outputs and metadata, and run one probe inference (blocks).

        ``providers``: None = CPU; ``["auto"]`` = TensorRT/CUDA when this onnxruntime has them; else the
        listed names that are available, CPU last. ``spinning``: onnxruntime's pool threads busy-wait for
        work between and after runs (its default). Off here: at perception's 10 frames/s the shipped model
        kept a whole core busy with it (0.3 of a core without), taking it from the services beside it, and
        ran 20 ms a frame instead of 24-28 (back to back, 13.5-17 ms either way).
        Raises ModelContractError naming what is wrong.
        """
        path = Path(path)
        return cls.from_session(open_session(path, providers, intra_op_threads, spinning), path)

    @classmethod
    def from_session(cls, session: ort.InferenceSession, path: Path) -> SceneGraphModel:
        """Validate an open session's inputs, outputs and metadata and run one probe inference (blocks).

        Raises ModelContractError naming what is wrong.
        """
        metadata = dict(session.get_modelmeta().custom_metadata_map)
        spec = parse_metadata(metadata, path.stem)
        inputs = session.get_inputs()
        if [i.name for i in inputs] != [INPUT_NAME]:
            raise ModelContractError(f"model inputs are {[i.name for i in inputs]}, expected exactly ['image']")
        if inputs[0].type != "tensor(float)":
            raise ModelContractError(f"input image has type {inputs[0].type}, expected tensor(float)")
        _check_dims("input image", inputs[0].shape, [1, 3, spec.input_height, spec.input_width])

        outputs = {o.name: o for o in session.get_outputs()}
        missing = [n for n in OUTPUT_NAMES if n not in outputs]
        if missing:
            raise ModelContractError(f"model outputs lack {missing} (has {sorted(outputs)})")
        for name, want in OUTPUT_TYPES.items():
            if outputs[name].type != want:
                raise ModelContractError(f"output {name} has type {outputs[name].type}, expected {want}")

        probe = np.zeros((1, 3, spec.input_height, spec.input_width), dtype=np.float32)
        try:
            values = session.run(list(OUTPUT_NAMES), {INPUT_NAME: probe})
        except Exception as e:  # onnxruntime's errors are not typed
            raise ModelContractError(f"model failed its probe inference at {probe.shape}: {e}") from e
        ent, masks, pairs, rels = (np.asarray(v) for v in values)
        c1, p1 = len(spec.class_names) + 1, len(spec.predicate_names) + 1
        hm, wm = spec.input_height // spec.mask_stride, spec.input_width // spec.mask_stride
        if ent.ndim != 3 or ent.shape[0] != 1 or ent.shape[2] != c1:
            raise ModelContractError(
                f"output entity_logits has shape {list(ent.shape)}, expected [1, E, {c1}] "
                f"({len(spec.class_names)} classes + no-entity)"
            )
        num_e = ent.shape[1]
        _check_dims("output mask_logits", list(masks.shape), [1, num_e, hm, wm])
        if pairs.ndim != 2 or pairs.shape[1] != 2:
            raise ModelContractError(f"output rel_pairs has shape {list(pairs.shape)}, expected [R, 2]")
        num_r = pairs.shape[0]
        _check_dims("output rel_logits", list(rels.shape), [1, num_r, p1])
        if num_r and (pairs.min() < 0 or pairs.max() >= num_e):
            raise ModelContractError(f"output rel_pairs holds entity indices outside 0..{num_e - 1}")
        if spec.postprocess == "psgtr" and num_e % 2:
            raise ModelContractError(f"psgtr layout needs an even number of entities (subjects + objects), got {num_e}")
        model = cls(session, spec, num_e, num_r, metadata)
        log.info(
            "loaded scene-graph model %s (%s, %dx%d, E=%d, R=%d) on %s",
            model.name,
            spec.postprocess,
            spec.input_height,
            spec.input_width,
            num_e,
            num_r,
            model.providers,
        )
        return model

    def preprocess(self, image_rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(H, W, 3) uint8 RGB of any size to the (1, 3, h, w) float32 0..255 input (resized, not padded)."""
        if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
            raise ValueError(f"image must be (H, W, 3) RGB, got shape {image_rgb.shape}")
        image: NDArray[np.integer[Any] | np.floating[Any]] = image_rgb
        if image.shape[:2] != (self.input_height, self.input_width):
            image = cv2.resize(image, (self.input_width, self.input_height), interpolation=cv2.INTER_AREA)
        chw = np.ascontiguousarray(image.transpose(2, 0, 1)[None], dtype=np.float32)
        return chw

    def infer(self, image_rgb: NDArray[np.uint8]) -> RawOutputs:
        """Run the network on one RGB image of any size (blocks for the inference time)."""
        values = self._session.run(list(OUTPUT_NAMES), {INPUT_NAME: self.preprocess(image_rgb)})
        ent, masks, pairs, rels = values
        return RawOutputs(
            entity_logits=np.asarray(ent[0], dtype=np.float32),
            mask_logits=np.asarray(masks[0], dtype=np.float32),
            rel_pairs=np.asarray(pairs, dtype=np.int64),
            rel_logits=np.asarray(rels[0], dtype=np.float32),
            image_height=int(image_rgb.shape[0]),
            image_width=int(image_rgb.shape[1]),
        )

    def postprocess(self, raw: RawOutputs, thresholds: Thresholds | None = None) -> SceneGraph:
        """Entities and relations from raw outputs (pure numpy, at mask resolution)."""
        return self._postprocess(raw, self._vocab, thresholds or self.default_thresholds)

    def __call__(self, image_rgb: NDArray[np.uint8], thresholds: Thresholds | None = None) -> SceneGraph:
        return self.postprocess(self.infer(image_rgb), thresholds)

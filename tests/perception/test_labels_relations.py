"""Label maps, relations from geometry, and detector instances through the shared node construction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.perception.instances import Instances, instances_to_graph
from services.perception.labels import COCO_LABEL_MAP, LabelMap, UnmappedLabels
from services.perception.nodes import Frame, NodeSettings, build_nodes
from services.perception.postprocess import SceneGraph, SGEntity, SGRelation
from services.perception.relations import GeometrySettings, geometric_relations, merge_relations
from shared.config import ConfigError
from shared.geometry import decode_depth, pose_from_list
from shared.masks import encode_mask
from shared.messages import Entity, Relation
from tests.perception.scenes import camera_pose, render_boxes


def entity(label: str, index: int = 0) -> SGEntity:
    return SGEntity(label, index, 0.9, np.ones((2, 2), dtype=bool), True)


def test_the_coco_map_names_the_vocabulary_and_drops_or_keeps_the_rest() -> None:
    drop = LabelMap.load(None, UnmappedLabels.DROP)
    assert drop.label("dining table") == "table" and drop.label("couch") == "sofa"
    assert drop.label("potted plant") == "plant" and drop.label("cell phone") == "phone"
    assert drop.label("bottle") == "bottle" and drop.label("chair") == "chair"  # already project words
    assert drop.label("person") is None
    assert LabelMap.load(COCO_LABEL_MAP, UnmappedLabels.KEEP).label("person") == "person"


def test_applying_a_map_drops_unmapped_entities_with_their_relations() -> None:
    graph = SceneGraph(
        [entity("cup", 0), entity("person", 1), entity("dining table", 2)],
        [SGRelation(0, "on", 2, 0.8), SGRelation(1, "next to", 2, 0.7)],
    )
    mapped, dropped = LabelMap.load(None, UnmappedLabels.DROP).apply(graph)
    assert dropped == 1
    assert [e.label for e in mapped.entities] == ["cup", "table"]
    assert mapped.relations == [SGRelation(0, "on", 1, 0.8)]
    kept, none = LabelMap.load(None, UnmappedLabels.KEEP).apply(graph)
    assert none == 0 and [e.label for e in kept.entities] == ["cup", "person", "table"]


def test_a_deployment_map_replaces_the_shipped_one(tmp_path: Path) -> None:
    path = tmp_path / "prompts.toml"
    path.write_text('[labels]\n"water bottle" = "bottle"\n"kitchen table" = "table"\n')
    labels = LabelMap.load(path, UnmappedLabels.DROP)
    assert labels.label("water bottle") == "bottle" and labels.label("kitchen table") == "table"
    assert labels.label("dining table") is None  # COCO's entries are gone with the shipped file


@pytest.mark.parametrize(
    ("text", "message"),
    [("[labels]\ncup = 3\n", "labels must be non-empty strings"), ("cup = 'mug'\n", "one \\[labels\\] table"),
     ("[labels\n", "label map .*: ")],
)  # fmt: skip
def test_a_bad_label_map_is_a_config_error_naming_the_file(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as err:
        LabelMap.load(path, UnmappedLabels.DROP)
    assert str(path) in str(err.value)


def box_entity(index: int, label: str, centre: tuple[float, float, float], size: tuple[float, float, float]) -> Entity:
    return Entity(
        index=index, label=label, score=0.9, mask=encode_mask(np.ones((4, 4), dtype=bool)), bbox=[0, 0, 4, 4],
        centroid=list(centre), extent=list(size),
    )  # fmt: skip


def triples(relations: list[Relation], entities: list[Entity]) -> set[tuple[str, str, str]]:
    return {(entities[r.subject].label, r.predicate, entities[r.object].label) for r in relations}


def test_geometry_gives_on_inside_and_next_to() -> None:
    entities = [
        box_entity(0, "table", (1.5, 0.0, 0.35), (0.8, 1.0, 0.7)),
        box_entity(1, "bottle", (1.5, 0.2, 0.83), (0.08, 0.08, 0.25)),
        box_entity(2, "bowl", (1.5, -0.05, 0.75), (0.2, 0.2, 0.1)),
        box_entity(3, "apple", (1.5, -0.05, 0.76), (0.06, 0.06, 0.06)),
        box_entity(4, "chair", (3.5, 0.0, 0.45), (0.5, 0.5, 0.9)),  # 1.5 m away from the table
    ]
    found = triples(geometric_relations(entities, GeometrySettings()), entities)
    assert {("bottle", "on", "table"), ("bowl", "on", "table"), ("apple", "inside", "bowl")} <= found
    assert {("bottle", "next to", "bowl"), ("bowl", "next to", "bottle")} <= found
    assert not {t for t in found if "chair" in (t[0], t[2])}
    assert ("table", "on", "bottle") not in found and ("apple", "on", "table") not in found


def test_a_model_relation_on_a_pair_overrides_geometry_there() -> None:
    model = [Relation(subject=1, predicate="in front of", object=0, score=0.7)]
    geometry = [Relation(subject=0, predicate="next to", object=1, score=0.6),
                Relation(subject=2, predicate="on", object=0, score=0.6)]  # fmt: skip
    assert merge_relations(model, geometry) == [model[0], geometry[1]]


def test_detector_instances_get_the_same_position_and_colour_as_any_entity() -> None:
    T = camera_pose((0.0, 0.0, 1.2), yaw=0.0, pitch=0.6)
    table = ((1.5, 0.0, 0.35), (0.8, 1.0, 0.7), (120, 80, 40))
    bottle = ((1.4, 0.2, 0.825), (0.08, 0.08, 0.25), (30, 60, 200))
    frame = render_boxes(T, [table, bottle])
    rgb = np.frombuffer(frame.rgb, np.uint8).reshape(480, 640, 3)
    depth = decode_depth(frame.depth_encoding, frame.depth, 640, 480, frame.depth_scale)
    masks = np.stack([np.all(rgb == np.array(c, np.uint8), axis=2) for c in (bottle[2], table[2])])
    instances = Instances(
        boxes_xyxy=np.zeros((2, 4), np.float32), class_ids=np.array([44, 67]),
        scores=np.array([0.9, 0.8], np.float32), masks=masks,
    )  # fmt: skip
    names = {44: "bottle", 67: "dining table"}
    graph = instances_to_graph(instances, [names.get(i, f"c{i}") for i in range(91)], min_area_px=4)
    graph, dropped = LabelMap.load(None, UnmappedLabels.DROP).apply(graph)
    frame_in = Frame(rgb=rgb, depth_m=depth, camera=frame.camera, T_map_camera=pose_from_list(frame.T_map_camera))
    entities, _, _ = build_nodes(graph, frame_in, NodeSettings())
    by_label = {e.label: e for e in entities}
    assert dropped == 0 and set(by_label) == {"bottle", "table"}
    assert by_label["bottle"].attributes["colour"] == "blue" and by_label["table"].attributes["colour"] == "brown"
    np.testing.assert_allclose(by_label["bottle"].centroid, bottle[0], atol=0.04)
    assert ("bottle", "on", "table") in triples(geometric_relations(entities, GeometrySettings()), entities)

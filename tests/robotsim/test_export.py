"""Dataset export: the files docs/DATASET.md promises, consistent with each other."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.cli import main as cli_main
from shared.vocabulary import CLASSES, COLOURS, PREDICATES, STUFF_CLASSES, THING_CLASSES


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ds")
    code = cli_main(
        [
            "sim",
            "export",
            "--world",
            "apartment,hospital",
            "--frames",
            "6",
            "--out",
            str(out),
            "--size",
            "120x160",
            "--seed",
            "5",
        ]
    )
    assert code == 0
    return out


def test_meta(dataset: Path) -> None:
    meta = json.loads((dataset / "meta.json").read_text())
    assert meta["format"] == "timesight-psg" and meta["version"] == 1
    assert meta["classes"] == list(CLASSES)
    assert meta["thing_classes"] == list(THING_CLASSES)
    assert meta["predicates"] == list(PREDICATES)
    assert meta["camera"]["width"] == 160 and meta["camera"]["height"] == 120
    assert meta["camera"]["fx"] == pytest.approx(131.25)
    assert meta["depth_scale"] == 0.001
    assert meta["frames"] == 6 and meta["worlds"] == ["apartment", "hospital"] and meta["seed"] == 5


def test_frames_round_trip(dataset: Path) -> None:
    relations = 0
    for i in range(6):
        stem = dataset / "frames" / f"{i:06d}"
        rgb = cv2.imread(str(stem) + ".rgb.png", cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(stem) + ".depth.png", cv2.IMREAD_UNCHANGED)
        pan = cv2.imread(str(stem) + ".panoptic.png", cv2.IMREAD_UNCHANGED)
        record = json.loads((Path(str(stem) + ".json")).read_text())
        assert rgb.shape == (120, 160, 3) and rgb.dtype == np.uint8
        assert depth.shape == (120, 160) and depth.dtype == np.uint16
        assert pan.shape == (120, 160) and pan.dtype == np.uint16
        assert (depth == 0).any() and 300 < np.median(depth[depth > 0]) < 8000  # millimetres
        assert record["world"] == ("apartment", "hospital")[i % 2]
        T = np.asarray(record["T_map_camera"]).reshape(4, 4)
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6)
        segments = {s["id"]: s for s in record["segments"]}
        assert set(np.unique(pan)) - {0} == set(segments)
        stuff = [s["label"] for s in segments.values() if not s["isthing"]]
        assert len(stuff) == len(set(stuff)) and set(stuff) <= set(STUFF_CLASSES)
        for s in segments.values():
            mask = pan == s["id"]
            ys, xs = np.nonzero(mask)
            assert s["area"] == mask.sum() > 0
            assert s["bbox"] == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
            assert CLASSES[s["class_id"]] == s["label"]
            assert s["isthing"] == (s["label"] in THING_CLASSES)
            assert s["attributes"]["colour"] in COLOURS
            assert (s["object_id"] is None) == (not s["isthing"])
        for r in record["relations"]:
            assert r["subject"] in segments and r["object"] in segments and r["subject"] != r["object"]
            assert r["predicate"] in PREDICATES
        relations += len(record["relations"])
    assert relations > 0


def test_same_seed_same_dataset(dataset: Path, tmp_path: Path) -> None:
    assert (
        cli_main(
            [
                "sim",
                "export",
                "--world",
                "apartment,hospital",
                "--frames",
                "2",
                "--out",
                str(tmp_path),
                "--size",
                "120x160",
                "--seed",
                "5",
            ]
        )
        == 0
    )
    for name in ("000000.rgb.png", "000001.panoptic.png", "000001.json"):
        assert (tmp_path / "frames" / name).read_bytes() == (dataset / "frames" / name).read_bytes()


def test_workers_and_resume_write_the_same_files(dataset: Path, tmp_path: Path) -> None:
    args = ["sim", "export", "--world", "apartment,hospital", "--frames", "6", "--size", "120x160", "--seed", "5"]
    assert cli_main([*args, "--out", str(tmp_path), "--workers", "2"]) == 0
    names = sorted(p.name for p in (dataset / "frames").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "frames").iterdir())
    for name in names:
        assert (tmp_path / "frames" / name).read_bytes() == (dataset / "frames" / name).read_bytes(), name
    (tmp_path / "frames" / "000004.json").unlink()
    (tmp_path / "frames" / "000004.rgb.png").write_bytes(b"partial")
    before = (tmp_path / "frames" / "000001.json").stat().st_mtime_ns
    assert cli_main([*args, "--out", str(tmp_path), "--resume"]) == 0
    assert (tmp_path / "frames" / "000004.rgb.png").read_bytes() == (dataset / "frames" / "000004.rgb.png").read_bytes()
    assert (tmp_path / "frames" / "000001.json").stat().st_mtime_ns == before  # kept, not rewritten


def test_robot_views_stand_at_the_robot_camera_height_and_look_up_at_high_boards(tmp_path: Path) -> None:
    from services.robotsim.export import ROBOT_EYE_M, FrameSampler
    from services.robotsim.settings import SimSettings
    from shared.world import load_world

    assert SimSettings().camera.height_m == ROBOT_EYE_M
    world = load_world("office")
    shelf = max(world.supports(), key=lambda s: s.centre[2])  # the office shelf's top board, 1.8 m up
    assert shelf.centre[2] > ROBOT_EYE_M
    robot = FrameSampler(world, np.random.default_rng(3), robot_views=1.0)
    raised = FrameSampler(world, np.random.default_rng(3))
    for _ in range(20):
        eye = robot.viewpoint(shelf)[:3, 3]
        assert eye[2] == pytest.approx(ROBOT_EYE_M)  # from below the board, as the robot sees it
        assert raised.viewpoint(shelf)[2, 3] >= shelf.centre[2]  # the default raises the eye to it (at most 1.8 m)

    args = ["sim", "export", "--world", "office", "--frames", "4", "--size", "60x80", "--seed", "5"]
    assert cli_main([*args, "--out", str(tmp_path), "--robot-views", "1"]) == 0
    assert json.loads((tmp_path / "meta.json").read_text())["robot_views"] == 1.0
    for f in sorted((tmp_path / "frames").glob("*.json")):
        assert json.loads(f.read_text())["T_map_camera"][11] == pytest.approx(ROBOT_EYE_M)
    assert cli_main([*args, "--out", str(tmp_path / "bad"), "--robot-views", "1.5"]) == 2

"""Search-look benchmark: an object put on a random surface, one look from where the planner's search
stands: is it in sight, does the model detect it, does the map confirm it under each filter?

For each trial, the simulator puts one of the world's objects on a random support (its own placement
rule, the one the disturber uses), the planner's skill planner gives the approach pose for the search
landmark that covers that spot (services/planner/worldmap.py: the part of the surface, the board), and
the robot's camera looks at the landmark as the planner's search does (three frames, then three more
with the head turned for its glance: ``--frames``, ``--gaze``). The noisy frames go through the real
perception model and node lifting into three fresh map cores (robust, paper and no filter). Counted per trial:
whether the support is a top board above the camera (nothing on it can be seen), the object's pixels
in the rendered image, the frames with a detection of its label within 0.2 m, and whether each core
then holds an object of its label within 0.2 m. All three worlds; the model's held-out world (office)
included. ``--baseline`` runs a second model on the same frames.

    .venv/bin/python bench/look.py [--trials 25] [--model M.onnx] [--baseline B.onnx]
    .venv/bin/python bench/look.py --frames 3 --gaze 0:0      # one view of three frames, no glance
    .venv/bin/python bench/look.py --baseline-thresholds '{"entity_score": 0.3}'   # the model at another threshold

Writes bench/results/look.json (``detected_rate_visible``, ``out_of_sight``, ``confirmed_rate_visible``
and ``spurious_per_look`` per filter: objects the map holds with no object of their label in the truth
near them) and bench/results/look.png.

A lower entity threshold does not find more: on seed 5, 0.3 against the model's 0.4 detected 49 of 67
objects in sight against 48, the map confirmed 45 against 46, and held 0.44 spurious objects a look
against 0.35. What the model misses it misses outright, mostly views of books and remotes on shelves
and chairs, and objects in the office (the world left out of training).

Nor does a second round of looks from another stand find much more (``--second-look M``: the same
frames again from M m behind the plain approach, the glance turned the other way). Seed 5, of 67 in
sight: the first look confirmed 46 (69 %); with a second look from the plain approach (0), 0.4 m
behind it or 0.1 m in front of it, 48 (72 %) each time, while detections rose to 50, 50 and 52. A
second round of the whole search costs as long as the first; the planner does not make one.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.mapstore.core import MapCore  # noqa: E402
from services.mapstore.settings import CoreSettings, FilterMode  # noqa: E402
from services.perception.model import DEFAULT_MODEL_PATH, SceneGraphModel  # noqa: E402
from services.perception.nodes import Frame, NodeSettings, build_nodes, depth_coarse  # noqa: E402
from services.planner.execution import glance_target  # noqa: E402
from services.planner.executor_config import ExecutorConfig  # noqa: E402
from services.planner.mapview import MapView, Point2  # noqa: E402
from services.planner.skill_planner import Geometry, SkillPlanner, SkillPlanningError  # noqa: E402
from services.planner.skills import Step  # noqa: E402
from services.planner.worldmap import SEE_ABOVE_M, facings, furniture_boxes, landmarks, map_from_world, user_xy  # noqa: E402
from services.robotsim.export import camera_for  # noqa: E402
from services.robotsim.render import Renderer  # noqa: E402
from services.robotsim.robot import RobotPose, T_map_camera, head_angles_to  # noqa: E402
from services.robotsim.settings import SimSettings  # noqa: E402
from services.robotsim.sim import Simulation  # noqa: E402
from shared.geometry import pose_to_list  # noqa: E402
from shared.messages import Detections, Target  # noqa: E402
from shared.world import World, load_world  # noqa: E402

RESULTS = ROOT / "bench" / "results"
WORLDS = ("apartment", "office", "hospital")
MODES = (FilterMode.ROBUST, FilterMode.PAPER, FilterMode.NONE)
NEAR_M = 0.2  # a detection or map object of the label this close to the truth counts


class Looker:
    """One world: the simulator, the planner's search landmarks and the camera that looks at them."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.sim = Simulation(world, SimSettings())
        self.planner = SkillPlanner(Geometry(), furniture_boxes(world), facings(world))
        self.marks = landmarks(world)
        snap = map_from_world(world, 10**18)
        self.view = MapView(msgspec.structs.replace(snap, objects=snap.objects + self.marks), user_xy(world))
        self.camera = camera_for(480, 640)
        self.renderer = Renderer(self.camera, SimSettings().sensor.model())
        self.height_m = SimSettings().camera.height_m

    def look_pose(
        self, base: tuple[float, float, float], standoff_m: float | None = None
    ) -> tuple[str, Point2, Target] | None:
        """The landmark covering ``base`` (nearest part, then nearest board), where the robot stands to look
        at it (a search's: ``look_standoff_m`` farther back, or ``standoff_m``), and the point it looks at."""
        near = [m for m in self.marks if all(abs(m.position[k] - base[k]) <= m.extent[k] / 2 + 0.05 for k in (0, 1))]
        if not near:
            return None
        mark = min(
            near, key=lambda m: (round(math.dist(m.position[:2], base[:2]), 3), abs(m.position[2] - base[2] - 0.1))
        )
        start = (float(self.world.robot.pose[0]), float(self.world.robot.pose[1]))
        planner = self.planner if standoff_m is None else self._planner_at(standoff_m)
        try:
            goal = planner.goal(Step(skill="GOTO", target=mark.id), self.view, "g", robot_xy=start, look=True).target
        except SkillPlanningError:
            return None
        assert goal is not None
        x, y, z = mark.position
        return mark.id, (goal.x, goal.y), Target(x=x, y=y, z=z)

    @functools.cache  # noqa: B019 (one Looker a world, alive for the run)
    def _planner_at(self, standoff_m: float) -> SkillPlanner:
        return SkillPlanner(Geometry(look_standoff_m=standoff_m), furniture_boxes(self.world), facings(self.world))

    def camera_pose(self, base: Point2, target: Target, pan: float, tilt: float) -> Any:
        """T_map_camera of the robot at ``base`` after a look_at at the planner's glance target for
        (``pan``, ``tilt``) (the simulator turns the base and tilts the head: head_angles_to)."""
        aim = glance_target(target, base, self.height_m, pan, tilt) if pan or tilt else target
        yaw, head_tilt = head_angles_to(RobotPose(*base, 0.0), (aim.x, aim.y, aim.z), self.height_m)
        return T_map_camera(RobotPose(*base, yaw).with_head(tilt=head_tilt), self.height_m)


def identity(path: Path, model: SceneGraphModel) -> dict[str, Any]:
    """What names a model file beyond its path, which a later file may take over."""
    step = model.metadata.get("sg.training_step")
    return {
        "path": str(path),
        "name": model.name,
        "training_step": int(step) if step and step.isdigit() else None,
        "sha256_16": hashlib.sha256(path.read_bytes()).hexdigest()[:16],
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    paths = {"model": args.model}
    if args.baseline or args.baseline_thresholds is not None:
        paths["baseline"] = args.baseline or args.model
    models = {m: SceneGraphModel.load(path, ["auto"], 2) for m, path in paths.items()}
    overrides = {"model": args.thresholds, "baseline": args.baseline_thresholds or {}}
    thresholds = {m: msgspec.structs.replace(model.default_thresholds, **overrides[m]) for m, model in models.items()}
    records: list[dict[str, Any]] = []
    t0 = time.monotonic()
    for name in WORLDS:
        looker = Looker(load_world(name))
        rng = np.random.default_rng([args.seed, len(name)])
        movable = [oid for oid, _ in looker.sim.movable_objects()]
        for trial in range(args.trials):
            oid = movable[int(rng.integers(len(movable)))]
            base = looker.sim.move_object(oid)
            obj = looker.sim.objects[oid]
            truth = looker.sim.object_position(obj)
            found = looker.look_pose(base)
            if found is None:
                continue
            mark, base_xy, target = found
            views = [(base_xy, args.gaze[f % len(args.gaze)]) for f in range(args.frames)]
            if args.second_look is not None:  # the search's second round: another stand, the glance mirrored
                again = looker.look_pose(base, standoff_m=args.second_look)
                if again is None:
                    continue
                views += [(again[1], (-pan, tilt)) for _, (pan, tilt) in views]
            scene = looker.sim.scene()
            seg = scene.segment_of_object(oid)
            record: dict[str, Any] = {
                "world": name, "object": oid, "label": obj.label, "look": mark, "support_z": round(base[2], 2),
                "top_board": base[2] > looker.height_m + SEE_ABOVE_M, "pixels": 0,
            }  # fmt: skip
            rooms = looker.world.rooms()
            cores = {
                m: {
                    mode.value: MapCore(rooms, CoreSettings(filter_mode=mode), np.random.default_rng(trial))
                    for mode in MODES
                }
                for m in models
            }
            hits = dict.fromkeys(models, 0)
            first: dict[str, dict[str, bool]] = {}
            for f, (stand, gaze) in enumerate(views):
                if f == args.frames:
                    first = {m: {mode: holds(c, obj.label, truth) for mode, c in cores[m].items()} for m in models}
                T = looker.camera_pose(stand, target, *gaze)
                r = looker.renderer.render(scene, T, noise=True, rng=np.random.default_rng([args.seed, trial, f]))
                record["pixels"] = max(record["pixels"], int((r.instance == seg).sum()))
                depth = (np.round(r.depth_m * 1000) / 1000).astype(np.float32)  # the bridge's 16UC1 millimetres
                frame = Frame(rgb=r.rgb, depth_m=depth, camera=looker.camera, T_map_camera=T)
                for m, model in models.items():
                    graph = model.postprocess(model.infer(r.rgb), thresholds[m])
                    entities, relations, _ = build_nodes(graph, frame, NodeSettings())
                    hits[m] += any(e.label == obj.label and math.dist(e.centroid, truth) < NEAR_M for e in entities)
                    det = Detections(
                        robot="r1", seq=f, stamp_ns=10**18 + f * 100_000_000, camera=looker.camera,
                        T_map_camera=pose_to_list(T), model=m, entities=entities, relations=relations,
                        timings_ms={}, depth_coarse=depth_coarse(depth, 8),
                    )  # fmt: skip
                    for core in cores[m].values():
                        core.apply_detections(det)
            everything = [(o.label, looker.sim.object_position(o)) for o in looker.sim.objects.values()]
            for m in models:
                record[m] = {
                    "frames_detected": hits[m],
                    "confirmed": {mode: holds(core, obj.label, truth) for mode, core in cores[m].items()},
                    "spurious": {mode: spurious(core, everything) for mode, core in cores[m].items()},
                    **({"confirmed_first_look": first[m]} if first else {}),
                }  # fmt: skip
            records.append(record)
            print(
                f"[{len(records):3d}] {name:9s} {obj.label:7s} on {mark:22s} {record['pixels']:6d} px, "
                + ", ".join(f"{m} {record[m]['frames_detected']}/{args.frames}" for m in models)
                + f"  ({time.monotonic() - t0:.0f} s)",
                flush=True,
            )
    return summarise(records, {m: identity(paths[m], model) for m, model in models.items()}, args)


def holds(core: MapCore, label: str, truth: list[float]) -> bool:
    """Whether the map holds an object of ``label`` within ``NEAR_M`` of ``truth``."""
    return any(o.label == label and math.dist(o.position, truth) < NEAR_M for o in core.snapshot().objects)


def spurious(core: MapCore, truth: list[tuple[str, list[float]]]) -> int:
    """Objects the map holds with no object of their label within ``NEAR_M`` in the simulator's truth:
    what a lower detection threshold costs (furniture is not in the truth list, nor counted)."""
    movable = {label for label, _ in truth}
    return sum(
        o.label in movable and not any(lb == o.label and math.dist(o.position, p) < NEAR_M for lb, p in truth)
        for o in core.snapshot().objects
    )


def summarise(
    records: list[dict[str, Any]], models: dict[str, dict[str, Any]], args: argparse.Namespace
) -> dict[str, Any]:
    """``models``: each model's identity (its path, name, training step and sha), kept in the result."""
    visible = [r for r in records if not r["top_board"] and r["pixels"] > 0]
    out: dict[str, Any] = {
        "trials": len(records),
        "frames_per_look": args.frames,
        "on_top_board": sum(r["top_board"] for r in records),
        "out_of_sight": sum(not r["top_board"] and r["pixels"] == 0 for r in records),
        "visible": len(visible),
        "models": {},
        "records": records,
        "settings": {"trials_per_world": args.trials, "seed": args.seed, "model": str(args.model),
                     "baseline": str(args.baseline) if args.baseline else None,
                     "gaze_deg": [[round(math.degrees(a), 2) for a in g] for g in args.gaze],
                     "second_look_standoff_m": args.second_look},
    }  # fmt: skip
    for m in models:
        detected = [r for r in visible if r[m]["frames_detected"] > 0]
        per_class: dict[str, list[int]] = {}
        for r in visible:
            per_class.setdefault(r["label"], [0, 0])
            per_class[r["label"]][0] += 1
            per_class[r["label"]][1] += r[m]["frames_detected"] > 0
        out["models"][m] = {
            **models[m],
            "detected_visible": len(detected),
            "detected_rate_visible": len(detected) / max(len(visible), 1),
            "confirmed_rate_visible": {
                mode.value: sum(r[m]["confirmed"][mode.value] for r in visible) / max(len(visible), 1) for mode in MODES
            },
            "spurious_per_look": {
                mode.value: sum(r[m]["spurious"][mode.value] for r in records) / max(len(records), 1) for mode in MODES
            },
            "thresholds": args.thresholds if m == "model" else args.baseline_thresholds,
            **(
                {
                    "confirmed_rate_visible_first_look": {
                        mode.value: sum(r[m]["confirmed_first_look"][mode.value] for r in visible)
                        / max(len(visible), 1)
                        for mode in MODES
                    }
                }
                if args.second_look is not None
                else {}
            ),
            "per_class": {c: {"in_sight": v[0], "detected": v[1]} for c, v in sorted(per_class.items())},
        }
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1, 2]})
    parts = {"top board": result["on_top_board"], "out of sight": result["out_of_sight"]}
    main = result["models"]["model"]
    parts |= {"seen, detected": main["detected_visible"], "seen, missed": result["visible"] - main["detected_visible"]}
    ax1.bar(list(parts), list(parts.values()), color=["grey", "silver", "tab:green", "tab:red"])
    ax1.set_title(f"{result['trials']} objects on random surfaces, one look each")
    ax1.tick_params(axis="x", rotation=30)
    classes = sorted(main["per_class"])
    width = 0.8 / len(result["models"])
    for k, (m, res) in enumerate(result["models"].items()):
        rates = [res["per_class"][c]["detected"] / res["per_class"][c]["in_sight"] for c in classes]
        ax2.bar(np.arange(len(classes)) + k * width, rates, width, label=m)
    ax2.set_xticks(np.arange(len(classes)) + 0.4 - width / 2, classes, rotation=45, ha="right")
    ax2.set_ylabel("detected in the look (of those in sight)")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def thresholds_arg(text: str) -> dict[str, float]:
    """A JSON object of post-processing thresholds (services.perception.postprocess.Thresholds fields)."""
    value = json.loads(text)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError('thresholds are a JSON object, e.g. {"entity_score": 0.3}')
    return value


def parse_gaze(text: str) -> list[tuple[float, float]]:
    """'0:0,5:-7' -> [(0, 0), (5°, -7°)] in radians."""
    out = []
    for item in text.split(","):
        pan, _, tilt = item.partition(":")
        out.append((math.radians(float(pan)), math.radians(float(tilt or 0))))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=25, help="objects placed per world")
    planner = ExecutorConfig()
    glance = ":".join(f"{a:g}" for a in planner.glance_deg)
    views = ["0:0"] * planner.look_frames + [glance] * planner.look_frames
    ap.add_argument(
        "--frames", type=int, default=len(views), help="frames per look (the planner's: look_frames, twice)"
    )
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL_PATH)
    ap.add_argument("--baseline", type=Path, help="a second model, run on the same frames")
    ap.add_argument(
        "--thresholds",
        type=thresholds_arg,
        default={},
        help="post-processing overrides of the model's own, e.g. '{\"entity_score\": 0.3}'",
    )
    ap.add_argument(
        "--baseline-thresholds",
        type=thresholds_arg,
        default=None,
        help="the same for the baseline (given alone, the baseline is the model itself)",
    )
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument(
        "--gaze",
        type=parse_gaze,
        default=parse_gaze(",".join(views)),
        help="frame k looks at the landmark turned by the k-th 'pan:tilt' (degrees, comma-separated, cycled; "
        "pan > 0 looks left, tilt > 0 lower; the planner's glance_target), e.g. 0:0,0:7,0:-7; the default "
        f"is the planner's search look with its glance: {','.join(views)}",
    )
    ap.add_argument(
        "--second-look",
        type=float,
        metavar="M",
        help="after the look, the same frames again from a stand M m behind the plain approach "
        "(the planner's second round: 0), with the glance turned the other way",
    )
    ap.add_argument("--out", type=Path, default=RESULTS / "look.json")
    args = ap.parse_args()
    result = run(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.out.with_suffix(".png"))
    print(
        f"\n{result['trials']} looks: {result['on_top_board']} on a top board, {result['out_of_sight']} out of sight, "
        f"{result['visible']} in sight"
    )
    for m, res in result["models"].items():
        confirmed = ", ".join(f"{k} {v:.0%}" for k, v in res["confirmed_rate_visible"].items())
        print(f"  {m}: detected {res['detected_visible']}/{result['visible']} ({res['detected_rate_visible']:.0%}); "
              f"confirmed by the map: {confirmed}; spurious objects a look: "
              f"{res['spurious_per_look']['robust']:.2f} (robust)")  # fmt: skip
        if "confirmed_rate_visible_first_look" in res:
            print(f"    after the first look alone: robust {res['confirmed_rate_visible_first_look']['robust']:.0%}")
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

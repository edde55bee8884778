"""Tracking benchmark: the paper's Table 1, a changing multi-room world, and the cost of a frame update.

Run: .venv/bin/python bench/tracking.py [--seeds 200] [--quick]
Writes bench/results/tracking.json and tracking_table1.png, tracking_trace.png, tracking_dynamic.png,
tracking_cost.png.

1. Table 1: 30 (and 300) centroid measurements of one object at (0.67, 0.10, 0.95) m with the
   heavy-tailed bleed noise whose raw statistics are the paper's no-filter column (BleedNoise.table1).
   Arms: none (latest centroid), running mean, running median, the paper's filter, the robust filter.
   Per seed and axis, over the 30 estimates: mean position, bias = |mean − true| (the paper's "mean of
   absolute error" row), mae = mean |estimate − true|, std = std of the error; reported as the median
   over seeds with the 10th-90th percentile spread.
2. A changing world: a camera sweeping three rooms while a person moves, removes and hides objects;
   the same rendered frames feed every filter mode. Metrics: observations until a moved object is
   mapped within 0.05 m under its old id, ghost lifetime of removed objects, false removals,
   IDF1 / ID switches (own implementation of Ristani et al.'s IDF1 with a global Hungarian id match),
   position MAE.
3. Cost: ms per MapCore.apply_detections against 10-500 tracks and 50-1000 particles.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.mapstore.association import Grid, TrackPoints, project_points  # noqa: E402
from services.mapstore.core import MapCore  # noqa: E402
from services.mapstore.dynamics import VisibilityParams, coarse_depth, expected_visibility  # noqa: E402
from services.mapstore.settings import CoreSettings, FilterMode  # noqa: E402
from services.mapstore.synthetic import TABLE1_TRUE, BleedNoise, Box, Renderer, look_at  # noqa: E402
from services.mapstore.tracking import ParticleBank  # noqa: E402
from shared.geometry import invert, pose_from_list  # noqa: E402
from shared.messages import Detections, MapObject, Room  # noqa: E402

RESULTS = ROOT / "bench" / "results"
TRUE = np.asarray(TABLE1_TRUE)
PAPER_FILTERED = {"bias": [0.02, 0.02, 0.01], "std": [0.17, 0.12, 0.02], "mean": [0.65, 0.08, 0.94]}
PAPER_RAW = {"bias": [0.07, 0.18, 0.02], "std": [0.35, 0.24, 0.03], "mean": [0.74, -0.08, 0.93]}
ARMS = ("none", "running_mean", "running_median", "paper", "robust")
MODES = (FilterMode.ROBUST, FilterMode.PAPER, FilterMode.NONE)
STEP_NS = 200_000_000  # 5 frames per second
_D = CoreSettings()
VIS = VisibilityParams(
    min_range_m=_D.min_range_m,
    max_range_m=_D.max_range_m,
    image_margin_px=_D.image_margin_px,
    occlusion_margin_m=_D.occlusion_margin_m,
    min_unoccluded_fraction=_D.min_unoccluded_fraction,
)


# ----------------------------------------------------------------------------------- table 1


def estimates(arm: str, z: np.ndarray, seed: int, depth_m: float = 1.0) -> np.ndarray:
    """The arm's estimate after each measurement z (n, 3)."""
    if arm == "none":
        return z.copy()
    if arm == "running_mean":
        return np.cumsum(z, axis=0) / np.arange(1, len(z) + 1)[:, None]
    if arm == "running_median":
        return np.asarray([np.median(z[: k + 1], axis=0) for k in range(len(z))])
    bank = ParticleBank(CoreSettings(filter_mode=FilterMode(arm)), np.random.default_rng(seed))
    slot = bank.add_measured(z[0], depth_m)
    out = [bank.mean[slot].copy()]
    depth = np.array([depth_m])
    for k in range(1, len(z)):
        bank.update(np.array([slot]), z[k : k + 1], depth)
        out.append(bank.mean[slot].copy())
    return np.asarray(out)


def table1(n_meas: int, seeds: int) -> tuple[dict[str, dict[str, list[float]]], dict[str, np.ndarray]]:
    """Per arm: median over seeds (and p10/p90) of per-axis mean position, bias, mae, std; plus one trace."""
    noise = BleedNoise.table1()
    stats: dict[str, list[np.ndarray]] = {a: [] for a in ARMS}
    raw: list[np.ndarray] = []
    trace: dict[str, np.ndarray] = {}
    for seed in range(seeds):
        z = TRUE + noise.sample(np.random.default_rng(seed), n_meas)
        raw.append(np.stack([z.mean(axis=0), np.abs(z.mean(axis=0) - TRUE), z.std(axis=0)]))
        for arm in ARMS:
            est = estimates(arm, z, 10_000 + seed)
            err = est - TRUE
            mean = est.mean(axis=0)
            stats[arm].append(np.stack([mean, np.abs(mean - TRUE), np.abs(err).mean(axis=0), err.std(axis=0)]))
            if seed == 0:
                trace[arm] = est
        if seed == 0:
            trace["measurements"] = z
    out: dict[str, dict[str, list[float]]] = {}
    for arm in ARMS:
        a = np.asarray(stats[arm])  # (seeds, 4, 3)
        med, p10, p90 = (np.percentile(a, q, axis=0) for q in (50, 10, 90))
        avg = a.mean(axis=0)
        out[arm] = {}
        for i, name in enumerate(("mean_position", "bias", "mae", "std")):
            out[arm][name] = _r(med[i])
            out[arm][f"{name}_p10"] = _r(p10[i])
            out[arm][f"{name}_p90"] = _r(p90[i])
            out[arm][f"{name}_avg"] = _r(avg[i])
    r = np.asarray(raw)
    out["raw_noise"] = {
        "mean_position": _r(np.median(r[:, 0], axis=0)),
        "bias": _r(np.median(r[:, 1], axis=0)),
        "std": _r(np.median(r[:, 2], axis=0)),
        "pooled_bias": _r(np.abs(r[:, 0].mean(axis=0) - TRUE)),
    }
    return out, trace


def _r(v: np.ndarray) -> list[float]:
    return [round(float(x), 4) for x in v]


# ------------------------------------------------------------------------------ changing world


ROOMS = [
    Room(id="kitchen", name="Kitchen", polygon=[[0, 0], [5, 0], [5, 5], [0, 5]], connected=["hall"]),
    Room(id="hall", name="Hall", polygon=[[5, 0], [10, 0], [10, 5], [5, 5]], connected=["kitchen", "living"]),
    Room(id="living", name="Living room", polygon=[[10, 0], [15, 0], [15, 5], [10, 5]], connected=["hall"]),
]


def initial_world() -> dict[str, Box]:
    boxes = [
        Box("table_k", "table", (2.5, 3.2, 0.4), (1.6, 0.8, 0.8), "brown"),
        Box("counter_h", "counter", (7.5, 3.2, 0.45), (1.6, 0.7, 0.9), "white"),
        Box("table_l", "table", (12.5, 3.2, 0.4), (1.6, 0.8, 0.8), "brown"),
        Box("bottle", "bottle", (2.0, 3.1, 0.9), (0.07, 0.07, 0.2), "blue"),
        Box("cup", "cup", (2.9, 3.3, 0.85), (0.08, 0.08, 0.1), "white"),
        Box("apple", "apple", (7.2, 3.1, 0.94), (0.08, 0.08, 0.08), "red"),
        Box("book", "book", (7.9, 3.3, 0.92), (0.2, 0.15, 0.04), "green"),
        Box("mug", "mug", (12.1, 3.1, 0.85), (0.09, 0.09, 0.1), "yellow"),
        Box("plant", "plant", (13.0, 3.3, 0.95), (0.2, 0.2, 0.3), "green"),
        Box("bowl", "bowl", (2.5, 3.0, 0.84), (0.16, 0.16, 0.08), "white"),
    ]
    return {b.id: b for b in boxes}


@dataclass
class WorldEvent:
    frame: int
    kind: str  # move | remove | occlude_on | occlude_off
    target: str
    to: tuple[float, float, float] | None = None


def world_script(n_frames: int) -> list[WorldEvent]:
    """Moves, removals and occlusions at fixed fractions of the run (the camera sweeps 3 rooms twice)."""

    def f(x: float) -> int:
        return int(x * n_frames)

    return [
        WorldEvent(f(0.30), "move", "bottle", (2.3, 3.3, 0.9)),  # 0.36 m along the same table
        WorldEvent(f(0.35), "move", "cup", (12.6, 3.0, 0.85)),  # kitchen → living room
        WorldEvent(f(0.45), "remove", "apple"),
        WorldEvent(f(0.50), "occlude_on", "person_k", (2.6, 2.2, 0.9)),  # a person in front of the kitchen table
        WorldEvent(f(0.75), "occlude_off", "person_k"),
        WorldEvent(f(0.55), "move", "mug", (7.0, 3.3, 0.95)),  # living room → hall counter
        WorldEvent(f(0.60), "move", "book", (7.6, 3.0, 0.92)),  # 0.42 m along the counter
    ]


def camera_path(n_frames: int) -> list[np.ndarray]:
    """Back and forth along y = 0.6 m between x = 1 and 14 m, looking at the furniture row at y = 3.2 m."""
    out = []
    for k in range(n_frames):
        phase = (k / n_frames) * 2.0  # two round trips
        s = phase % 1.0
        x = 1.0 + 13.0 * (2 * s if s < 0.5 else 2 - 2 * s)
        eye = [x, 0.6, 1.5]
        out.append(look_at(eye, [x + 0.3 * np.sin(0.3 * k), 3.2, 0.7]))
    return out


@dataclass
class Frame:
    det: Detections
    truth: dict[str, Box]  # labelled objects existing at this frame
    detected: set[str]  # truth ids with an entity in this frame


def render_run(n_frames: int, seed: int) -> tuple[list[Frame], list[WorldEvent]]:
    rng = np.random.default_rng(seed)
    renderer = Renderer()
    d = CoreSettings()
    base = d.meas_sigma_base_m
    noise = BleedNoise(  # inliers follow the core's σ(z) (a calibrated sensor model); 10 % of masks bleed
        inlier_std=(base, base, base),
        inlier_per_m2=d.meas_sigma_per_m2,
        p_bleed=0.1,
        bleed_mean=(0.08, 0.08, -0.02),
        bleed_std=(0.08, 0.08, 0.02),
    )
    world = initial_world()
    occluders: dict[str, Box] = {}
    script = sorted(world_script(n_frames), key=lambda e: e.frame)
    frames: list[Frame] = []
    for k, T in enumerate(camera_path(n_frames)):
        for ev in script:
            if ev.frame != k:
                continue
            if ev.kind == "move" and ev.to is not None:
                world[ev.target] = replace(world[ev.target], centre=ev.to)
            elif ev.kind == "remove":
                world.pop(ev.target)
            elif ev.kind == "occlude_on" and ev.to is not None:
                occluders[ev.target] = Box(ev.target, None, ev.to, (0.4, 0.4, 1.8))
            elif ev.kind == "occlude_off":
                occluders.pop(ev.target, None)
        boxes = list(world.values()) + list(occluders.values())
        spurious: list[Box] = []
        if rng.random() < 0.05:  # a one-frame false positive somewhere on the furniture row
            spurious.append(Box("ghost", "remote", (float(rng.uniform(1, 14)), 3.0, 0.9), (0.15, 0.05, 0.03)))
        det = renderer.render(
            boxes + spurious,
            T,
            rng,
            seq=k,
            stamp_ns=k * STEP_NS,
            noise=lambda r, depth: noise.sample(r, 1, depth)[0],
            p_detect=0.9,
        )
        ids_in = _entity_ids(det, boxes + spurious)
        frames.append(Frame(det=det, truth=dict(world), detected=ids_in))
    return frames, script


def _entity_ids(det: Detections, boxes: list[Box]) -> set[str]:
    """Truth ids of the entities (nearest labelled box of the same label to each centroid)."""
    out = set()
    for e in det.entities:
        same = [b for b in boxes if b.label == e.label]
        if same:
            b = min(same, key=lambda b: float(np.linalg.norm(np.asarray(b.centre) - e.centroid)))
            out.add(b.id)
    return out


def evaluate(frames: list[Frame], script: list[WorldEvent], mode: FilterMode, seed: int) -> dict[str, object]:
    core = MapCore(ROOMS, CoreSettings(filter_mode=mode), np.random.default_rng(seed))
    seen: set[str] = set()
    per_frame: list[tuple[dict[str, Box], dict[str, MapObject]]] = []
    in_view: list[tuple[dict[str, Box], dict[str, MapObject]]] = []
    removals: list[tuple[int, str, np.ndarray]] = []
    times_ms = []
    for k, fr in enumerate(frames):
        t0 = time.perf_counter()
        events = core.apply_detections(fr.det)
        times_ms.append((time.perf_counter() - t0) * 1e3)
        for ev in events:
            if ev.kind == "object_removed" and isinstance(ev.payload, MapObject):
                removals.append((k, ev.payload.id, np.asarray(ev.payload.position)))
        seen |= fr.detected
        objs = {o.id: o for o in core.snapshot().objects}
        per_frame.append(({i: b for i, b in fr.truth.items() if i in seen}, objs))
        # MOT-style: truth objects whose centre is in the camera's view against map objects whose centre is
        # (occluded ones included on both sides: they exist, and the map should keep them)
        truth_view = {i: b for i, b in fr.truth.items() if _in_frustum(fr, b.centre)}
        hyp_view = {oid: o for oid, o in objs.items() if o.state != "held" and _in_frustum(fr, o.position)}
        in_view.append((truth_view, hyp_view))

    idf1_map, _, _, _ = id_metrics(per_frame)
    idf1, switches, mae, mapping = id_metrics(in_view)
    # moves: observations at the new place until the old id is within 0.05 m of it; "after evidence" counts
    # them only from when the map could know (the old place seen empty and the object seen at the new one)
    moves = []
    for ev in script:
        if ev.kind != "move" or ev.to is None:
            continue
        before = per_frame[ev.frame - 1]
        old_box = before[0].get(ev.target)
        old_id = _matched_id(old_box, before[1])
        found_at = None
        for k in range(ev.frame, len(frames)):
            o = per_frame[k][1].get(old_id) if old_id else None
            if o is not None and np.linalg.norm(np.asarray(o.position) - ev.to) <= 0.05:
                found_at = k
                break
        seen_new = [k for k in range(ev.frame, len(frames)) if ev.target in frames[k].detected]
        seen_old = [
            k for k in range(ev.frame, len(frames)) if old_box is not None and _spot_visible(frames[k], old_box)
        ]
        raw = after = None
        if found_at is not None:
            raw = sum(1 for k in seen_new if k <= found_at)
            start = max(seen_new[0], seen_old[0]) if seen_new and seen_old else (seen_new[0] if seen_new else found_at)
            after = sum(1 for k in seen_new if start <= k <= found_at) if found_at >= start else raw
        moves.append(
            {
                "object": ev.target,
                "old_id": old_id,
                "observations": raw,
                "observations_after_evidence": after,
                "first_seen_new": seen_new[0] if seen_new else None,
                "first_seen_old_empty": seen_old[0] if seen_old else None,
                "mapped_at": found_at,
            }
        )
    # removals: a removal of an object that still exists (within 0.3 m of its map position) is false
    false_removals = 0
    for k, oid, pos in removals:
        truth = frames[k].truth
        if any(
            np.linalg.norm(np.asarray(b.centre) - pos) <= 0.3 for b in truth.values() if b.label == oid.split("-")[0]
        ):
            moved_away = any(e.kind == "move" and e.frame <= k for e in script)
            if not moved_away or not _explained_by_move(oid, k, per_frame):
                false_removals += 1
    ghosts = []
    for ev in script:
        if ev.kind != "remove":
            continue
        before = per_frame[ev.frame - 1]
        gid = _matched_id(before[0].get(ev.target), before[1])
        gone = next((k for k, oid, _ in removals if oid == gid and k >= ev.frame), None)
        old_box = before[0].get(ev.target)
        end = len(frames) if gone is None else gone + 1
        in_view = sum(1 for k in range(ev.frame, end) if old_box is not None and _spot_visible(frames[k], old_box))
        ghosts.append(
            {
                "object": ev.target,
                "frames": None if gone is None else gone - ev.frame,
                "seconds": None if gone is None else (gone - ev.frame) * STEP_NS / 1e9,
                "frames_its_place_was_seen": in_view,
            }
        )
    move_obs = [m["observations_after_evidence"] for m in moves]
    move_raw = [m["observations"] for m in moves]
    return {
        "idf1": round(idf1, 4),
        "idf1_whole_map": round(idf1_map, 4),
        "id_switches": switches,
        "position_mae_m": round(mae, 4),
        "false_removals": false_removals,
        "moves": moves,
        "move_observations": None if any(v is None for v in move_obs) else max(move_obs),  # type: ignore[type-var]
        "move_observations_raw": None if any(v is None for v in move_raw) else max(move_raw),  # type: ignore[type-var]
        "ghosts": ghosts,
        "frame_ms_mean": round(float(np.mean(times_ms)), 3),
        "frame_ms_p99": round(float(np.percentile(times_ms, 99)), 3),
        "mapping": mapping,
    }


def _in_frustum(fr: Frame, centre: tuple[float, float, float] | list[float]) -> bool:
    """Does a map-frame point project into the image (less the visibility margin) within the depth range?"""
    cam = fr.det.camera
    u, v, z = project_points(cam, invert(pose_from_list(fr.det.T_map_camera)), np.asarray([centre], dtype=np.float64))
    m = VIS.image_margin_px
    return bool(
        np.isfinite(u[0])
        and m <= u[0] < cam.width - m
        and m <= v[0] < cam.height - m
        and VIS.min_range_m <= z[0] <= VIS.max_range_m
    )


def _spot_visible(fr: Frame, box: Box) -> bool:
    """Would a camera see the place ``box`` occupied (in view, not hidden behind nearer depth)?"""
    det = fr.det
    lattice = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, 3)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = (np.asarray(box.centre) + lattice * np.asarray(box.size))[None]
    dc = det.depth_coarse
    vis = expected_visibility(
        det.camera,
        invert(pose_from_list(det.T_map_camera)),
        np.asarray([box.centre]),
        TrackPoints.padded(pts, np.ones(pts.shape[:2], dtype=bool)),
        np.array([max(box.size)]),
        coarse_depth(dc),
        Grid(dc.height, dc.width, dc.factor),
        VIS,
    )
    return bool(vis.visible[0])


def _explained_by_move(oid: str, k: int, per_frame: list[tuple[dict[str, Box], dict[str, MapObject]]]) -> bool:
    """A removed duplicate id whose object is still mapped under another id (a merge after a move)."""
    truth, objs = per_frame[k]
    return any(_matched_id(b, objs) not in (None, oid) for b in truth.values())


def _matched_id(box: Box | None, objs: dict[str, MapObject], gate_m: float = 0.3) -> str | None:
    if box is None:
        return None
    cands = [o for o in objs.values() if o.label == box.label]
    if not cands:
        return None
    o = min(cands, key=lambda o: float(np.linalg.norm(np.asarray(o.position) - box.centre)))
    return o.id if np.linalg.norm(np.asarray(o.position) - box.centre) <= gate_m else None


def id_metrics(
    per_frame: list[tuple[dict[str, Box], dict[str, MapObject]]], gate_m: float = 0.3
) -> tuple[float, int, float, dict[str, str]]:
    """IDF1 (global one-to-one truth↔map id match maximising frames within ``gate_m``), ID switches, MAE."""
    truth_ids = sorted({t for tr, _ in per_frame for t in tr})
    hyp_ids = sorted({h for _, hy in per_frame for h in hy})
    ti = {t: i for i, t in enumerate(truth_ids)}
    hi = {h: i for i, h in enumerate(hyp_ids)}
    overlap = np.zeros((len(truth_ids), len(hyp_ids)))
    n_truth = n_hyp = 0
    switches = 0
    last: dict[str, str] = {}
    errs = []
    for tr, hy in per_frame:
        n_truth += len(tr)
        n_hyp += len(hy)
        for t, b in tr.items():
            for h, o in hy.items():
                if o.label == b.label and np.linalg.norm(np.asarray(o.position) - b.centre) <= gate_m:
                    overlap[ti[t], hi[h]] += 1
        # per-frame assignment for switches and MAE
        tl, hl = list(tr), list(hy)
        if tl and hl:
            d = np.array(
                [
                    [
                        np.linalg.norm(np.asarray(hy[h].position) - tr[t].centre) if hy[h].label == tr[t].label else 1e3
                        for h in hl
                    ]
                    for t in tl
                ]
            )
            rows, cols = linear_sum_assignment(d)
            for r, c in zip(rows, cols, strict=True):
                if d[r, c] <= gate_m:
                    t, h = tl[r], hl[c]
                    errs.append(d[r, c])
                    if t in last and last[t] != h:
                        switches += 1
                    last[t] = h
    if overlap.size == 0:
        return 0.0, switches, float("nan"), {}
    rows, cols = linear_sum_assignment(-overlap)
    idtp = float(overlap[rows, cols].sum())
    idf1 = 2 * idtp / (n_truth + n_hyp) if n_truth + n_hyp else 0.0
    mapping = {truth_ids[r]: hyp_ids[c] for r, c in zip(rows, cols, strict=True) if overlap[r, c] > 0}
    return idf1, switches, float(np.mean(errs)) if errs else float("nan"), mapping


# ------------------------------------------------------------------------------------- cost


def cost_grid(tracks: list[int], particles: list[int], repeats: int) -> tuple[dict[str, float], dict[str, float]]:
    """ms per apply_detections with T tracks in the map and N particles each: median CPU and wall time per frame.

    CPU time (process_time) is the headline: the 2-core host is shared, and wall time there mostly measures
    the other processes. Both are reported.
    """
    out: dict[str, float] = {}
    out_wall: dict[str, float] = {}
    renderer = Renderer()
    labels = ["bottle", "cup", "mug", "bowl", "book", "box", "apple", "plate", "phone", "remote"]
    for T in tracks:
        # T objects on a grid of shelves 0.5 m apart; a camera sweep confirms them all
        cols = int(np.ceil(np.sqrt(T * 4)))
        boxes = [
            Box(f"o{i}", labels[i % len(labels)], (0.5 * (i % cols), 3.0 + 0.5 * (i // cols), 0.8), (0.1, 0.1, 0.15))
            for i in range(T)
        ]
        width = 0.5 * cols
        depth = 0.5 * (T // cols + 1)
        rng = np.random.default_rng(T)
        dets = []
        for k, x in enumerate(np.arange(-0.5, width + 0.5, 0.5)):  # every object is in view in ~4 frames
            for yoff in np.arange(0.0, depth, 2.0):
                T_cam = look_at([x, 1.6 + yoff, 2.0], [x, 3.2 + yoff, 0.8])
                dets.append(renderer.render(boxes, T_cam, rng, seq=k, stamp_ns=len(dets) * STEP_NS))
        seeded = MapCore(ROOMS, CoreSettings(particles=50), np.random.default_rng(0))
        for d in dets:
            seeded.apply_detections(_restamp(d, seeded))
        state = seeded.export_state()
        n_tracks = seeded.track_count()
        view = dets[len(dets) // 2 : len(dets) // 2 + repeats]
        for N in particles:
            core = MapCore.import_state(state, ROOMS, CoreSettings(particles=N), np.random.default_rng(1))
            wall, cpu = [], []
            for d in view:
                d2 = _restamp(d, core)
                t0, c0 = time.perf_counter(), time.process_time()
                core.apply_detections(d2)
                cpu.append((time.process_time() - c0) * 1e3)
                wall.append((time.perf_counter() - t0) * 1e3)
            out[f"{T}x{N}"] = round(float(np.median(cpu)), 3)
            out_wall[f"{T}x{N}"] = round(float(np.median(wall)), 3)
            print(
                f"  cost {T} objects ({n_tracks} tracks) x {N} particles: {out[f'{T}x{N}']:.2f} ms CPU, "
                f"{out_wall[f'{T}x{N}']:.2f} ms wall per frame "
                f"({np.mean([len(d.entities) for d in view]):.0f} entities/frame)",
                flush=True,
            )
    return out, out_wall


def _restamp(det: Detections, core: MapCore) -> Detections:
    import msgspec

    return msgspec.structs.replace(det, stamp_ns=core._last_stamp_ns + STEP_NS)


# ------------------------------------------------------------------------------------- plots


def plot(result: dict[str, object], trace: dict[str, np.ndarray], dyn: dict[str, dict[str, object]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t1 = result["table1"]
    assert isinstance(t1, dict)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    width = 0.15
    for j, metric in enumerate(("bias", "std")):
        ax = axes[j]
        for i, arm in enumerate(ARMS):
            med = np.asarray(t1[arm][metric])
            lo, hi = np.asarray(t1[arm][f"{metric}_p10"]), np.asarray(t1[arm][f"{metric}_p90"])
            x = np.arange(3) + (i - 2) * width
            ax.bar(x, med, width, label=arm, yerr=[med - lo, hi - med], capsize=2)
        ax.scatter(
            np.arange(3) - 2 * width, PAPER_RAW[metric], marker="x", color="k", zorder=5, label="paper: no filter"
        )
        ax.scatter(np.arange(3) + width, PAPER_FILTERED[metric], marker="*", color="k", zorder=5, label="paper: filter")
        ax.set_xticks(np.arange(3), ["x", "y", "z"])
        ax.set_yscale("log")
        ax.set_ylabel(f"{metric} [m] (median over seeds, p10-p90)")
        ax.set_title(f"Table 1 setup, 30 measurements: {metric}")
        if j == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "tracking_table1.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    z = trace["measurements"]
    for a in range(3):
        ax = axes[a]
        ax.plot(z[:, a], ".", color="grey", label="measurement")
        for arm in ("running_mean", "paper", "robust"):
            ax.plot(trace[arm][:, a], label=arm)
        ax.axhline(TRUE[a], color="k", lw=0.8, ls="--", label="truth")
        ax.set_ylabel("xyz"[a] + " [m]")
    axes[0].legend(fontsize=7, ncol=5)
    axes[-1].set_xlabel("measurement")
    fig.suptitle("Table 1 setup, seed 0: estimates after each measurement")
    fig.tight_layout()
    fig.savefig(RESULTS / "tracking_trace.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    names = [m.value for m in MODES]
    axes[0].bar(names, [dyn[n]["idf1"] for n in names])
    axes[0].axhline(0.95, color="k", ls="--", lw=0.8)
    axes[0].set_title("IDF1 (target 0.95)")
    axes[1].bar(names, [dyn[n]["position_mae_m"] for n in names])
    axes[1].set_title("position MAE [m]")
    for i, n in enumerate(names):
        moves = dyn[n]["moves"]
        obs = [np.nan if m["observations_after_evidence"] is None else m["observations_after_evidence"] for m in moves]  # type: ignore[union-attr]
        raw = [np.nan if m["observations"] is None else m["observations"] for m in moves]  # type: ignore[union-attr]
        axes[2].plot(np.arange(len(obs)) + 0.1 * i, obs, "o", label=f"{n}: after evidence")
        axes[2].plot(np.arange(len(raw)) + 0.1 * i, raw, "x", label=f"{n}: raw")
        axes[2].set_xticks(np.arange(len(moves)), [m["object"] for m in moves])  # type: ignore[index]
    axes[2].axhline(3, color="k", ls="--", lw=0.8)
    axes[2].set_title("observations to map a move (target 3)")
    axes[2].set_yscale("symlog", linthresh=1.0)
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(RESULTS / "tracking_dynamic.png", dpi=100)
    plt.close(fig)

    cost = result["cost_ms"]
    assert isinstance(cost, dict)
    fig, ax = plt.subplots(figsize=(6, 4))
    ns = sorted({int(k.split("x")[1]) for k in cost})
    for n in ns:
        pts = sorted((int(k.split("x")[0]), v) for k, v in cost.items() if int(k.split("x")[1]) == n)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{n} particles")
    ax.axhline(5.0, color="k", ls="--", lw=0.8)
    ax.set_xlabel("objects in the map")
    ax.set_ylabel("CPU ms per frame update")
    ax.set_xscale("log")
    ax.legend()
    ax.set_title("MapCore.apply_detections cost (2-core CPU)")
    fig.tight_layout()
    fig.savefig(RESULTS / "tracking_cost.png", dpi=100)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200, help="seeds for the 30-measurement Table 1")
    ap.add_argument("--frames", type=int, default=600, help="frames of the changing-world run")
    ap.add_argument("--quick", action="store_true", help="few seeds, short run, small cost grid")
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    seeds = 20 if args.quick else args.seeds
    n_frames = 200 if args.quick else args.frames
    timer: Callable[[], float] = time.perf_counter
    t0 = timer()

    print(f"Table 1: 30 measurements x {seeds} seeds, 300 measurements x {max(seeds // 4, 5)} seeds", flush=True)
    t1, trace = table1(30, seeds)
    t1_300, _ = table1(300, max(seeds // 4, 5))
    for arm in ARMS:
        r = t1[arm]
        print(f"  {arm:15s} bias {r['bias']}  mae {r['mae']}  std {r['std']}  (mean bias {r['bias_avg']})")
    print(f"  raw noise: {t1['raw_noise']}  (paper: bias {PAPER_RAW['bias']} std {PAPER_RAW['std']})")

    print(f"changing world: {n_frames} frames, 3 rooms", flush=True)
    frames, script = render_run(n_frames, seed=7)
    dyn = {}
    for mode in MODES:
        dyn[mode.value] = evaluate(frames, script, mode, seed=11)
        d = dyn[mode.value]
        print(
            f"  {mode.value:7s} IDF1 {d['idf1']} (whole map {d['idf1_whole_map']})  switches {d['id_switches']}  "
            f"MAE {d['position_mae_m']} m  "
            f"false removals {d['false_removals']}  moves (raw/after evidence) "
            f"{[(m['observations'], m['observations_after_evidence']) for m in d['moves']]}  "  # type: ignore[union-attr]
            f"ghosts (frames / frames its place was seen) "
            f"{[(g['frames'], g['frames_its_place_was_seen']) for g in d['ghosts']]}  "  # type: ignore[union-attr]
            f"{d['frame_ms_mean']} ms/frame",
            flush=True,
        )

    print("cost grid", flush=True)
    load_before = os.getloadavg()[0]
    if args.quick:
        cost, cost_wall = cost_grid([10, 100], [50, 500], repeats=10)
    else:
        cost, cost_wall = cost_grid([10, 50, 100, 200, 500], [50, 100, 500, 1000], repeats=20)

    robust = dyn[FilterMode.ROBUST.value]
    result: dict[str, object] = {
        "table1": {arm: dict(t1[arm]) for arm in ARMS},
        "table1_raw_noise": t1["raw_noise"],
        "table1_300": {arm: {k: t1_300[arm][k] for k in ("mean_position", "bias", "mae", "std")} for arm in ARMS},
        "table1_paper_published": {"no_filter": PAPER_RAW, "filter": PAPER_FILTERED},
        "table1_seeds": seeds,
        "dynamic": {
            "move_observations": robust["move_observations"],
            "move_observations_raw": robust["move_observations_raw"],
            "false_removals": robust["false_removals"],
            "idf1": robust["idf1"],
            "idf1_whole_map": robust["idf1_whole_map"],
            "id_switches": robust["id_switches"],
            "position_mae_m": robust["position_mae_m"],
            "ghost_frames": [g["frames"] for g in robust["ghosts"]],  # type: ignore[union-attr]
            "ghost_frames_place_seen": [g["frames_its_place_was_seen"] for g in robust["ghosts"]],  # type: ignore[union-attr]
            "frames": n_frames,
            "by_mode": {k: {kk: vv for kk, vv in v.items() if kk != "mapping"} for k, v in dyn.items()},
        },
        "cost_ms_100x500": cost.get("100x500"),
        "cost_ms_100x500_wall": cost_wall.get("100x500"),
        "cost_ms": cost,
        "cost_ms_wall": cost_wall,
        "cost_load_average": round(load_before, 2),
        "targets": {
            "robust_bias_le_0.01": all(b <= 0.01 for b in t1["robust"]["bias"]),
            "robust_std_le_half_paper_published": all(
                s <= 0.5 * p for s, p in zip(t1["robust"]["std"], PAPER_FILTERED["std"], strict=True)
            ),
            "robust_std_le_half_paper_arm": all(
                s <= 0.5 * p for s, p in zip(t1["robust"]["std"], t1["paper"]["std"], strict=True)
            ),
            "move_within_3": robust["move_observations"] is not None and robust["move_observations"] <= 3,  # type: ignore[operator]
            "zero_false_removals": robust["false_removals"] == 0,
            "idf1_ge_0.95": robust["idf1"] >= 0.95,  # type: ignore[operator]
            "cost_le_5ms": cost.get("100x500") is not None and cost["100x500"] <= 5.0,
        },
        "elapsed_s": round(timer() - t0, 1),
    }
    (RESULTS / "tracking.json").write_text(json.dumps(result, indent=2))
    plot(result, trace, dyn)
    print(json.dumps(result["targets"], indent=2))
    print(f"wrote {RESULTS / 'tracking.json'} in {result['elapsed_s']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

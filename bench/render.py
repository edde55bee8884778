"""Renderer benchmark: frames per second on one core, against a naive renderer in the same run, and export speed.

Run: .venv/bin/python bench/render.py [--views 24] [--naive-views 4] [--export-frames 60]
Writes bench/results/render.json (fps_640x480, fps_640x480_noisy, fps_320x240, fps_320x240_noisy,
naive_fps_640x480, speedup_vs_naive, export_fps_240x320, export_5000_frames_min, ...) and render.png.

Views are the export's viewpoints (a robot looking at tables and shelves) in the three shipped worlds,
with the worlds' own appearance. The naive baseline is the same ray caster without culling: every
primitive is intersected with every ray of the image. Threads are pinned to one; rates are frames per
second of this process's CPU time (what one core delivers, robust to other jobs on a shared machine),
with the wall-clock rates beside them (``*_wall``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.robotsim.export import ExportOptions, FrameSampler, camera_for, export  # noqa: E402
from services.robotsim.render import Renderer  # noqa: E402
from services.robotsim.scene import SceneBuilder, objects_from_world  # noqa: E402
from shared.world import load_world  # noqa: E402

RESULTS = ROOT / "bench" / "results"
WORLDS = ("apartment", "office", "hospital")


def views(n: int, seed: int) -> list[tuple[object, np.ndarray]]:
    """n (scene, T_map_camera) pairs spread over the shipped worlds."""
    out = []
    rng = np.random.default_rng(seed)
    for name in WORLDS:
        world = load_world(name)
        scene = SceneBuilder(world).build(objects_from_world(world))
        sampler = FrameSampler(world, rng, randomise=False)
        out.extend((scene, sampler.viewpoint()) for _ in range(n // len(WORLDS)))
    return out


def fps(renderer: Renderer, pairs: list[tuple[object, np.ndarray]], noise: bool) -> tuple[float, float, list[float]]:
    """Frames per CPU second of this (single-threaded) process, frames per wall second, CPU s per frame."""
    rng = np.random.default_rng(0)
    renderer.render(pairs[0][0], pairs[0][1], noise=noise, rng=rng)  # type: ignore[arg-type]  # warm-up
    times = []
    wall = time.perf_counter()
    for scene, T in pairs:
        t = time.process_time()
        renderer.render(scene, T, noise=noise, rng=rng)  # type: ignore[arg-type]
        times.append(time.process_time() - t)
    wall = time.perf_counter() - wall
    return len(times) / sum(times), len(times) / wall, times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--views", type=int, default=24)
    parser.add_argument("--naive-views", type=int, default=3)
    parser.add_argument("--export-frames", type=int, default=60)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    pairs = views(args.views, seed=1)
    results: dict[str, object] = {"views": len(pairs), "worlds": list(WORLDS), "threads": 1}
    timings: dict[str, list[float]] = {}
    for h, w in ((480, 640), (240, 320)):
        renderer = Renderer(camera_for(h, w))
        for noise in (False, True):
            key = f"fps_{w}x{h}" + ("_noisy" if noise else "")
            results[key], results[key + "_wall"], timings[key] = fps(renderer, pairs, noise)
            print(
                f"{key:24s} {results[key]:7.1f} frames/s of CPU time (median {1000 * np.median(timings[key]):.0f} ms),"
                f" {results[key + '_wall']:.1f} by the wall clock"
            )
    naive_pairs = pairs[:: max(1, len(pairs) // args.naive_views)][: args.naive_views]
    fast_same, _, _ = fps(Renderer(camera_for(480, 640)), naive_pairs, False)
    naive, _, timings["naive_fps_640x480"] = fps(Renderer(camera_for(480, 640), cull=False), naive_pairs, False)
    results["naive_fps_640x480"] = naive
    results["speedup_vs_naive"] = fast_same / naive
    print(
        f"{'naive_fps_640x480':24s} {naive:7.1f} frames/s  (culling is {fast_same / naive:.1f}x faster on these views)"
    )

    with tempfile.TemporaryDirectory() as tmp:
        t = time.process_time()
        export(Path(tmp), ExportOptions(frames=args.export_frames, height=240, width=320, seed=0))
        elapsed = time.process_time() - t
    results["export_fps_240x320"] = args.export_frames / elapsed
    results["export_5000_frames_min"] = 5000 / results["export_fps_240x320"] / 60  # type: ignore[operator]
    print(
        f"{'export_fps_240x320':24s} {results['export_fps_240x320']:7.1f} frames/s of CPU time (PNG writing included), "
        f"5000 frames in {results['export_5000_frames_min']:.1f} min"
    )

    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "render.json").write_text(json.dumps(results, indent=2) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in timings if not k.startswith("naive")] + ["naive_fps_640x480"]
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.bar(range(len(keys)), [results[k] for k in keys], color=["tab:blue"] * (len(keys) - 1) + ["tab:grey"])
    ax.axhline(10, color="tab:red", linestyle="--", label="target 10 frames/s at 640x480")
    ax.set_xticks(range(len(keys)), [k.replace("fps_", "").replace("_", "\n") for k in keys])
    ax.set_ylabel("frames per CPU second (one thread)")
    ax.set_title("robotsim renderer")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "render.png", dpi=100)
    print(f"wrote {RESULTS / 'render.json'} and render.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Scene-graph model benchmark: PQ/SQ/RQ, per-class IoU, relation R@K/mR@K, 3D centroid error, latency.

Evaluates the shipped model (or the ``--model`` file, named ``model``) and an in-run baseline (its fp32
sibling, named ``baseline_fp32``, or the ``--baseline`` file, named ``baseline``) on the held-out world
and on new seeds of the training worlds, exported on the fly with ``timesight sim export`` unless
``--data`` is given, and on the held-out world seen from the robot's camera height alone
(``held_out_robot``: ``--robot-views 1``, the same seed). Per split, ``object_labels``: for each
ground-truth object segment, the class of the predicted segment that overlaps it at a mask IoU of at
least 0.5, or "missed"; and ``rel_pairs_detected`` (the table's "pairs"): the share of ground-truth
relations whose subject and object were both detected, the most any relation head could recall with
these entities. Then runs that first model at the camera's pace (``--paced-hz``, 10) for
``--paced-seconds`` with onnxruntime's pool threads spinning between runs (its default) and not
(perception's): latency and the CPU the process used (``at_sensor_rate``). Writes bench/results/model.json
and bench/results/model.png.

    .venv/bin/python bench/model.py [--model M.onnx] [--baseline B.onnx] [--frames 200] [--data NAME=DIR ...]
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from services.perception.model import DEFAULT_MODEL_PATH, SceneGraphModel
from services.perception.training.dataset import PSGExport
from services.perception.training.evaluate import SceneGraphEvaluator

log = logging.getLogger("bench.model")
RESULTS = Path(__file__).resolve().parent / "results"
HELD_OUT_WORLD = "office"
TRAIN_WORLDS = "apartment,hospital"


def export_split(out: Path, worlds: str, frames: int, seed: int, size: str, robot_views: float = 0.0) -> Path:
    """Render a fresh export with the sim CLI (blocks for tens of seconds)."""
    cmd = [sys.executable, "-m", "services", "sim", "export", "--world", worlds, "--frames", str(frames)]
    cmd += ["--out", str(out), "--size", size, "--seed", str(seed), "--robot-views", str(robot_views)]
    print(f"rendering {frames} frames of {worlds} (seed {seed}) ...", flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=900)
    return out


def evaluate(model: SceneGraphModel, root: Path) -> tuple[dict[str, Any], list[float], list[float]]:
    """Metrics on every frame of ``root``, plus per-frame inference and post-processing times (ms)."""
    ds = PSGExport(root, model.class_names, model.predicate_names)
    ev = SceneGraphEvaluator(model.class_names, model.predicate_names, set(model.thing_class_ids), ds.meta.camera)
    infer_ms, post_ms = [], []
    model.infer(ds.rgb(0))  # warm-up
    for i in range(len(ds)):
        frame = ds.frame(i)
        t0 = time.perf_counter()
        raw = model.infer(frame.rgb)
        t1 = time.perf_counter()
        sg = model.postprocess(raw)
        t2 = time.perf_counter()
        infer_ms.append((t1 - t0) * 1e3)
        post_ms.append((t2 - t1) * 1e3)
        ev.add(frame, sg)
    return ev.summary(), infer_ms, post_ms


def at_sensor_rate(path: Path, threads: int, images: list[Any], hz: float, seconds: float) -> dict[str, Any]:
    """Inference paced at ``hz`` (perception's camera rate), with onnxruntime's pool threads spinning
    between runs (its default) and not (ours): latency and the CPU the process used meanwhile, in cores
    (process CPU time over wall time)."""
    out: dict[str, Any] = {"hz": hz, "seconds": seconds}
    for spinning in (False, True):
        model = SceneGraphModel.load(path, intra_op_threads=threads, spinning=spinning)
        model.infer(images[0])
        latencies = []
        wall0, cpu0 = time.perf_counter(), time.process_time()
        k = 0
        while time.perf_counter() - wall0 < seconds:
            t0 = time.perf_counter()
            model.infer(images[k % len(images)])
            latencies.append((time.perf_counter() - t0) * 1e3)
            k += 1
            time.sleep(max(0.0, wall0 + k / hz - time.perf_counter()))
        cores = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
        out["spinning_on" if spinning else "spinning_off"] = {
            "latency_p50_ms": pct(latencies, 50), "latency_p99_ms": pct(latencies, 99), "cpu_cores": cores,
            "frames": len(latencies),
        }  # fmt: skip
        del model
    return out


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(14, 5), gridspec_kw={"width_ratios": [3, 1]})
    names = list(results["models"])
    split = "held_out"
    classes = sorted({c for m in names for c in results["models"][m][split]["per_class_iou"]})
    width = 0.8 / max(len(names), 1)
    for k, m in enumerate(names):
        iou = results["models"][m][split]["per_class_iou"]
        ax1.bar(np.arange(len(classes)) + k * width, [iou.get(c, 0.0) for c in classes], width, label=m)
    ax1.set_xticks(np.arange(len(classes)) + 0.4 - width / 2, classes, rotation=60, ha="right")
    ax1.set_ylabel("mask IoU")
    ax1.set_title(f"per-class IoU, held-out world ({HELD_OUT_WORLD})")
    ax1.legend()
    for m in names:
        ax2.hist(results["models"][m]["latency_samples_ms"], bins=40, alpha=0.6, label=m)
    ax2.set_xlabel("inference ms (2 threads)")
    ax2.set_title("latency")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL_PATH)
    parser.add_argument("--baseline", type=Path, help="compared in the same run (default: the fp32 export)")
    parser.add_argument("--data", action="append", default=[], help="NAME=DIR of a ready export (held_out, seen)")
    parser.add_argument("--frames", type=int, default=150, help="frames per split when rendering")
    parser.add_argument("--size", default="480x640", help="render size HxW (the robot camera's)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--paced-hz", type=float, default=10.0, help="the camera rate of the paced run")
    parser.add_argument("--paced-seconds", type=float, default=10.0, help="each paced run (0: none)")
    parser.add_argument("--out", type=Path, default=RESULTS / "model.json")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)

    baseline = args.baseline or args.model.with_name("scene_graph_fp32.onnx")
    main_name = "shipped" if args.model.resolve() == DEFAULT_MODEL_PATH.resolve() else "model"
    paths = {main_name: args.model}
    if baseline.exists() and baseline.resolve() != args.model.resolve():
        paths["baseline" if args.baseline else "baseline_fp32"] = baseline  # only the default is the fp32 export
    with tempfile.TemporaryDirectory(prefix="bench-model-") as tmp:
        splits = dict(item.split("=", 1) for item in args.data)
        if "held_out" not in splits:
            splits["held_out"] = str(export_split(Path(tmp) / "held_out", HELD_OUT_WORLD, args.frames, 1001, args.size))
        if "seen" not in splits:
            splits["seen"] = str(export_split(Path(tmp) / "seen", TRAIN_WORLDS, args.frames, 2002, args.size))
        if "held_out_robot" not in splits:
            robot = Path(tmp) / "held_out_robot"
            splits["held_out_robot"] = str(export_split(robot, HELD_OUT_WORLD, args.frames, 1001, args.size, 1.0))
        results: dict[str, Any] = {"models": {}, "splits": {k: str(v) for k, v in splits.items()}}
        for name, path in paths.items():
            model = SceneGraphModel.load(path, intra_op_threads=args.threads)
            entry: dict[str, Any] = {"path": str(path), "name": model.name, "size_mb": path.stat().st_size / 1e6}
            latencies, posts = [], []
            for split, root in splits.items():
                print(f"evaluating {name} on {split} ...", flush=True)
                summary, infer_ms, post_ms = evaluate(model, Path(root))
                entry[split] = summary
                latencies += infer_ms
                posts += post_ms
            entry["inference_p50_ms"] = pct(latencies, 50)
            entry["inference_p99_ms"] = pct(latencies, 99)
            entry["postprocess_p50_ms"] = pct(posts, 50)
            entry["postprocess_p99_ms"] = pct(posts, 99)
            entry["latency_samples_ms"] = [round(v, 3) for v in latencies]
            entry["input_size"] = f"{model.input_height}x{model.input_width}"
            results["models"][name] = entry
            if name == main_name and args.paced_seconds > 0:
                print(f"inference at {args.paced_hz:g} Hz, threads spinning and not ...", flush=True)
                ds = PSGExport(Path(splits["held_out"]), model.class_names, model.predicate_names)
                images = [ds.rgb(i) for i in range(min(len(ds), 20))]
                entry["at_sensor_rate"] = at_sensor_rate(path, args.threads, images, args.paced_hz, args.paced_seconds)

    shipped = results["models"][main_name]
    held = shipped["held_out"]
    results.update(
        {
            "model": shipped["name"],
            "input_size": shipped["input_size"],
            "pq": held["pq"],
            "sq": held["sq"],
            "rq": held["rq"],
            "rel_recall_at_20": held["rel_recall_at_20"],
            "rel_recall_at_50": held["rel_recall_at_50"],
            "rel_mean_recall_at_20": held["rel_mean_recall_at_20"],
            "rel_mean_recall_at_50": held["rel_mean_recall_at_50"],
            "rel_pairs_detected": held["rel_pairs_detected"],
            "centroid_error_m_median": held["centroid_error_m_median"],
            "object_labels_held_out": held["object_labels"],
            "pq_seen_worlds_new_seeds": shipped["seen"]["pq"],
            "rel_recall_at_20_seen_worlds_new_seeds": shipped["seen"]["rel_recall_at_20"],
            "pq_held_out_robot_height": shipped["held_out_robot"]["pq"],
            "rel_recall_at_20_held_out_robot_height": shipped["held_out_robot"]["rel_recall_at_20"],
            "inference_p50_ms": shipped["inference_p50_ms"],
            "inference_p99_ms": shipped["inference_p99_ms"],
            "at_sensor_rate": shipped.get("at_sensor_rate"),
            "threads": args.threads,
            "targets": {"pq": 0.70, "rel_recall_at_20": 0.60, "inference_p50_ms": 50.0},
        }
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    plot(results, args.out.with_suffix(".png"))

    print(
        f"\n{'model':<15}{'split':<15}{'PQ':>7}{'SQ':>7}{'RQ':>7}{'mIoU':>7}"
        f"{'R@20':>7}{'R@50':>7}{'mR@20':>7}{'pairs':>7}{'c.err m':>9}"
    )
    for name, entry in results["models"].items():
        for split in splits:
            s = entry[split]
            err = s["centroid_error_m_median"]
            print(
                f"{name:<15}{split:<15}{s['pq']:7.3f}{s['sq']:7.3f}{s['rq']:7.3f}{s['miou']:7.3f}"
                f"{s['rel_recall_at_20']:7.3f}{s['rel_recall_at_50']:7.3f}{s['rel_mean_recall_at_20']:7.3f}"
                f"{s['rel_pairs_detected']:7.3f}{err if err is not None else float('nan'):9.3f}"
            )
        print(
            f"{name:<15}inference p50 {entry['inference_p50_ms']:.1f} ms, p99 {entry['inference_p99_ms']:.1f} ms, "
            f"post-processing p50 {entry['postprocess_p50_ms']:.2f} ms ({entry['input_size']}, {args.threads} threads, "
            f"{entry['size_mb']:.1f} MB)"
        )
        for mode in ("spinning_off", "spinning_on"):
            paced = entry.get("at_sensor_rate", {}).get(mode)
            if paced:
                what = mode.replace("_", " ")
                print(f"{name:<15}at {args.paced_hz:g} Hz, {what}: p50 {paced['latency_p50_ms']:.1f} ms, "
                      f"{paced['cpu_cores']:.2f} cores")  # fmt: skip
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

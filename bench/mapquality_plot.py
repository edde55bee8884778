"""The map-quality figure: each surveyed map over its floor plan, its nodes and the truth marked by their roles."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from shared.vocabulary import FURNITURE_CLASSES
from shared.world import load_world


def plot(result: dict[str, Any], path: Path) -> None:
    """One panel per world (rows) and perception mode (columns); writes ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    modes = [
        (k, name)
        for k, name in (("worlds", "shipped model"), ("perfect_perception", "perfect perception"))
        if result[k]
    ]
    worlds = list(dict.fromkeys(w for k, _ in modes for w in result[k]))
    fig, axes = plt.subplots(len(worlds), len(modes), figsize=(7.5 * len(modes), 5.5 * len(worlds)), squeeze=False)
    for r, world_name in enumerate(worlds):
        world = load_world(world_name)
        for c, (key, mode) in enumerate(modes):
            ax = axes[r][c]
            x = result[key].get(world_name)
            for room in world.room_specs:
                ax.add_patch(Polygon(room.polygon, closed=True, fill=False, edgecolor="0.6", linewidth=1))
            if x is None:
                continue
            m = x["map"]
            roles = m["roles"]
            matched_map = set(roles["matched"].values())
            missed = set(roles["missed"])
            for t in m["truth"]:
                lo, hi = t["lo"], t["hi"]
                furniture = t["label"] in FURNITURE_CLASSES
                colour = "red" if t["id"] in missed else "0.45"
                width = 1.5 if t["id"] in missed else 0.7
                box = Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=not furniture, facecolor="0.85")
                box.set_edgecolor(colour)
                box.set_linewidth(width)
                ax.add_patch(box)
            pos = {o["id"]: o["position"] for o in m["objects"]}
            for tid, mid in roles["matched"].items():
                t = next(t for t in m["truth"] if t["id"] == tid)
                ax.plot([t["position"][0], pos[mid][0]], [t["position"][1], pos[mid][1]], color="green", lw=0.8)
            groups = (
                ("matched", [pos[i] for i in matched_map], "o", "green"),
                ("duplicate", [pos[i] for i in roles["duplicates"]], "s", "orange"),
                ("off its thing's centre", [pos[i] for i in roles["off_centre"]], "^", "purple"),
                ("spurious", [pos[i] for i in roles["spurious"]], "x", "red"),
                ("missed (truth)", [t["position"] for t in m["truth"] if t["id"] in missed], "o", "none"),
            )
            for label, ps, marker, colour in groups:
                if not ps:
                    continue
                xs, ys = [p[0] for p in ps], [p[1] for p in ps]
                if colour == "none":
                    ax.scatter(xs, ys, s=60, facecolors="none", edgecolors="red", label=f"{label} {len(ps)}")
                else:
                    ax.scatter(xs, ys, s=24, marker=marker, color=colour, label=f"{label} {len(ps)}")
            ax.set_title(
                f"{world_name}, {mode}: {x['map_objects']} map objects for {x['true_objects']} real; "
                f"precision {x['precision']}, recall {x['recall']}",
                fontsize=9,
            )
            ax.set_aspect("equal")
            ax.autoscale_view()
            ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    fig.suptitle("map after the survey over the floor plan (grey boxes: true furniture and objects)", fontsize=11)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.97))  # room for the title above the top row
    fig.savefig(path, dpi=100)
    plt.close(fig)

"""The Skill Planner: one skill step -> one ActionGoal with map-frame geometry (pure)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.planner.approach import F64, Facing, approach_pose, free_point_near, polygon_centroid
from services.planner.mapview import MapView, Point2, is_furniture
from services.planner.skills import SKILLS_BY_NAME, USER, Step
from services.planner.worldmap import furniture_of
from shared.geometry import points_in_polygon
from shared.messages import ActionGoal, MapObject, Target

PLACE_INSET_M = 0.12  # how far inside a support's edge an object is put down
HANDOVER_HEIGHT_M = 1.0


class SkillPlanningError(ValueError):
    """A step that has no reachable geometry; ``reason`` is a machine code like ActionResult's."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Geometry:
    """Robot dimensions the approach poses respect (metres, seconds)."""

    approach_distance_m: float = 0.6
    reach_m: float = 0.88
    # a search's look at a piece of furniture stands this much farther back than an approach to act on it
    # (bench/look.py, three seeds: of the looks whose outcome changed, 35 gained the object, 20 lost it)
    look_standoff_m: float = 0.2
    robot_radius_m: float = 0.25
    goal_timeout_s: float = 120.0
    clearance_margin_m: float = 0.05  # beyond the radius, for the robot's own occupancy-grid rounding

    @property
    def clearance_m(self) -> float:
        return self.robot_radius_m + self.clearance_margin_m


class SkillPlanner:
    """Computes goals from the latest map at dispatch time, so a refreshed belief is used.

    ``static_boxes`` are (M, 4) ``[xmin, ymin, xmax, ymax]`` furniture footprints from a world file.
    When given they are the obstacles approach poses keep clear of; the map's own furniture is used
    only without them (a detector's furniture boxes can be far too large and wall off free floor).
    ``facings`` say from which side the world's seats and shelves can be seen into: the robot goes to
    look at one, or at an object standing on one, from that side when it can (a cup on a chair is
    hidden behind the back rest), and from any side when it cannot.
    """

    def __init__(self, geometry: Geometry, static_boxes: F64 | None = None, facings: Sequence[Facing] = ()) -> None:
        self.geometry = geometry
        self.static_boxes = np.zeros((0, 4)) if static_boxes is None else np.asarray(static_boxes, dtype=np.float64)
        self.facings = {f.furniture: f for f in facings}

    def goal(
        self,
        step: Step,
        view: MapView,
        goal_id: str,
        robot_xy: Point2 | None = None,
        holding_label: str | None = None,
        stamp_ns: int = 0,
        avoid_xy: Sequence[Point2] = (),
        look: bool = False,
    ) -> ActionGoal:
        """The ActionGoal for ``step``; ``avoid_xy`` are base positions that already failed for it
        (no path, out of reach). ``look``: a GOTO to furniture only to look at it (a search's), which
        stands ``look_standoff_m`` farther back. Raises SkillPlanningError when no geometry fits."""
        spec = SKILLS_BY_NAME.get(step.skill)
        if spec is None:
            raise SkillPlanningError("invalid_goal", f"unknown skill {step.skill!r}")
        target, label = self._target(step, view, robot_xy, holding_label, avoid_xy, look)
        return ActionGoal(
            goal_id=goal_id,
            action=spec.action,  # type: ignore[arg-type]
            target=target,
            label=label,
            stamp_ns=stamp_ns,
            timeout_s=self.geometry.goal_timeout_s,
        )

    # -------------------------------------------------------------------------- parts
    def _target(
        self,
        step: Step,
        view: MapView,
        robot_xy: Point2 | None,
        holding_label: str | None,
        avoid_xy: Sequence[Point2],
        look: bool = False,
    ) -> tuple[Target, str | None]:
        if step.skill == "GOTO":
            if step.target == USER:
                return self._near_user(view, robot_xy, avoid_xy), None
            if step.target in view.rooms:
                return self._room_point(view, step.target), None
            obj = self._object(view, step.target)
            return self._approach(view, obj, robot_xy, avoid_xy, look), None
        if step.skill in ("LOOK_AT", "PICK"):
            obj = self._object(view, step.target)
            x, y, z = obj.position
            return Target(x=x, y=y, z=z), obj.label
        if step.skill == "PLACE":
            support = self._object(view, step.target)
            return self._place_point(support, robot_xy), holding_label
        user = self._user(view)
        return Target(x=user[0], y=user[1], z=HANDOVER_HEIGHT_M), holding_label

    def _object(self, view: MapView, obj_id: str) -> MapObject:
        obj = view.objects.get(obj_id)
        if obj is None:
            raise SkillPlanningError("target_vanished", f"{obj_id!r} is no longer in the map")
        return obj

    def _user(self, view: MapView) -> Point2:
        if view.user_xy is None:
            raise SkillPlanningError("user_unknown", "the user's position is unknown")
        return view.user_xy

    def _boxes(self, view: MapView, exclude: str | None = None) -> F64:
        if len(self.static_boxes):
            return self.static_boxes
        rows = [
            [f.position[0] - f.extent[0] / 2, f.position[1] - f.extent[1] / 2,
             f.position[0] + f.extent[0] / 2, f.position[1] + f.extent[1] / 2]
            for f in view.furniture()
            if f.id != exclude
        ]  # fmt: skip
        return np.asarray(rows, dtype=np.float64).reshape(-1, 4)

    def _polygon(self, view: MapView, room: str | None) -> list[list[float]] | None:
        return view.rooms[room].polygon if room in view.rooms else None

    def _approach(
        self, view: MapView, obj: MapObject, robot_xy: Point2 | None, avoid_xy: Sequence[Point2], look: bool = False
    ) -> Target:
        g = self.geometry
        room = view.room_of(obj)
        if is_furniture(obj):
            half = (obj.extent[0] / 2, obj.extent[1] / 2)
            back = g.look_standoff_m if look else 0.0
            standoff, limit, exclude = g.robot_radius_m + 0.15 + back, g.robot_radius_m + 0.5 + back, obj.id
        else:
            half, standoff, limit, exclude = (0.0, 0.0), g.approach_distance_m, g.reach_m, None
        facing = self._facing(obj)
        for side in (facing, None) if facing is not None else (None,):
            pose = approach_pose(
                obj.position[:2], half, standoff, limit, self._polygon(view, room), self._boxes(view, exclude),
                g.clearance_m, robot_xy, avoid_xy=avoid_xy, facing=side,
            )  # fmt: skip
            if pose is not None:
                return Target(x=pose.x, y=pose.y, yaw=pose.yaw)
        raise SkillPlanningError(
            "no_approach", f"no free approach pose within {limit:.2f} m of {view.describe(obj.id)}"
        )

    def _facing(self, obj: MapObject) -> Facing | None:
        """The facing of a world seat or shelf (a search's ``<id>/<k>@<h>m`` looks included), or of the one an
        object stands on (its footprint holds the object)."""
        if is_furniture(obj):
            return self.facings.get(furniture_of(obj.id))
        xy = np.asarray([obj.position[:2]], dtype=np.float64)
        return next((f for f in self.facings.values() if points_in_polygon(xy, f.footprint.tolist())[0]), None)

    def _near_user(self, view: MapView, robot_xy: Point2 | None, avoid_xy: Sequence[Point2]) -> Target:
        g = self.geometry
        user = self._user(view)
        room = view.room_at(user)
        pose = approach_pose(
            user, (0.0, 0.0), g.approach_distance_m, 0.9, self._polygon(view, room), self._boxes(view),
            g.clearance_m, robot_xy, avoid_xy=avoid_xy,
        )  # fmt: skip
        if pose is None:
            raise SkillPlanningError("no_approach", "no free pose within 0.9 m of the user")
        return Target(x=pose.x, y=pose.y, yaw=pose.yaw)

    def _room_point(self, view: MapView, room_id: str) -> Target:
        polygon = view.rooms[room_id].polygon
        point = free_point_near(polygon_centroid(polygon), polygon, self._boxes(view), self.geometry.clearance_m)
        if point is None:
            raise SkillPlanningError("no_approach", f"no free floor in the {view.room_name(room_id)}")
        return Target(x=point[0], y=point[1])

    def _place_point(self, support: MapObject, robot_xy: Point2 | None) -> Target:
        """The point of the support's top nearest the robot, ``PLACE_INSET_M`` inside its edge."""
        x, y, z = support.position
        top = z + support.extent[2] / 2
        if robot_xy is None:
            return Target(x=x, y=y, z=top)
        hx = max(0.0, support.extent[0] / 2 - PLACE_INSET_M)
        hy = max(0.0, support.extent[1] / 2 - PLACE_INSET_M)
        px = min(max(robot_xy[0], x - hx), x + hx)
        py = min(max(robot_xy[1], y - hy), y + hy)
        return Target(x=px, y=py, z=top)

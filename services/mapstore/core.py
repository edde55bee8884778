"""MapCore: the semantic map that Detections and RobotState messages update, emitting revision-ordered MapEvents.

Pure (numpy + scipy, no transport). One call per message; each call returns the events it produced, each
event carrying the revision it produced. The snapshot always equals the state reached by applying every
event up to its revision (objects and relations are published records, refreshed only by events).
"""

from __future__ import annotations

import functools
import logging
import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from services.mapstore.association import (
    AssociationParams,
    Grid,
    TrackPoints,
    associate,
    iou_matrix,
    mask_areas,
    predicted_masks,
    project_points,
    rles_to_cells,
)
from services.mapstore.dynamics import (
    VisibilityParams,
    apparent_fraction,
    coarse_depth,
    expected_visibility,
    in_view,
    miss_weight,
    probability,
    update_logodds,
)
from services.mapstore.graph import (
    IN_ROOM,
    EvidenceParams,
    GeometryParams,
    RelationEvidence,
    RelKey,
    RoomGraph,
    geometric_relations,
    without_pairs,
)
from services.mapstore.settings import CoreSettings, FilterMode
from services.mapstore.tracking import ParticleBank, measurement_sigma
from shared.geometry import invert, pose_from_list
from shared.messages import (
    Detections,
    Entity,
    EventKind,
    MapEvent,
    MapObject,
    MapRelation,
    MapSnapshot,
    ObjectState,
    RobotState,
    Room,
)
from shared.vocabulary import THING_CLASSES

__all__ = ["CoreSettings", "FilterMode", "MapCore"]

F64 = NDArray[np.float64]
log = logging.getLogger(__name__)

TENTATIVE = "tentative"
STATE_VERSION = 1
_THINGS = frozenset(THING_CLASSES)
_CODE = {label: k for k, label in enumerate(THING_CLASSES)}  # labels as small ints: cheaper to compare
_BY_ID = operator.attrgetter("id")


class _PerSlot:
    """Per-slot arrays of what a frame's vectorised steps read and write of every track (grown with the
    particle bank); a :class:`_Track` reads and writes its row through :class:`_SlotField` attributes."""

    def __init__(self, capacity: int, points_per_track: int) -> None:
        n = capacity
        self.points = np.zeros((n, points_per_track, 3))  # map-frame surface points, the first points_n real
        self.points_n = np.zeros(n, dtype=np.int64)
        self.extent = np.zeros((n, 3))
        self.code = np.zeros(n, dtype=np.int64)  # the label's _CODE
        self.published = np.zeros((n, 7))  # the published record's position, std and confidence
        self.published_seen = np.zeros(n, dtype=np.int64)  # and its last_seen_ns
        self.logodds = np.zeros(n)
        self.last_seen_ns = np.zeros(n, dtype=np.int64)
        self.hits = np.zeros(n, dtype=np.int64)
        self.tentative_misses = np.zeros(n, dtype=np.int64)
        self.miss_streak = np.zeros(n, dtype=np.int64)
        self.seen_apparent = np.zeros(n)  # inf: never seen at a known size

    def grow(self, capacity: int) -> None:
        for name, old in list(vars(self).items()):
            if old.shape[0] < capacity:
                setattr(
                    self, name, np.concatenate([old, np.zeros((capacity - old.shape[0], *old.shape[1:]), old.dtype)])
                )


class _SlotField:
    """A :class:`_Track` attribute kept in its row of the same-named :class:`_PerSlot` array, read back as
    ``kind`` (a plain Python number)."""

    def __init__(self, kind: type[int] | type[float]) -> None:
        self.kind = kind

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, t: _Track | None, owner: type | None = None) -> Any:
        if t is None:  # looked up on the class
            return self
        return self.kind(getattr(t.per_slot, self.name)[t.slot])

    def __set__(self, t: _Track, value: float) -> None:
        getattr(t.per_slot, self.name)[t.slot] = value


@dataclass(eq=False)
class _Track:
    """One tracked thing; ``id`` is None until the track is confirmed. Its numbers that every frame updates
    (existence log-odds, hits, misses, extent, last sighting, the published record's numbers) live in its
    row of ``per_slot``: its creator sets ``logodds``, ``last_seen_ns`` and ``extent``."""

    key: int
    label: str
    slot: int
    state: str  # TENTATIVE or an ObjectState
    first_seen_ns: int
    per_slot: _PerSlot = field(repr=False)
    id: str | None = None
    miss_at_ns: int = -1  # sensor stamp of the last miss counted against existence (-1: none yet)
    miss_cam: F64 | None = None  # camera position (map frame) at that miss
    colours: dict[str, float] = field(default_factory=dict)  # colour -> decayed evidence; change via add_colour(s)
    agreed: bool = False  # the last measurement agreed with the filter (a tentative track confirms only then)
    held_from: list[float] | None = None
    held_from_room: str | None = None
    _published: MapObject | None = field(init=False, default=None)
    colour: str | None = field(init=False, default=None)  # the colour with the most evidence (ties: alphabetical)

    logodds = _SlotField(float)
    last_seen_ns = _SlotField(int)
    hits = _SlotField(int)
    tentative_misses = _SlotField(int)
    miss_streak = _SlotField(int)  # consecutive frames expected visible but not detected

    def __post_init__(self) -> None:
        self.colour = _best_colour(self.colours)
        self.per_slot.code[self.slot] = _CODE[self.label]
        self.hits, self.tentative_misses, self.miss_streak, self.seen_apparent = 1, 0, 0, None

    @property
    def seen_apparent(self) -> float | None:
        """The smallest apparent size (extent / image width) it was detected at (None: not yet)."""
        v = float(self.per_slot.seen_apparent[self.slot])
        return None if v == math.inf else v

    @seen_apparent.setter
    def seen_apparent(self, value: float | None) -> None:
        self.per_slot.seen_apparent[self.slot] = math.inf if value is None else value

    @property
    def extent(self) -> F64:
        """The box size (m), x/y/z; a view into the per-slot array (copy it to keep it)."""
        out: F64 = self.per_slot.extent[self.slot]
        return out

    @extent.setter
    def extent(self, value: F64 | Sequence[float]) -> None:
        self.per_slot.extent[self.slot] = value

    @property
    def published(self) -> MapObject | None:
        """The record of it last announced (None: never announced)."""
        return self._published

    @published.setter
    def published(self, obj: MapObject | None) -> None:
        self._published = obj
        if obj is not None:
            self.per_slot.published[self.slot] = (*obj.position, *obj.std, obj.confidence)
            self.per_slot.published_seen[self.slot] = obj.last_seen_ns

    def add_colour(self, colour: str, decay: float) -> None:
        """One sighting of ``colour``; the earlier evidence decays by ``decay``."""
        for c in self.colours:
            self.colours[c] *= decay
        self.colours[colour] = self.colours.get(colour, 0.0) + 1.0
        self.colour = colour if len(self.colours) == 1 else _best_colour(self.colours)

    def saw(self, apparent: float | None) -> None:
        """A detection of it at ``apparent`` size (largest extent / image width; None: no sighting)."""
        if apparent is not None and (self.seen_apparent is None or apparent < self.seen_apparent):
            self.seen_apparent = apparent

    def add_colours(self, colours: dict[str, float]) -> None:
        """Another track's colour evidence (the same object seen as a second track)."""
        for c, v in colours.items():
            self.colours[c] = self.colours.get(c, 0.0) + v
        self.colour = _best_colour(self.colours)


class _TrackState(msgspec.Struct, frozen=True):
    key: int
    label: str
    state: str
    mean: list[float]
    std: list[float]
    logodds: float
    first_seen_ns: int
    last_seen_ns: int
    extent: list[float]
    points: bytes  # float32 (K, 3) map frame
    id: str | None
    hits: int
    tentative_misses: int
    miss_streak: int
    colours: dict[str, float]
    held_from: list[float] | None
    held_from_room: str | None
    published: MapObject | None
    agreed: bool = False
    miss_at_ns: int = -1
    miss_cam: list[float] | None = None
    seen_apparent: float | None = None


class _Grave(msgspec.Struct, frozen=True):
    obj: MapObject
    removed_ns: int


class _CoreState(msgspec.Struct, frozen=True):
    version: int
    revision: int
    next_key: int
    id_counters: dict[str, int]
    holding: str | None
    held_key: int | None
    last_stamp_ns: int
    tracks: list[_TrackState]
    evidence: list[tuple[str, str, str, float]]
    active: list[tuple[str, str, str]]
    relations: list[MapRelation]
    graveyard: list[_Grave]


class MapCore:
    """Tracks, semantic graph and revision counter of one robot's map.

    ``rng`` drives the particle filters; ``clock_ns`` (default: the newest input stamp) stamps snapshots.
    """

    def __init__(
        self,
        rooms: list[Room],
        settings: CoreSettings,
        rng: np.random.Generator,
        clock_ns: Callable[[], int] | None = None,
    ) -> None:
        self.settings = settings
        self.rooms = RoomGraph(rooms)
        self.revision = 0
        self._rng = rng
        self._clock = clock_ns
        self._bank = ParticleBank(settings, rng)
        self._per_slot = _PerSlot(self._bank.capacity, settings.points_per_track)
        self._tracks: dict[int, _Track] = {}
        self._next_key = 1
        self._id_counters: dict[str, int] = {}
        self._holding: str | None = None
        self._held_key: int | None = None
        self._last_stamp_ns = 0
        self._evidence = RelationEvidence(
            EvidenceParams(alpha=settings.relation_alpha, add=settings.relation_add, remove=settings.relation_remove)
        )
        self._relations: dict[RelKey, MapRelation] = {}
        self._relations_sorted: list[MapRelation] | None = None  # the values by key; None: stale
        self._relations_dirty = False  # an object event since the last relation refresh
        self._geometry_dirty = False  # an object moved, changed size or state: geometric relations are stale
        self._geometry: set[RelKey] = set()
        self._geometry_generation = 0  # bumped whenever the geometric relation set changes
        self._relation_inputs: tuple[object, ...] = ()  # what the relation set was last computed from
        self._graveyard: list[_Grave] = []
        self._assoc = AssociationParams(
            iou_min=settings.iou_min,
            tiny_mask_cells=settings.tiny_mask_cells,
            tiny_gate_m=settings.tiny_gate_m,
            max_distance_m=settings.associate_max_m,
        )
        self._vis = VisibilityParams(
            min_range_m=settings.min_range_m,
            max_range_m=settings.max_range_m,
            image_margin_px=settings.image_margin_px,
            occlusion_margin_m=settings.occlusion_margin_m,
            min_unoccluded_fraction=settings.min_unoccluded_fraction,
            min_apparent_fraction=settings.min_apparent_fraction,
        )
        self._geom = GeometryParams(on_tolerance_m=settings.on_tolerance_m, next_to_m=settings.next_to_m)
        # An event since the last export that :meth:`replay_updates` cannot redo from the journal alone (an
        # object added, moved, removed, changing state or colour, any relation event): the journal must take a
        # fresh :meth:`export_state` with it. Set here, cleared by whoever stored the export.
        self.needs_snapshot = False

    # ------------------------------------------------------------------------- public reads

    def snapshot(self) -> MapSnapshot:
        """The map at the current revision."""
        objects = sorted((p for t in self._tracks.values() if (p := t.published) is not None), key=_BY_ID)
        relations = self._sorted_relations()
        stamp = self._clock() if self._clock is not None else self._last_stamp_ns
        return MapSnapshot(
            revision=self.revision, stamp_ns=stamp, rooms=self.rooms.rooms, objects=objects, relations=relations
        )

    def _sorted_relations(self) -> list[MapRelation]:
        """The relations in key order (sorted once per change of the relation set)."""
        if self._relations_sorted is None:
            self._relations_sorted = [self._relations[k] for k in sorted(self._relations)]
        return self._relations_sorted

    def shortest_room_path(self, a: str, b: str) -> list[str]:
        """Room ids from ``a`` to ``b`` through doors; [] if unreachable."""
        return self.rooms.shortest_room_path(a, b)

    def track_count(self) -> int:
        """Live tracks, tentative ones included."""
        return len(self._tracks)

    # ------------------------------------------------------------------------- detections

    def apply_detections(self, det: Detections) -> list[MapEvent]:
        """Fold one processed frame into the map; returns the events it produced, revision-ordered."""
        s = self.settings
        now = det.stamp_ns
        self._last_stamp_ns = max(self._last_stamp_ns, now)
        events: list[MapEvent] = []
        T_map_cam = pose_from_list(det.T_map_camera)
        T_cam_map = invert(T_map_cam)
        dc = det.depth_coarse
        grid = Grid(rows=dc.height, cols=dc.width, factor=dc.factor)
        depth = coarse_depth(dc)

        ents = self._usable_entities(det, T_cam_map)
        tracks = list(self._tracks.values())
        centroids = np.asarray([e.centroid for e, _ in ents], dtype=np.float64).reshape(-1, 3)
        near = self._near_view(tracks, det, T_cam_map)
        cand: list[_Track] = []
        if ents and tracks:
            labels = {e.label for e, _ in ents}
            all_slots = np.asarray([t.slot for t in tracks], dtype=np.int64)
            means = self._bank.mean[all_slots]
            # per axis, (tracks, detections) squared offsets, reused for the gate below (one (T, M, 3) array
            # broadcast over its length-3 axis is several times slower)
            sq_all = [np.square(means[:, i, None] - centroids[None, :, i]) for i in range(3)]
            d_all = np.sqrt(sq_all[0] + sq_all[1] + sq_all[2])
            close = np.asarray((d_all <= s.associate_max_m).any(axis=1))
            rows = [k for k, t in enumerate(tracks) if t.label in labels and (near[k] or close[k])]
            cand = [tracks[k] for k in rows]
        pairs: list[tuple[int, int]] = []
        if cand and ents:
            det_masks = rles_to_cells([e.mask for e, _ in ents], grid)
            slots = np.asarray([t.slot for t in cand], dtype=np.int64)
            pred = predicted_masks(det.camera, T_cam_map, self._points_of(slots), grid, s.splat_radius_m)
            iou = iou_matrix(pred, det_masks)
            dist = d_all[rows]
            ent_code = np.fromiter((_CODE[e.label] for e, _ in ents), dtype=np.int64, count=len(ents))
            same = self._per_slot.code[slots][:, None] == ent_code[None, :]
            # confirmed tracks win ties, but only for detections their filter would accept (a moved
            # object's detection goes to the tentative track at its new place, not to the old track)
            sig2 = measurement_sigma(np.asarray([d for _, d in ents]), s.meas_sigma_base_m, s.meas_sigma_per_m2) ** 2
            std2 = self._bank.std[slots] ** 2
            gate2 = sum(sq_all[i][rows] / (std2[:, i, None] + sig2[None, :]) for i in range(3))
            is_confirmed = np.asarray([t.id is not None for t in cand])
            bonus = np.where(is_confirmed[:, None] & (gate2 <= s.gate_chi2), s.confirmed_bonus, 0.0)
            pairs = associate(
                iou,
                same,
                dist,
                mask_areas(pred),
                det_masks.area,
                self._assoc,
                bonus,
            )
        matched_track = {cand[ti].key: di for ti, di in pairs}
        matched_det = {di for _, di in pairs}
        entity_track: dict[int, _Track] = {}

        # -- filter updates of matched, not-held tracks (one vectorised pass)
        upd = [(cand[ti], di) for ti, di in pairs if cand[ti].state != "held"]
        if upd:
            slots = np.asarray([t.slot for t, _ in upd], dtype=np.int64)
            z = np.asarray([ents[di][0].centroid for _, di in upd], dtype=np.float64)
            depth_m = np.asarray([ents[di][1] for _, di in upd], dtype=np.float64)
            outcome = self._bank.update(slots, z, depth_m)
            used = outcome.in_gate | outcome.reinit
            measured = np.asarray([ents[di][0].extent for _, di in upd], dtype=np.float64)
            old = self._per_slot.extent[slots]
            extent = np.where(outcome.reinit[:, None], measured, 0.7 * old + 0.3 * measured)
            self._per_slot.extent[slots[used]] = extent[used]
            for (t, _), u in zip(upd, used.tolist(), strict=True):
                t.agreed = u
            self._store_points(slots[used].tolist(), [ents[di][0] for (_, di), u in zip(upd, used, strict=True) if u])
        sizes = self._apparent_sizes(det, ents)
        ps = self._per_slot
        if pairs:
            hit_slots = np.fromiter((cand[ti].slot for ti, _ in pairs), dtype=np.int64, count=len(pairs))
            # what _Track.saw does, for all at once: the smallest apparent size yet
            ps.seen_apparent[hit_slots] = np.fmin(ps.seen_apparent[hit_slots], [sizes[di] for _, di in pairs])
            ps.hits[hit_slots] += 1
            ps.last_seen_ns[hit_slots] = now
            ps.tentative_misses[hit_slots] = 0
        for ti, di in pairs:
            t = cand[ti]
            e = ents[di][0]
            entity_track[e.index] = t
            colour = e.attributes.get("colour")
            if colour:
                t.add_colour(colour, s.colour_decay)

        # -- unmatched detections start tentative tracks (held object seen in the gripper excepted)
        held = self._tracks.get(self._held_key) if self._held_key is not None else None
        for di, (e, depth_e) in enumerate(ents):
            if di in matched_det:
                continue
            if (
                held is not None
                and e.label == held.label
                and np.linalg.norm(np.asarray(e.centroid) - self._bank.mean[held.slot]) <= s.held_absorb_radius_m
            ):
                entity_track[e.index] = held
                held.last_seen_ns = now
                continue
            t = self._new_track(e, depth_e, now)
            t.saw(sizes[di])
            entity_track[e.index] = t

        # -- existence: hits up, visible misses down, occluded untouched
        live = [
            t
            for k, t in enumerate(tracks)
            if t.state != "held" and t.key in self._tracks and (near[k] or t.key in matched_track)
        ]
        touched = {t.key for t in live} | {t.key for t in entity_track.values()}
        if live:
            slots = np.asarray([t.slot for t in live], dtype=np.int64)
            ext = self._per_slot.extent[slots].max(axis=1)
            # a miss is evidence of absence down to min_apparent_fraction, or down to the smallest size at
            # which the detector has already seen this very object
            seen = ps.seen_apparent[slots]
            hit = np.asarray([t.key in matched_track for t in live], dtype=bool)
            visible = np.zeros(len(live), dtype=bool)  # expected seen: only a track not detected needs to know
            floor = np.minimum(s.min_apparent_fraction, seen)
            look = np.flatnonzero(~hit)  # not detected: was it expected seen? (out of view: no, whatever its points)
            look = look[in_view(det.camera, T_cam_map, self._bank.mean[slots[look]], ext[look], self._vis, floor[look])]
            if look.size:
                visible[look] = expected_visibility(
                    det.camera, T_cam_map, self._bank.mean[slots[look]], self._points_of(slots[look]),
                    ext[look], depth, grid, self._vis, min_apparent=floor[look],
                ).visible  # fmt: skip
            counted = self._counted_misses(live, visible & ~hit, T_map_cam[:3, 3], now)
            weight = np.ones(len(live))
            if counted.any():
                depth_c = self._bank.mean[slots] @ T_cam_map[2, :3] + T_cam_map[2, 3]
                apparent = apparent_fraction(det.camera, depth_c, ext)
                ramp = miss_weight(apparent, s.min_apparent_fraction, s.miss_full_apparent_fraction)
                weight = np.where(apparent >= seen, 1.0, ramp)
            ps.logodds[slots] = update_logodds(
                ps.logodds[slots], hit, counted, s.logodds_hit, s.logodds_miss * weight, s.logodds_max
            )
            missed = visible & ~hit
            ps.miss_streak[slots] = np.where(hit, 0, ps.miss_streak[slots] + missed)
            tentative = np.fromiter((t.state == TENTATIVE for t in live), dtype=bool, count=len(live))
            ps.tentative_misses[slots] += missed & tentative

        # -- lifecycle: drop, confirm, go missing, remove, come back (only tracks this frame touched change)
        for t in list(self._tracks.values()):
            if t.state == TENTATIVE:
                if t.tentative_misses >= s.tentative_max_misses or now - t.first_seen_ns > s.tentative_timeout_s * 1e9:
                    self._drop(t)
                elif t.hits >= s.confirm_observations and t.agreed:
                    events += self._confirm(t, now)
                    touched.add(t.key)
        # Until one of them changes, only the few that are unlikely, missed in a row or missing can; after a
        # change (which can touch other tracks) every one is looked at.
        order = sorted(touched)
        known = [self._tracks[tk] for tk in order if tk in self._tracks]
        k_slots = np.fromiter((t.slot for t in known), dtype=np.int64, count=len(known))
        worry = (ps.logodds[k_slots] < _logit(max(s.remove_below, s.missing_below)) + 1e-6) | (
            ps.miss_streak[k_slots] >= s.move_min_misses
        )
        check = {t.key for t, w in zip(known, worry.tolist(), strict=True) if w or t.state == "missing"}
        changed_one = False
        for tk in order:
            if tk not in self._tracks or not (changed_one or tk in check):
                continue
            t = self._tracks[tk]
            if t.id is None or t.state == "held":
                continue
            p = 1.0 / (1.0 + math.exp(-t.logodds))
            if p < s.remove_below:
                events += self._remove(t, now)
                changed_one = True
            elif t.state == "present" and p < s.missing_below:
                t.state = "missing"
                events += self._publish(t, now)
                events += self._merge_moved(t, now)
                changed_one = True
            elif (
                t.state == "present"
                and t.miss_streak >= s.move_min_misses
                and now - t.miss_at_ns <= s.move_recent_s * 1e9
                and t.key not in matched_track
            ):
                events += self._merge_moved(t, now)
                changed_one = True
            elif t.state == "missing" and t.key in matched_track and p >= s.missing_below:
                t.state = "present"
                events += self._publish(t, now)
                changed_one = True
        events += self._merge_duplicates(sorted(touched), now)
        confirmed = [self._tracks[tk] for tk in sorted(touched) if tk in self._tracks and self._tracks[tk].id]
        for k in np.flatnonzero(self._changed_many(confirmed)).tolist():
            events += self._publish(confirmed[k], now, changed=True)

        # -- relations
        reported: dict[RelKey, float] = {}
        for r in det.relations:
            if r.score < s.relation_min_score:
                continue
            a, b = entity_track.get(r.subject), entity_track.get(r.object)
            if a is None or b is None or a.id is None or b.id is None or a.id == b.id:
                continue
            if a.key not in self._tracks or b.key not in self._tracks:
                continue  # merged into another object this frame
            if a.state == "held" or b.state == "held":
                continue  # in the gripper it stands on nothing (geometry leaves it out too)
            key = (a.id, r.predicate, b.id)
            reported[key] = max(reported.get(key, 0.0), r.score)
        seen_ids = {t.id for t in entity_track.values() if t.id is not None and t.key in self._tracks}
        active_before = set(self._evidence.active)
        self._evidence.observe_ids(seen_ids, reported)
        if self._evidence.active != active_before:
            self._relations_dirty = True
        events += self._refresh_relations(now)
        return events

    def _counted_misses(self, live: list[_Track], missed: NDArray[np.bool_], cam: F64, now: int) -> NDArray[np.bool_]:
        """Which visible misses count against existence: every one of a tentative track (a spurious detection
        goes fast), but for an object at most one per ``miss_interval_s`` of sensor time, unless the camera moved
        ``miss_viewpoint_m`` or turned ``miss_viewpoint_deg`` around the object since the last counted one."""
        s = self.settings
        out = np.zeros(len(live), dtype=bool)
        cos_min = math.cos(math.radians(s.miss_viewpoint_deg))
        for k in np.flatnonzero(missed):
            t = live[int(k)]
            if t.id is not None and t.miss_cam is not None and now - t.miss_at_ns < s.miss_interval_s * 1e9:
                here = self._bank.mean[t.slot]
                a, b = cam - here, t.miss_cam - here
                na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
                same_place = float(np.linalg.norm(cam - t.miss_cam)) < s.miss_viewpoint_m
                if same_place and (na < 1e-6 or nb < 1e-6 or float(a @ b) >= cos_min * na * nb):
                    continue  # the same view moments later: the detector's failure repeating
            out[k] = True
            t.miss_at_ns, t.miss_cam = now, cam.copy()
        return out

    def _near_view(self, tracks: list[_Track], det: Detections, T_cam_map: F64) -> NDArray[np.bool_]:
        """Tracks whose centroid projects within 1.5 image sizes of the image, in front and within range."""
        if not tracks:
            return np.zeros(0, dtype=bool)
        cam = det.camera
        slots = np.asarray([t.slot for t in tracks], dtype=np.int64)
        u, v, z = project_points(cam, T_cam_map, self._bank.mean[slots])
        with np.errstate(invalid="ignore"):
            out: NDArray[np.bool_] = (
                np.isfinite(u)
                & (z > 0)
                & (z <= self.settings.max_range_m + 1.0)
                & (u >= -0.5 * cam.width)
                & (u <= 1.5 * cam.width)
                & (v >= -0.5 * cam.height)
                & (v <= 1.5 * cam.height)
            )
        return out

    @staticmethod
    def _apparent_sizes(det: Detections, ents: list[tuple[Entity, float]]) -> list[float]:
        """Each usable entity's largest extent as a share of the image width, at its camera depth."""
        if not ents:
            return []
        ext = np.asarray([max(e.extent) for e, _ in ents], dtype=np.float64)
        depth = np.asarray([d for _, d in ents], dtype=np.float64)
        return [float(a) for a in apparent_fraction(det.camera, depth, ext)]

    def _usable_entities(self, det: Detections, T_cam_map: F64) -> list[tuple[Entity, float]]:
        """Thing-class entities above the score, within range, with their camera depth (m)."""
        s = self.settings
        kept = [e for e in det.entities if e.label in _THINGS and e.score >= s.min_score]
        if not kept:
            return []
        c = np.asarray([e.centroid for e in kept], dtype=np.float64)
        depth = (c @ T_cam_map[2, :3] + T_cam_map[2, 3]).tolist()
        return [(e, z) for e, z in zip(kept, depth, strict=True) if s.min_range_m <= z <= s.max_range_m]

    # ------------------------------------------------------------------------- robot state

    def apply_state(self, state: RobotState) -> list[MapEvent]:
        """Follow the gripper: a newly held label becomes ``held``; a released one is placed at the gripper."""
        s = self.settings
        now = state.stamp_ns
        self._last_stamp_ns = max(self._last_stamp_ns, now)
        T = pose_from_list(state.T_map_base)
        gripper = T[:3, :3] @ np.asarray(s.gripper_offset_base_m) + T[:3, 3]
        events: list[MapEvent] = []
        held = self._tracks.get(self._held_key) if self._held_key is not None else None
        if state.holding != self._holding:
            if held is not None:
                self._move_slot(held, gripper)
                held.state = "present"
                held.logodds = s.logodds_max
                held.last_seen_ns = now
                self._bank.reset(held.slot, gripper, np.full(3, s.place_sigma_m))
                from_pos, from_room = held.held_from, held.held_from_room
                held.held_from = held.held_from_room = None
                events += self._publish(held, now, kind="object_moved", from_position=from_pos, from_room=from_room)
                log.info("%s placed at %s", held.id, np.round(gripper, 3).tolist())
            self._held_key = None
            self._holding = state.holding
            if state.holding is not None:
                pick = self._pick_candidate(state.holding, gripper)
                if pick is None:
                    log.warning("robot holds a %s the map has no object for near the gripper", state.holding)
                else:
                    self._held_key = pick.key
                    if pick.published is not None:
                        pick.held_from = list(pick.published.position)
                        pick.held_from_room = pick.published.room
                    pick.state = "held"
                    self._left_its_place(pick)
                    self._move_slot(pick, gripper)
                    pick.last_seen_ns = now
                    events += self._publish(pick, now, kind="object_updated")
        elif held is not None:
            self._move_slot(held, gripper)
            pub = held.published
            if pub is None or np.linalg.norm(gripper - np.asarray(pub.position)) >= s.held_publish_min_move_m:
                events += self._publish(held, now, kind="object_updated")
        events += self._refresh_relations(now)
        return events

    def _pick_candidate(self, label: str, gripper: F64) -> _Track | None:
        best: _Track | None = None
        best_d = self.settings.grasp_radius_m
        for t in self._tracks.values():
            if t.id is None or t.label != label or t.state == "held":
                continue
            d = float(np.linalg.norm(self._bank.mean[t.slot] - gripper))
            if d <= best_d:
                best, best_d = t, d
        return best

    def _move_slot(self, t: _Track, to: F64) -> None:
        delta = np.asarray(to, dtype=np.float64) - self._bank.mean[t.slot]
        self._bank.translate(t.slot, delta)
        self._per_slot.points[t.slot, : self._per_slot.points_n[t.slot]] += delta

    # ------------------------------------------------------------------------- admin

    def remove_object(self, object_id: str) -> list[MapEvent]:
        """Delete an object by id (admin); [] when no such object."""
        for t in list(self._tracks.values()):
            if t.id == object_id:
                now = self._clock() if self._clock is not None else self._last_stamp_ns
                events = self._remove(t, now)
                return events + self._refresh_relations(now)
        return []

    # ------------------------------------------------------------------------- persistence

    def export_state(self) -> bytes:
        """msgpack of everything needed to resume: tracks (mean, std, evidence), relations, revision."""
        tracks = []
        for t in sorted(self._tracks.values(), key=lambda t: t.key):
            n = int(self._per_slot.points_n[t.slot])
            tracks.append(
                _TrackState(
                    key=t.key,
                    label=t.label,
                    state=t.state,
                    mean=self._bank.mean[t.slot].tolist(),
                    std=self._bank.std[t.slot].tolist(),
                    logodds=t.logodds,
                    first_seen_ns=t.first_seen_ns,
                    last_seen_ns=t.last_seen_ns,
                    extent=t.extent.tolist(),
                    points=self._per_slot.points[t.slot, :n].astype("<f4").tobytes(),
                    id=t.id,
                    hits=t.hits,
                    tentative_misses=t.tentative_misses,
                    miss_streak=t.miss_streak,
                    colours=dict(t.colours),
                    held_from=t.held_from,
                    held_from_room=t.held_from_room,
                    published=t.published,
                    agreed=t.agreed,
                    miss_at_ns=t.miss_at_ns,
                    miss_cam=None if t.miss_cam is None else t.miss_cam.tolist(),
                    seen_apparent=t.seen_apparent,
                )
            )
        state = _CoreState(
            version=STATE_VERSION,
            revision=self.revision,
            next_key=self._next_key,
            id_counters=dict(self._id_counters),
            holding=self._holding,
            held_key=self._held_key,
            last_stamp_ns=self._last_stamp_ns,
            tracks=tracks,
            evidence=[(k[0], k[1], k[2], v) for k, v in sorted(self._evidence.evidence.items())],
            active=sorted(self._evidence.active),
            relations=list(self._sorted_relations()),
            graveyard=list(self._graveyard),
        )
        return msgspec.msgpack.encode(state)

    @classmethod
    def import_state(
        cls,
        data: bytes,
        rooms: list[Room],
        settings: CoreSettings,
        rng: np.random.Generator,
        clock_ns: Callable[[], int] | None = None,
    ) -> MapCore:
        """Rebuild a core from :meth:`export_state`; particles are re-drawn from each track's mean and std."""
        state = msgspec.msgpack.decode(data, type=_CoreState)
        if state.version != STATE_VERSION:
            raise ValueError(f"map state version {state.version}, this core reads {STATE_VERSION}")
        core = cls(rooms, settings, rng, clock_ns)
        core.revision = state.revision
        core._next_key = state.next_key
        core._id_counters = dict(state.id_counters)
        core._holding = state.holding
        core._held_key = state.held_key
        core._last_stamp_ns = state.last_stamp_ns
        for ts in state.tracks:
            slot = core._bank.add(np.asarray(ts.mean), np.asarray(ts.std))
            core._ensure_slot_capacity()
            pts = np.frombuffer(ts.points, dtype="<f4").reshape(-1, 3).astype(np.float64)
            core._per_slot.points[slot, : pts.shape[0]] = pts
            core._per_slot.points_n[slot] = pts.shape[0]
            t = core._tracks[ts.key] = _Track(
                key=ts.key,
                label=ts.label,
                slot=slot,
                state=ts.state,
                first_seen_ns=ts.first_seen_ns,
                per_slot=core._per_slot,
                id=ts.id,
                colours=dict(ts.colours),
                held_from=ts.held_from,
                held_from_room=ts.held_from_room,
                agreed=ts.agreed,
                miss_at_ns=ts.miss_at_ns,
                miss_cam=None if ts.miss_cam is None else np.asarray(ts.miss_cam, dtype=np.float64),
            )
            t.logodds, t.last_seen_ns, t.extent, t.published = ts.logodds, ts.last_seen_ns, ts.extent, ts.published
            t.hits, t.tentative_misses, t.miss_streak = ts.hits, ts.tentative_misses, ts.miss_streak
            t.seen_apparent = ts.seen_apparent
        core._evidence.evidence = {(s, p, o): v for s, p, o, v in state.evidence}
        core._evidence.active = {(s, p, o) for s, p, o in state.active}
        core._relations = {(r.subject, r.predicate, r.object): r for r in state.relations}
        core._relations_sorted = None
        core._graveyard = list(state.graveyard)
        core._geometry_dirty = True
        return core

    def replay_updates(self, events: Sequence[MapEvent]) -> None:
        """Re-apply journalled events after :meth:`import_state`: the restore of a state older than the journal.

        Only what :attr:`needs_snapshot` lets the journal hold without a fresh state: ``object_updated`` events
        keeping the object's state and attributes. Each payload becomes its track's published record and sets
        the track's filter (re-drawn at its position and std), surface points (shifted along), extent,
        existence and timestamps, so the snapshot equals the one at the last event's revision. Raises
        ValueError on a gap in revisions or an event it cannot redo.
        """
        by_id = {t.id: t for t in self._tracks.values() if t.id is not None}
        for ev in sorted(events, key=lambda e: e.revision):
            obj = ev.payload
            if ev.revision != self.revision + 1:
                raise ValueError(f"journal gap: event {ev.revision} after revision {self.revision}")
            t = by_id.get(obj.id) if isinstance(obj, MapObject) and ev.kind == "object_updated" else None
            pub = None if t is None else t.published
            if (
                t is None
                or pub is None
                or not isinstance(obj, MapObject)
                or (obj.state, obj.attributes)
                != (
                    pub.state,
                    pub.attributes,
                )
            ):
                raise ValueError(f"event {ev.revision} ({ev.kind}) cannot be re-applied to the stored state")
            position = np.asarray(obj.position, dtype=np.float64)
            self._move_slot(t, position)
            self._bank.reset(t.slot, position, np.asarray(obj.std, dtype=np.float64))
            t.extent = np.asarray(obj.extent, dtype=np.float64)
            p = min(max(obj.confidence, 1e-3), 1.0 - 1e-3)
            t.logodds = min(math.log(p / (1.0 - p)), self.settings.logodds_max)
            t.last_seen_ns = obj.last_seen_ns
            t.hits = obj.observations
            t.published = obj
            self.revision = ev.revision
            self._last_stamp_ns = max(self._last_stamp_ns, ev.stamp_ns)
        self._geometry_dirty = True

    # ------------------------------------------------------------------------- internals: tracks

    def _ensure_slot_capacity(self) -> None:
        self._per_slot.grow(self._bank.capacity)

    def _store_points(self, slots: Sequence[int], ents: Sequence[Entity]) -> None:
        """Keep up to ``points_per_track`` of each entity's map-frame surface points (or its centroid) in its
        slot (one decode of all their points, a slice each)."""
        k = self.settings.points_per_track
        bufs = [e.points for e in ents]
        every = np.frombuffer(b"".join(bufs), dtype="<f4").reshape(-1, 3)
        at = 0
        for slot, e, buf in zip(slots, ents, bufs, strict=True):
            n = len(buf) // 12
            pts = every[at : at + n]
            at += n
            if n == 0:
                self._per_slot.points[slot, 0] = e.centroid
                n = 1
            elif n > k:
                self._per_slot.points[slot] = pts[_spread(n, k)]
                n = k
            else:
                self._per_slot.points[slot, :n] = pts
            self._per_slot.points_n[slot] = n

    def _points_of(self, slots: NDArray[np.int64]) -> TrackPoints:
        """The stored points of ``slots``, gathered flat by index (a boolean mask of the padded rows is 4x slower)."""
        n = self._per_slot.points_n[slots]
        owner = np.repeat(np.arange(slots.size), n)
        index = np.repeat(slots * self._per_slot.points.shape[1] - (np.cumsum(n) - n), n) + np.arange(owner.size)
        return TrackPoints(self._per_slot.points.reshape(-1, 3).take(index, axis=0), owner, slots.size)

    def _new_track(self, e: Entity, depth_m: float, now: int) -> _Track:
        slot = self._bank.add_measured(np.asarray(e.centroid, dtype=np.float64), depth_m)
        self._ensure_slot_capacity()
        self._store_points([slot], [e])
        t = _Track(
            key=self._next_key,
            label=e.label,
            slot=slot,
            state=TENTATIVE,
            first_seen_ns=now,
            per_slot=self._per_slot,
        )
        t.logodds, t.last_seen_ns, t.extent = self.settings.logodds_init, now, e.extent
        colour = e.attributes.get("colour")
        if colour:
            t.add_colour(colour, 1.0)
        self._next_key += 1
        self._tracks[t.key] = t
        return t

    def _drop(self, t: _Track) -> None:
        """Forget a track silently (tentative or merged)."""
        self._tracks.pop(t.key, None)
        self._bank.free(t.slot)
        self._per_slot.points_n[t.slot] = 0
        if self._held_key == t.key:
            self._held_key = None

    def _confirm(self, t: _Track, now: int) -> list[MapEvent]:
        """A tentative track becomes an object, or is recognised as one that moved here.

        It is a moved object when a same-label object is ``missing``, or was expected visible and missed in
        the last ``move_min_misses`` frames, or was removed within the window, and their colours agree
        (:func:`_same_colour`).
        """
        s = self.settings
        known = self._coinciding(t)
        if known is not None and (known.label == t.label or known.hits >= t.hits):
            return self._absorb(known, t, now)
        window_ns = s.moved_window_s * 1e9
        here = self._bank.mean[t.slot]
        best: _Track | None = None
        best_d = np.inf
        movable = t.label not in s.static_labels  # a second shelf is another shelf, not the first one moved
        colour = t.colour
        for o in self._tracks.values() if movable else ():
            if o.id is None or o.label != t.label or o.state == "held" or o.key == t.key:
                continue
            if not _same_colour(o.colour, colour):
                continue
            if o.state != "missing" and (
                o.miss_streak < s.move_min_misses or now - o.miss_at_ns > s.move_recent_s * 1e9
            ):
                continue  # still present and not just looked for in vain: the new one is another object
            d = float(np.linalg.norm(self._bank.mean[o.slot] - here))
            if d < best_d:
                best, best_d = o, d
        if best is not None:
            return self._take_over(best, t, now)
        graves = [
            g
            for g in self._graveyard
            if g.obj.label == t.label
            and now - g.removed_ns <= window_ns
            and movable
            and _same_colour(g.obj.attributes.get("colour"), colour)
        ]
        if graves:
            g = min(graves, key=lambda g: float(np.linalg.norm(np.asarray(g.obj.position) - here)))
            self._graveyard.remove(g)
            t.id = g.obj.id
            t.first_seen_ns = min(t.first_seen_ns, g.obj.first_seen_ns)
            t.hits += g.obj.observations
            t.state = "present"
            t.published = g.obj
            gap = float(np.linalg.norm(np.asarray(g.obj.position) - here))
            log.info("%s reappeared %.2f m from where it was removed", t.id, gap)
            return self._publish(t, now, kind="object_moved", from_position=list(g.obj.position), from_room=g.obj.room)
        n = self._id_counters.get(t.label, 0) + 1
        self._id_counters[t.label] = n
        t.id = f"{t.label}-{n}"
        t.state = "present"
        return self._publish(t, now)

    def _coinciding(self, t: _Track, same_label_only: bool = False) -> _Track | None:
        """A confirmed object that tentative ``t`` is part of or coincides with (:func:`_coincide`); the same
        label first, then the one seen most."""
        others = [o for o in self._tracks.values() if o.id is not None and o.key != t.key and o.state != "held"]
        if not others:
            return None
        ok = self._coincide([t], others, same_label=same_label_only)[0]
        fits = [o for o, k in zip(others, ok, strict=True) if k]
        return max(fits, key=lambda o: (o.label == t.label, o.hits)) if fits else None

    def _coincide(self, rows: list[_Track], cols: list[_Track], same_label: bool = False) -> NDArray[np.bool_]:
        """``[i, j]``: whether the boxes of ``rows[i]`` and ``cols[j]`` (axis-aligned, at their means) are one
        object: of the same label when they share ``duplicate_overlap`` of the smaller box or one is a flat
        piece resting on the other's top or bottom over the same footprint (:func:`_a_part`: a bottle's cap
        segmented apart), of another label at a 3D IoU of ``misread_iou`` (an apple in a bowl is not the bowl
        misread; not tested with ``same_label``). A track never coincides with itself."""
        s = self.settings

        def arrays(tracks: list[_Track]) -> tuple[F64, F64, NDArray[np.int64], NDArray[np.int64]]:
            slots = np.fromiter((t.slot for t in tracks), dtype=np.int64, count=len(tracks))
            return self._bank.mean[slots], self._per_slot.extent[slots], self._per_slot.code[slots], slots

        cb, eb, label_b, slot_b = arrays(cols)
        ca, ea, label_a, slot_a = (cb, eb, label_b, slot_b) if rows is cols else arrays(rows)
        lo_a, hi_a, lo_b, hi_b = ca - ea / 2, ca + ea / 2, cb - eb / 2, cb + eb / 2
        ok = np.zeros((len(rows), len(cols)), dtype=bool)
        # every test needs the footprints to overlap: find those few pairs first, test only them
        if rows is cols:
            i, j = _overlapping_footprints(lo_a, hi_a)
        else:
            wx = np.minimum(hi_a[:, None, 0], hi_b[None, :, 0]) - np.maximum(lo_a[:, None, 0], lo_b[None, :, 0])
            wy = np.minimum(hi_a[:, None, 1], hi_b[None, :, 1]) - np.maximum(lo_a[:, None, 1], lo_b[None, :, 1])
            i, j = np.nonzero((wx > 0) & (wy > 0))
        same = label_a[i] == label_b[j]
        keep = (slot_a[i] != slot_b[j]) & (same if same_label else True)  # live tracks have distinct slots
        i, j, same = i[keep], j[keep], same[keep]
        if i.size == 0:
            return ok
        w = np.minimum(hi_a[i], hi_b[j]) - np.maximum(lo_a[i], lo_b[j])
        np.maximum(w, 0.0, out=w)
        both = w[:, 0] * w[:, 1] * w[:, 2]
        vol_a, vol_b = ea[i].prod(axis=1), eb[j].prod(axis=1)
        duplicate = (both > 0) & (both >= s.duplicate_overlap * np.minimum(vol_a, vol_b))
        misread = (both > 0) & (both >= s.misread_iou * (vol_a + vol_b - both))
        ok[i, j] = np.where(same, duplicate | _a_part(lo_a[i], hi_a[i], lo_b[j], hi_b[j]), misread)
        return ok

    def _merge_duplicates(self, keys: list[int], now: int) -> list[MapEvent]:
        """:meth:`_merge_duplicate` for the confirmed tracks of ``keys``, in key order. One pairwise test of
        every confirmed object against the others finds the few that coincide with another; a merge only
        removes tracks, so a track without a match in it has none afterwards either."""
        confirmed = [o for o in self._tracks.values() if o.id is not None and o.state != "held"]
        if len(confirmed) < 2:
            return []
        mine = set(keys)
        maybe = np.flatnonzero(self._coincide(confirmed, confirmed, same_label=True).any(axis=1)).tolist()
        events: list[MapEvent] = []
        for t in sorted((confirmed[k] for k in maybe if confirmed[k].key in mine), key=lambda t: t.key):
            if self._tracks.get(t.key) is t:
                events += self._merge_duplicate(t, now)
        return events

    def _merge_duplicate(self, t: _Track, now: int) -> list[MapEvent]:
        """Two confirmed objects of ``t``'s label whose boxes came to coincide (their filters converged on
        the same thing) are one: the one first seen keeps its id, the other is removed."""
        other = self._coinciding(t, same_label_only=True)
        if other is None:
            return []
        keep, gone = (other, t) if other.first_seen_ns <= t.first_seen_ns else (t, other)
        events: list[MapEvent] = []
        if gone.published is not None:
            events += self._emit("object_removed", gone.published, now)
        if gone.id is not None and keep.id is not None:
            self._evidence.rename(gone.id, keep.id)
        keep.hits += gone.hits
        keep.saw(gone.seen_apparent)
        keep.last_seen_ns = max(keep.last_seen_ns, gone.last_seen_ns)
        log.info("%s and %s are one %s: keeping %s", keep.id, gone.id, keep.label, keep.id)
        self._drop(gone)
        if keep.state == "missing":
            keep.state = "present"
            keep.logodds = max(keep.logodds, self.settings.logodds_init)
            events += self._publish(keep, now)
        self._relations_dirty = True
        return events

    def _absorb(self, known: _Track, t: _Track, now: int) -> list[MapEvent]:
        """``t`` is ``known`` seen again as a second track (a split mask, a missed association) or under
        another class (a mug read as a bottle): ``known`` keeps its id and gets the sighting, ``t`` goes."""
        known.hits += t.hits if known.label == t.label else 0
        known.last_seen_ns = max(known.last_seen_ns, t.last_seen_ns)
        if known.label == t.label:
            known.saw(t.seen_apparent)
        self._drop(t)
        log.debug("a new %s coincides with %s: the same object", t.label, known.id)
        if known.label == t.label and known.state == "missing":
            known.state = "present"
            known.miss_streak = 0
            known.logodds = max(known.logodds, self.settings.logodds_init)
            return self._publish(known, now)
        return []

    def _take_over(self, old: _Track, new: _Track, now: int) -> list[MapEvent]:
        """``old`` (missing, same label) moved to where ``new`` is: ``old`` keeps its id and takes ``new``'s filter."""
        events: list[MapEvent] = []
        self._left_its_place(old)
        if new.id is not None and new.published is not None:
            events += self._emit("object_removed", new.published, now)
            self._evidence.rename(new.id, old.id or new.id)
        pub = old.published
        mean, std = self._bank.mean[new.slot].copy(), self._bank.std[new.slot].copy()
        self._bank.reset(old.slot, mean, std)
        n = int(self._per_slot.points_n[new.slot])
        self._per_slot.points[old.slot, :n] = self._per_slot.points[new.slot, :n]
        self._per_slot.points_n[old.slot] = n
        old.extent = new.extent.copy()
        old.state = "present"
        old.miss_streak = 0
        old.logodds = max(new.logodds, self.settings.logodds_init)
        old.last_seen_ns = max(old.last_seen_ns, new.last_seen_ns)
        old.hits += new.hits
        old.saw(new.seen_apparent)
        old.add_colours(new.colours)
        self._drop(new)
        log.info("%s moved (seen again as a new %s)", old.id, old.label)
        events += self._publish(
            old,
            now,
            kind="object_moved",
            from_position=None if pub is None else list(pub.position),
            from_room=None if pub is None else pub.room,
        )
        return events

    def _merge_moved(self, old: _Track, now: int) -> list[MapEvent]:
        """``old`` is being missed where it should be seen: a same-label object of an agreeing colour first seen
        after ``old`` was last seen (within the window) is ``old``, moved. ``old`` keeps its id; the newer one is
        removed."""
        if old.label in self.settings.static_labels:
            return []
        window_ns = self.settings.moved_window_s * 1e9
        here = self._bank.mean[old.slot]
        colour = old.colour
        cands = [
            t
            for t in self._tracks.values()
            if t.id is not None
            and t.key != old.key
            and t.label == old.label
            and t.state == "present"
            and t.first_seen_ns >= old.last_seen_ns
            and now - t.first_seen_ns <= min(window_ns, self.settings.move_recent_s * 1e9)
            and _same_colour(t.colour, colour)
        ]
        if not cands:
            return []
        new = min(cands, key=lambda t: float(np.linalg.norm(self._bank.mean[t.slot] - here)))
        return self._take_over(old, new, now)

    def _left_its_place(self, t: _Track) -> None:
        """``t`` was picked up, or found again elsewhere: what the model said of it held at its old place,
        and the other end of a relation may never be seen with it again to wear that evidence down. (A
        short move the filter follows in view keeps it: the frames that see both ends weigh it.)"""
        if t.id is not None:
            self._evidence.forget(t.id)

    def _remove(self, t: _Track, now: int) -> list[MapEvent]:
        events: list[MapEvent] = []
        if t.published is not None and t.id is not None:
            events += self._emit("object_removed", t.published, now)
            self._graveyard.append(_Grave(obj=t.published, removed_ns=now))
            window_ns = self.settings.moved_window_s * 1e9
            self._graveyard = [g for g in self._graveyard if now - g.removed_ns <= window_ns]
            self._evidence.forget(t.id)
        self._drop(t)
        return events

    # ------------------------------------------------------------------------- internals: publishing

    def _object_of(self, t: _Track) -> MapObject:
        assert t.id is not None
        mean = self._bank.mean[t.slot]
        std = self._bank.std[t.slot]
        colour = t.colour
        state: ObjectState = "present" if t.state == TENTATIVE else t.state  # type: ignore[assignment]
        return MapObject(
            id=t.id,
            label=t.label,
            room=self.rooms.room_of(mean[:2]),
            position=[round(float(v), 4) for v in mean],
            std=[round(float(v), 4) for v in std],
            extent=[round(float(v), 4) for v in t.extent],
            confidence=round(float(probability(t.logodds)), 3),
            state=state,
            first_seen_ns=t.first_seen_ns,
            last_seen_ns=t.last_seen_ns,
            observations=t.hits,
            attributes={"colour": colour} if colour else {},
        )

    def _publish(
        self,
        t: _Track,
        now: int,
        kind: EventKind | None = None,
        from_position: list[float] | None = None,
        from_room: str | None = None,
        changed: bool = False,
    ) -> list[MapEvent]:
        """Emit an object event when ``t``'s public record changed enough (always when ``kind`` is given);
        ``changed``: :meth:`_changed_many` already found that it did."""
        s = self.settings
        pub = t.published
        if kind is None and not changed and pub is not None and t.state == pub.state and not self._changed(t, pub):
            return []
        obj = self._object_of(t)
        if kind is None:
            if pub is None:
                kind = "object_added"
            else:
                moved = math.dist(obj.position, pub.position)
                ratio = [max(a, 1e-4) / max(b, 1e-4) for a, b in zip(obj.std, pub.std, strict=True)]
                if moved >= s.move_event_min_m and t.state != "held":
                    kind, from_position, from_room = "object_moved", list(pub.position), pub.room
                elif (
                    moved >= s.publish_min_move_m
                    or obj.state != pub.state
                    or obj.room != pub.room
                    or obj.attributes != pub.attributes
                    or any(r > s.publish_std_ratio or r < 1.0 / s.publish_std_ratio for r in ratio)
                    or abs(obj.confidence - pub.confidence) >= s.publish_confidence_step
                    or obj.last_seen_ns - pub.last_seen_ns >= s.publish_max_age_s * 1e9
                ):
                    kind = "object_updated"
                else:
                    return []
        if (
            pub is not None
            and kind == "object_updated"
            and (
                obj.state != pub.state
                or obj.room != pub.room
                or max(abs(a - b) for a, b in zip(obj.position + obj.extent, pub.position + pub.extent, strict=True))
                >= 0.01
            )
        ):
            self._geometry_dirty = True
        # an update keeping state and attributes is redone exactly from its payload (replay_updates)
        replayable = (
            kind == "object_updated" and pub is not None and (obj.state, obj.attributes) == (pub.state, pub.attributes)
        )
        t.published = obj
        return self._emit(kind, obj, now, from_position, from_room, replayable)

    def _changed_many(self, tracks: list[_Track]) -> NDArray[np.bool_]:
        """Vectorised :meth:`_changed` over tracks (True also where never published or the state differs)."""
        s = self.settings
        if not tracks:
            return np.zeros(0, dtype=bool)
        fresh = np.fromiter(
            (
                (p := t.published) is None or p.state != t.state or t.colour != p.attributes.get("colour")
                for t in tracks
            ),
            dtype=bool,
            count=len(tracks),
        )  # where never published, the per-slot numbers below are a former track's or zeros: fresh decides
        slots = np.fromiter((t.slot for t in tracks), dtype=np.int64, count=len(tracks))
        published = self._per_slot.published[slots]
        pos, std, conf = published[:, :3], published[:, 3:6], published[:, 6]
        seen = self._per_slot.published_seen[slots]
        moved = np.sqrt(np.sum((self._bank.mean[slots] - pos) ** 2, axis=1)) >= s.publish_min_move_m
        ratio = np.maximum(self._bank.std[slots], 1e-4) / np.maximum(std, 1e-4)
        spread = np.any((ratio > s.publish_std_ratio) | (ratio < 1.0 / s.publish_std_ratio), axis=1)
        lo = self._per_slot.logodds[slots]
        confident = np.abs(probability(lo) - conf) >= s.publish_confidence_step
        last = self._per_slot.last_seen_ns[slots]
        stale = (last - seen) >= s.publish_max_age_s * 1e9
        out: NDArray[np.bool_] = fresh | moved | spread | confident | stale
        return out

    def _changed(self, t: _Track, pub: MapObject) -> bool:
        """Cheap test (no MapObject built) of whether ``t`` differs enough from its published record."""
        s = self.settings
        mean, std = self._bank.mean[t.slot], self._bank.std[t.slot]
        if float(np.linalg.norm(mean - np.asarray(pub.position))) >= s.publish_min_move_m:
            return True
        ratio = np.maximum(std, 1e-4) / np.maximum(np.asarray(pub.std), 1e-4)
        if bool(np.any((ratio > s.publish_std_ratio) | (ratio < 1.0 / s.publish_std_ratio))):
            return True
        if abs(float(probability(t.logodds)) - pub.confidence) >= s.publish_confidence_step:
            return True
        if t.last_seen_ns - pub.last_seen_ns >= s.publish_max_age_s * 1e9:
            return True
        return t.colour != pub.attributes.get("colour")

    def _emit(
        self,
        kind: EventKind,
        payload: MapObject | MapRelation,
        now: int,
        from_position: list[float] | None = None,
        from_room: str | None = None,
        replayable: bool = False,
    ) -> list[MapEvent]:
        self.revision += 1
        if not replayable:
            self.needs_snapshot = True
        if isinstance(payload, MapObject):
            self._relations_dirty = True
            if kind != "object_updated":
                self._geometry_dirty = True
        return [
            MapEvent(
                revision=self.revision,
                kind=kind,
                payload=payload,
                stamp_ns=now,
                from_position=from_position,
                from_room=from_room,
            )
        ]

    def _refresh_relations(self, now: int) -> list[MapEvent]:
        """Recompute the relation set (model ∪ geometry ∪ rooms) from published objects; emit the difference.

        The set is a function of the geometric relations, the model evidence's keys and active set, and the
        published objects' ids and rooms: when none of those changed since the last refresh, neither did it.
        """
        if not self._relations_dirty:
            return []
        self._relations_dirty = False
        s = self.settings
        objs = [t.published for t in self._tracks.values() if t.published is not None and t.id is not None]
        if self._geometry_dirty:
            self._geometry_dirty = False
            placed = [o for o in objs if o.state != "held"]
            geometry = (
                geometric_relations(
                    [o.id for o in placed],
                    np.asarray([o.position for o in placed], dtype=np.float64),
                    np.asarray([o.extent for o in placed], dtype=np.float64),
                    [o.room for o in placed],
                    self._geom,
                )
                if len(placed) >= 2
                else set()
            )
            if geometry != self._geometry:
                self._geometry = geometry
                self._geometry_generation += 1
        inputs = (
            self._geometry_generation,
            frozenset(self._evidence.evidence),
            frozenset(self._evidence.active),
            tuple(sorted((o.id, o.room or "") for o in objs)),
        )
        if inputs == self._relation_inputs:
            return []
        self._relation_inputs = inputs
        ids = {o.id for o in objs}
        want: dict[RelKey, float] = {}
        for key in self._evidence.active:
            if key[0] in ids and key[2] in ids:
                want[key] = round(self._evidence.evidence.get(key, s.relation_add), 3)
        if self._geometry:
            for key in without_pairs(self._geometry, self._evidence.pairs()):
                if key[0] in ids and key[2] in ids:
                    want.setdefault(key, s.geometric_confidence)
        for o in objs:
            if o.room is not None:
                want[(o.id, IN_ROOM, o.room)] = 1.0
        events: list[MapEvent] = []
        self._relations_sorted = None
        for key in sorted(self._relations.keys() - want.keys()):
            events += self._emit("relation_removed", self._relations.pop(key), now)
        for key in sorted(want.keys() - self._relations.keys()):
            rel = MapRelation(subject=key[0], predicate=key[1], object=key[2], confidence=want[key])
            self._relations[key] = rel
            events += self._emit("relation_added", rel, now)
        return events


PART_HEIGHT_RATIO = 0.5  # a same-label box at most this tall relative to the other can be a piece of it
PART_GAP_M = 0.03  # ... when their boxes are at most this far apart vertically
PART_FOOTPRINT = 0.3  # ... and share this fraction of the smaller footprint


def _overlapping_footprints(lo: F64, hi: F64) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Pairs ``(i, j)``, i ≠ j, of boxes (corners ``lo``, ``hi``, (n, 3)) whose x-y footprints overlap, both
    orders, row-major: the pairs ``(wx > 0) & (wy > 0)`` of a dense n × n test, found by a sweep along x
    (sorted by ``lo`` x, box a overlaps the later boxes whose ``lo`` x is below its ``hi`` x), so the cost
    grows with the boxes and their overlaps, not with n²."""
    order = np.argsort(lo[:, 0], kind="stable")
    lo_x, hi_x = lo[order, 0], hi[order, 0]
    end = np.searchsorted(lo_x, hi_x, side="left")  # the later boxes starting before this one ends
    span = np.maximum(end - np.arange(order.size) - 1, 0)
    a = np.repeat(np.arange(order.size), span)
    b = a + 1 + (np.arange(a.size) - np.repeat(np.cumsum(span) - span, span))
    a, b = order[a], order[b]
    wx = np.minimum(hi[a, 0], hi[b, 0]) - np.maximum(lo[a, 0], lo[b, 0])
    wy = np.minimum(hi[a, 1], hi[b, 1]) - np.maximum(lo[a, 1], lo[b, 1])
    keep = (wx > 0) & (wy > 0)
    i = np.concatenate([a[keep], b[keep]])
    j = np.concatenate([b[keep], a[keep]])
    first = np.lexsort((j, i))
    return i[first], j[first]


def _a_part(lo_a: F64, hi_a: F64, lo_b: F64, hi_b: F64) -> NDArray[np.bool_]:
    """Whether one box looks like a piece of the other: much shorter, touching it vertically, over the same
    footprint (two stacked books of similar height are not). Boxes are ``[..., 3]`` corner arrays that
    broadcast against each other."""
    ha, hb = hi_a[..., 2] - lo_a[..., 2], hi_b[..., 2] - lo_b[..., 2]
    flat = np.minimum(ha, hb) <= PART_HEIGHT_RATIO * np.maximum(ha, hb)
    gap = np.maximum(np.maximum(lo_a[..., 2] - hi_b[..., 2], lo_b[..., 2] - hi_a[..., 2]), 0.0)
    wx = np.minimum(hi_a[..., 0], hi_b[..., 0]) - np.maximum(lo_a[..., 0], lo_b[..., 0])
    wy = np.minimum(hi_a[..., 1], hi_b[..., 1]) - np.maximum(lo_a[..., 1], lo_b[..., 1])
    area_a = (hi_a[..., 0] - lo_a[..., 0]) * (hi_a[..., 1] - lo_a[..., 1])
    area_b = (hi_b[..., 0] - lo_b[..., 0]) * (hi_b[..., 1] - lo_b[..., 1])
    footprint = (wx > 0) & (wy > 0) & (wx * wy >= PART_FOOTPRINT * np.minimum(area_a, area_b))
    return np.asarray(flat & (gap <= PART_GAP_M) & footprint)


@functools.lru_cache(maxsize=1024)
def _spread(n: int, k: int) -> NDArray[np.int64]:
    """``k`` indices spread evenly over ``range(n)``, first and last included."""
    return np.linspace(0, n - 1, k).astype(np.int64)


def _logit(p: float) -> float:
    """log(p / (1 − p)), ±inf at 1 and 0."""
    return math.inf if p >= 1.0 else -math.inf if p <= 0.0 else math.log(p / (1.0 - p))


def _best_colour(colours: dict[str, float]) -> str | None:
    """The colour with the most evidence (ties: alphabetical), or None."""
    if not colours:
        return None
    best = max(colours.values())
    return min(c for c, v in colours.items() if v == best)


def _same_colour(a: str | None, b: str | None) -> bool:
    """Re-identification needs attribute agreement: two colours with evidence must be the same; an object
    whose colour was never seen agrees with any."""
    return a is None or b is None or a == b


def replay(events: Sequence[MapEvent]) -> tuple[dict[str, MapObject], dict[RelKey, MapRelation]]:
    """Objects and relations after applying ``events`` in order (what a subscriber to map events holds)."""
    objects: dict[str, MapObject] = {}
    relations: dict[RelKey, MapRelation] = {}
    for ev in sorted(events, key=lambda e: e.revision):
        p = ev.payload
        if isinstance(p, MapObject):
            if ev.kind == "object_removed":
                objects.pop(p.id, None)
            else:
                objects[p.id] = p
        else:
            key = (p.subject, p.predicate, p.object)
            if ev.kind == "relation_removed":
                relations.pop(key, None)
            else:
                relations[key] = p
    return objects, relations

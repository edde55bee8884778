"""Settings of the map store: the service's (database, HTTP, mapping process) and its core's (filter, thresholds)."""

from __future__ import annotations

import enum
from typing import Annotated, Literal

import msgspec
from msgspec import Meta, Struct

from shared.config import CommonSettings
from shared.vocabulary import FURNITURE_CLASSES

PositiveFloat = Annotated[float, Meta(gt=0.0)]
NonNegFloat = Annotated[float, Meta(ge=0.0)]
Fraction = Annotated[float, Meta(ge=0.0, le=1.0)]
PositiveInt = Annotated[int, Meta(gt=0)]


class FilterMode(enum.StrEnum):
    """How a track turns centroid measurements into a position (see docs/TRACKING.md)."""

    PAPER = "paper"  # the paper's filter as written: diffusion, w = 1/(1+d), weighted mean
    ROBUST = "robust"  # static map-frame model, depth-scaled Gaussian likelihood, ESS resampling, gating
    NONE = "none"  # raw latest centroid (benchmark arm)


class CoreSettings(Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """Every tunable of :class:`services.mapstore.core.MapCore`; lengths in metres, times in seconds."""

    # --- filter
    filter_mode: FilterMode = FilterMode.ROBUST
    particles: PositiveInt = 500
    paper_sigma0_m: Annotated[list[float], Meta(min_length=3, max_length=3)] = msgspec.field(
        default_factory=lambda: [0.05, 0.05, 0.05]
    )  # the paper's Σ0 diagonal (initial spread and per-update diffusion), map axes
    meas_sigma_base_m: PositiveFloat = 0.018  # centroid noise of a well-segmented mask at zero depth
    meas_sigma_per_m2: NonNegFloat = 0.002  # growth with depth²: σ(z) = base + k z² (1 m: 2 cm, 4 m: 5 cm)
    init_sigma_scale: PositiveFloat = 1.0  # initial particle spread in units of σ(z) (one measurement's posterior)
    process_sigma_m: NonNegFloat = 0.002  # static-object process noise per update
    resample_ess_fraction: Fraction = 0.5  # resample when ESS < fraction · N
    gate_chi2: PositiveFloat = 11.34  # Mahalanobis² gate (3 dof, 99 %)
    reinit_after: PositiveInt = 3  # agreeing out-of-gate measurements (since the last in-gate one) that re-initialise
    reinit_buffer: PositiveInt = 6  # how many such measurements are remembered
    reinit_agree_sigmas: PositiveFloat = 2.5  # how close those measurements must be to each other, in σ(z)
    # --- association
    iou_min: Fraction = 0.2  # λ_IoU: predicted-vs-detected mask IoU needed to associate
    tiny_mask_cells: PositiveInt = 6  # masks smaller than this (coarse cells) use the 3D gate instead
    tiny_gate_m: PositiveFloat = 0.15  # 3D centroid gate for tiny masks
    associate_max_m: PositiveFloat = 1.0  # no association across a larger 3D centroid distance
    confirmed_bonus: NonNegFloat = 0.2  # association score bonus of confirmed tracks, for detections in their gate
    points_per_track: PositiveInt = 96  # surface points kept per track for mask prediction
    splat_radius_m: PositiveFloat = 0.02  # world radius of one projected surface point
    # --- tracks and dynamics
    min_score: Fraction = 0.3  # entities below this score are ignored
    # detector label -> map label for this deployment ("" drops the label); a label outside the shared
    # vocabulary that it does not name is mapped under its own name
    label_map: dict[str, str] = msgspec.field(default_factory=dict)
    # the best scored entities of a frame that are mapped: mapping time grows with them, so a frame as
    # large as the message limit (512) would stall mapping for seconds; perception sends up to 300
    max_entities_per_frame: PositiveInt = 64
    max_range_m: PositiveFloat = 4.0  # detections and visibility beyond this depth are ignored (perception's filter)
    min_range_m: NonNegFloat = 0.2
    confirm_observations: PositiveInt = 2  # hits that turn a tentative track into an object
    tentative_max_misses: PositiveInt = 2  # visible misses that drop a tentative track
    tentative_timeout_s: PositiveFloat = 10.0
    logodds_hit: PositiveFloat = 0.85
    logodds_miss: PositiveFloat = 0.6
    logodds_max: PositiveFloat = 2.5
    logodds_init: float = 0.4
    missing_below: Fraction = 0.35  # existence probability under which an object is `missing`
    remove_below: Fraction = 0.12  # ... and under which it is removed
    image_margin_px: NonNegFloat = 8.0  # a centroid this close to the border is not expected visible
    occlusion_margin_m: NonNegFloat = 0.05  # surface point behind observed depth by more → occluded
    min_unoccluded_fraction: Fraction = 0.5  # of projected surface points, to count as visible
    min_apparent_fraction: Fraction = 0.05  # largest extent under this share of the image width: not expected seen
    empty_fraction: Fraction = 0.4  # of a visible track's surface points with depth seen beyond them: place empty
    empty_frames_missing: PositiveInt = 3  # frames in a row its place is seen empty that make an object missing
    # Negative evidence from a detector with weak, correlated recall (docs/TRACKING.md, "Misses"): frames
    # from one viewpoint moments apart fail together, so they count as one miss, not one per frame.
    miss_interval_s: NonNegFloat = 1.0  # a confirmed object loses at most one miss per this much sensor time ...
    miss_viewpoint_m: PositiveFloat = 0.3  # ... unless the camera moved this far since its last counted miss
    miss_viewpoint_deg: PositiveFloat = 15.0  # ... or sees it from a direction this different (at the object)
    miss_full_apparent_fraction: Fraction = 0.08  # a miss weighs logodds_miss from this apparent size (largest
    # extent / image width) up, linearly less down to min_apparent_fraction: small objects are missed more
    moved_window_s: PositiveFloat = 120.0  # a same-label track (re)appearing within this is a move
    static_labels: list[str] = msgspec.field(default_factory=lambda: list(FURNITURE_CLASSES))  # never "moved"
    move_recent_s: PositiveFloat = 5.0  # ... and a present old object's last counted miss is at most this old
    duplicate_overlap: Fraction = 0.3  # a new track sharing this share of the smaller box with a same-label object
    misread_iou: Fraction = 0.4  # ... or this 3D IoU with an object of another label, is that object
    move_min_misses: PositiveInt = 1  # visible misses of the old object that, with a newer same-label one, make a move
    move_event_min_m: PositiveFloat = 0.1  # position jump reported as object_moved instead of updated
    # --- publishing
    publish_min_move_m: PositiveFloat = 0.02  # position change that is published (object_updated)
    publish_std_ratio: PositiveFloat = 1.5  # std change by this factor is published
    publish_confidence_step: Fraction = 0.1
    publish_max_age_s: PositiveFloat = 5.0  # last_seen is republished at least this often while seen
    # --- relations
    relation_min_score: Fraction = 0.3  # model predicates below this score are not evidence
    relation_alpha: Fraction = 0.35  # evidence EMA step per frame where both ends are seen
    relation_add: Fraction = 0.5  # hysteresis: added at or above ...
    relation_remove: Fraction = 0.2  # ... removed below
    on_tolerance_m: PositiveFloat = 0.05  # bottom of subject to top of object
    next_to_m: PositiveFloat = 0.3  # gap between footprints
    geometric_confidence: Fraction = 0.6
    colour_decay: Fraction = 0.9  # per observation, for colour evidence
    # --- holding
    gripper_offset_base_m: Annotated[list[float], Meta(min_length=3, max_length=3)] = msgspec.field(
        default_factory=lambda: [0.45, 0.0, 0.85]
    )  # gripper position in the robot base frame
    grasp_radius_m: PositiveFloat = 1.5  # a picked track must be this close to the gripper
    held_absorb_radius_m: PositiveFloat = 0.5  # detections of the held label this near it are the held object
    place_sigma_m: PositiveFloat = 0.05
    held_publish_min_move_m: PositiveFloat = 0.25


class MapstoreSettings(CommonSettings, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The ``[mapstore]`` section (``TIMESIGHT_MAPSTORE__*``): the service's own settings and its core's."""

    world: str = "apartment"  # rooms and doors: a shipped world name or a world file
    database: str = ""  # SQLite file; empty: var/mapstore-<robot>.sqlite
    synchronous: Literal["NORMAL", "FULL"] = "NORMAL"  # FULL also survives power loss
    http_host: str = "127.0.0.1"
    http_port: int = 8077
    admin_token: str = ""  # bearer token of the admin endpoints; empty disables them
    seed: int = 0  # particle filter randomness
    # map in a child process with its own interpreter lock (HTTP clients then cannot slow mapping down);
    # false: in the HTTP process (one process less, for debugging or a platform without process spawn)
    mapping_process: bool = True
    # the mapping process's niceness (-20..19; only with mapping_process): a frame is mapped before HTTP
    # clients and other work of the host get the CPU back. Below 0 needs CAP_SYS_NICE or RLIMIT_NICE
    mapping_nice: Annotated[int, msgspec.Meta(ge=-20, le=19)] = -10
    # the core state is journalled at least every so many revisions and seconds (and with every event the
    # journal cannot redo); in between only events, which a restore re-applies on top of the state
    snapshot_every_revisions: Annotated[int, msgspec.Meta(gt=0)] = 200
    snapshot_interval_s: Annotated[float, msgspec.Meta(gt=0)] = 5.0
    core: CoreSettings = msgspec.field(default_factory=CoreSettings)

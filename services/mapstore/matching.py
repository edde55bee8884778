"""Pipeline step 3: associate the frame's entities with tracks (predicted masks, IoU, 3D gate, Hungarian)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from services.mapstore.association import (
    AssociationParams,
    associate,
    iou_matrix,
    mask_areas,
    predicted_masks,
    rles_to_cells,
)
from services.mapstore.projection import FrameView, Observations
from services.mapstore.settings import CoreSettings
from services.mapstore.tracking import measurement_sigma
from services.mapstore.tracks import Track, TrackTable

Match = tuple[Track, int]  # a track and the index of its entity in the Observations


def association_params(s: CoreSettings) -> AssociationParams:
    return AssociationParams(
        iou_min=s.iou_min,
        tiny_mask_cells=s.tiny_mask_cells,
        tiny_gate_m=s.tiny_gate_m,
        max_distance_m=s.associate_max_m,
    )


def match(
    view: FrameView,
    obs: Observations,
    tracks: list[Track],
    near: NDArray[np.bool_],
    table: TrackTable,
    params: AssociationParams,
) -> list[Match]:
    """The accepted (track, entity) pairs of one frame. Candidates are the tracks of a label seen in the
    frame that are near the view (``near``, aligned with ``tracks``) or within ``associate_max_m`` of an
    entity; each candidate's stored surface points, projected through the frame's pose, give its predicted
    mask (the paper's ΔT·M_{t-1})."""
    s = table.settings
    if not obs.entities or not tracks:
        return []
    centroids = obs.centroids
    labels = {e.label for e in obs.entities}
    all_slots = TrackTable.slots(tracks)
    means = table.bank.mean[all_slots]
    # per axis, (tracks, detections) squared offsets, reused for the gate below (one (T, M, 3) array
    # broadcast over its length-3 axis is several times slower)
    sq_all = [np.square(means[:, i, None] - centroids[None, :, i]) for i in range(3)]
    d_all = np.sqrt(sq_all[0] + sq_all[1] + sq_all[2])
    close = np.asarray((d_all <= s.associate_max_m).any(axis=1))
    rows = [k for k, t in enumerate(tracks) if t.label in labels and (near[k] or close[k])]
    cand = [tracks[k] for k in rows]
    if not cand:
        return []
    det_masks = rles_to_cells([e.mask for e in obs.entities], view.grid)
    slots = TrackTable.slots(cand)
    pred = predicted_masks(view.camera, view.T_cam_map, table.points_of(slots), view.grid, s.splat_radius_m)
    iou = iou_matrix(pred, det_masks)
    dist = d_all[rows]
    ent_code = table.codes(e.label for e in obs.entities)
    same = table.per_slot.code[slots][:, None] == ent_code[None, :]
    # confirmed tracks win ties, but only for detections their filter would accept (a moved object's
    # detection goes to the tentative track at its new place, not to the old track)
    sig2 = measurement_sigma(np.asarray(obs.depth_m), s.meas_sigma_base_m, s.meas_sigma_per_m2) ** 2
    std2 = table.bank.std[slots] ** 2
    gate2 = sum(sq_all[i][rows] / (std2[:, i, None] + sig2[None, :]) for i in range(3))
    is_confirmed = np.asarray([t.id is not None for t in cand])
    bonus = np.where(is_confirmed[:, None] & (gate2 <= s.gate_chi2), s.confirmed_bonus, 0.0)
    pairs = associate(iou, same, dist, mask_areas(pred), det_masks.area, params, bonus)
    return [(cand[ti], di) for ti, di in pairs]

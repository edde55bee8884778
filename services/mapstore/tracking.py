"""Per-object particle filters over map-frame positions, vectorised over all tracks (pure numpy).

Three modes share one bank of slots (see docs/TRACKING.md):

- ``paper``: the filter as the paper writes it. Particles start as N(μ0, Σ0); every update adds fresh
  N(0, Σ0) noise (the prediction; the camera motion cancels for a static object kept in the map frame),
  weights are recomputed as w = 1/(1+d) with d the distance to the measurement, normalised, and the
  estimate is the weighted mean. No resampling, no gating.
- ``robust``: a static map-frame model with small process noise (applied to resampled particles), a
  Gaussian likelihood whose σ grows with depth, systematic resampling when the effective sample size is
  low, a Mahalanobis gate that rejects outliers, and re-initialisation when ``reinit_after`` of the
  out-of-gate measurements since the last in-gate one agree (the object was moved, or the track was
  started by an outlier).
- ``none``: the raw latest centroid, with σ(depth) as its std.

Map frame, metres. ``P`` is (m, 3, N) particles, axis-major (each axis's N values contiguous: offsets
from a point broadcast along the long axis, about 1.6x faster than an (m, N, 3) layout), ``W`` (m, N)
weights. The bank keeps particles and
weights in float32 (``PARTICLE_DTYPE``): a frame's update streams every seen track's particles a few
times; half the bytes made the reweight about a third faster and a whole frame about 4 % (float32
resolves 1 µm at 10 m); means, stds and
measurements are float64, and the robust update sums offsets from the measurement, which are small.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.mapstore.settings import CoreSettings, FilterMode

F64 = NDArray[np.float64]
FA = NDArray[np.floating[Any]]  # float32 (the bank's particles and weights) or float64
PARTICLE_DTYPE = np.float32
I64 = NDArray[np.int64]
B = NDArray[np.bool_]


# ------------------------------------------------------------------------------ pure steps


def measurement_sigma(depth_m: F64, base_m: float, per_m2: float) -> F64:
    """Centroid noise σ (m) of a measurement taken at camera depth ``depth_m`` (m): base + k·z²."""
    z = np.maximum(np.asarray(depth_m, dtype=np.float64), 0.0)
    out: F64 = base_m + per_m2 * z * z
    return out


def _normal(rng: np.random.Generator, m: int, n: int) -> F64:
    """(m, 3, n) standard normal draws, drawn as (m, n, 3): the stream a particle-major layout drew."""
    out: F64 = rng.standard_normal((m, n, 3)).transpose(0, 2, 1)
    return out


def init_particles(rng: np.random.Generator, mean: F64, sigma: F64, n: int) -> F64:
    """Draw (m, 3, n) particles from N(mean (m, 3), diag(sigma (m, 3))²)."""
    out: F64 = mean[:, :, None] + _normal(rng, mean.shape[0], n) * sigma[:, :, None]
    return out


def paper_predict(rng: np.random.Generator, P: FA, sigma0: F64) -> F64:
    """The paper's prediction s_t = ΔT·s_{t-1} + ε, ε ~ N(0, Σ0): with a static object in the map frame ΔT = I."""
    out: F64 = P + _normal(rng, P.shape[0], P.shape[2]) * np.asarray(sigma0)[:, None]
    return out


def _offsets(P: FA, z: F64) -> FA:
    """P − z for particles P (m, 3, N) and one point z (m, 3) per row, in P's dtype."""
    out: FA = P - z.astype(P.dtype, copy=False)[:, :, None]
    return out


def paper_weights(P: F64, z: F64) -> F64:
    """The paper's weights w_i = 1/(1+‖s_i − z‖), normalised per track; z is (m, 3)."""
    d = _offsets(P, z)
    d *= d
    w = 1.0 / (1.0 + np.sqrt(d[:, 0] + d[:, 1] + d[:, 2]))
    out: F64 = w / w.sum(axis=1, keepdims=True)
    return out


def weighted_mean_std(P: F64, W: F64) -> tuple[F64, F64]:
    """Weighted mean (m, 3) and per-axis weighted std (m, 3) of the particles."""
    mean = np.matmul(P, W[:, :, None])[:, :, 0]
    d = _offsets(P, mean)
    d *= d
    var = np.matmul(d, W[:, :, None])[:, :, 0]
    return mean, np.sqrt(np.maximum(var, 0.0))


def gaussian_reweight(W: FA, P: FA, z: F64, sigma: F64) -> tuple[FA, F64, F64]:
    """Multiply weights by the isotropic Gaussian likelihood N(z; s_i, σ² I), σ (m,), renormalised in log space.

    Returns the new weights and, from the same offsets s_i − z, the particles' weighted mean and per-axis
    std (what :func:`weighted_mean_std` gives, without a second pass over the particles). Computes in the
    particles' dtype; the mean is z (float64) plus the weighted offset.
    """
    dtype = P.dtype
    d = _offsets(P, z)
    d2 = d * d
    scale = (-0.5 / sigma**2).astype(dtype)
    loglik = (d2[:, 0] + d2[:, 1] + d2[:, 2]) * scale[:, None]  # a sum over axis 1 is 3x slower
    loglik -= loglik.max(axis=1, keepdims=True)
    lik = np.exp(loglik, out=loglik)  # in place: fewer fresh buffers a frame
    w = W * lik
    total = w.sum(axis=1, keepdims=True)
    bad = ~(total[:, 0] > 1e-300)  # every weighted particle underflowed: fall back to the likelihood alone
    if bad.any():
        w[bad] = lik[bad]
        total[bad] = w[bad].sum(axis=1, keepdims=True)
    w /= total
    # mean − z: small, so the variance below keeps its precision in float32
    off = np.matmul(d, w[:, :, None])[:, :, 0].astype(np.float64)
    var = np.matmul(d2, w[:, :, None])[:, :, 0].astype(np.float64) - off * off
    mean: F64 = z + off
    std: F64 = np.sqrt(np.maximum(var, 0.0))
    return w, mean, std


def effective_sample_size(W: FA) -> FA:
    """1 / Σ w² per track."""
    out: FA = 1.0 / np.sum(W * W, axis=1)
    return out


def systematic_resample(rng: np.random.Generator, P: FA, W: FA) -> FA:
    """Systematic resampling of every row at once; returns the new particles (weights become uniform)."""
    m, n = W.shape
    rows = np.arange(m, dtype=np.float64)[:, None]
    cum = np.cumsum(W, axis=1, dtype=np.float64)
    cum[:, -1] = 1.0
    u = (rng.random((m, 1)) + np.arange(n)) / n
    idx = np.searchsorted((cum + rows).ravel(), (u + rows).ravel(), side="right")
    cols = np.minimum(idx.reshape(m, n) - (rows.astype(np.int64) * n), n - 1)
    out: FA = np.take_along_axis(P, cols[:, None, :], axis=2)
    return out


def gate_distance2(mean: F64, std: F64, z: F64, sigma: F64) -> F64:
    """Per-axis Mahalanobis² of measurements z (m, 3) against the track (mean, std) plus measurement σ (m,)."""
    var = std * std + (sigma * sigma)[:, None]
    out: F64 = np.sum((z - mean) ** 2 / var, axis=1)
    return out


# ------------------------------------------------------------------------------ the bank


@dataclass(frozen=True)
class UpdateOutcome:
    """What one :meth:`ParticleBank.update` did to each updated slot (arrays aligned with ``slots``)."""

    in_gate: B  # the measurement was used
    reinit: B  # the filter was re-initialised at agreeing out-of-gate measurements (a move)


class ParticleBank:
    """All tracks' filters in fixed-capacity arrays; a track is a slot index.

    Nothing here knows labels or ids: :class:`services.mapstore.core.MapCore` maps ids to slots.
    """

    def __init__(self, settings: CoreSettings, rng: np.random.Generator, capacity: int = 64) -> None:
        self.mode = settings.filter_mode
        self.n = 1 if self.mode is FilterMode.NONE else settings.particles
        self._s = settings
        self._rng = rng
        self._sigma0 = np.asarray(settings.paper_sigma0_m, dtype=np.float64)
        self.P = np.zeros((capacity, 3, self.n), dtype=PARTICLE_DTYPE)
        self.W = np.full((capacity, self.n), 1.0 / self.n, dtype=PARTICLE_DTYPE)
        self.mean = np.zeros((capacity, 3))
        self.std = np.zeros((capacity, 3))
        # out-of-gate measurements since the last in-gate one (a ring of ``reinit_buffer``)
        self.cand = np.zeros((capacity, settings.reinit_buffer, 3))
        self.cand_n = np.zeros(capacity, dtype=np.int64)
        self.used = np.zeros(capacity, dtype=bool)

    # -- slots

    @property
    def capacity(self) -> int:
        return int(self.used.shape[0])

    def _grow(self) -> None:
        cap = self.capacity
        self.P = np.concatenate([self.P, np.zeros_like(self.P)])
        self.W = np.concatenate([self.W, np.full((cap, self.n), 1.0 / self.n, dtype=PARTICLE_DTYPE)])
        self.mean = np.concatenate([self.mean, np.zeros((cap, 3))])
        self.std = np.concatenate([self.std, np.zeros((cap, 3))])
        self.cand = np.concatenate([self.cand, np.zeros_like(self.cand)])
        self.cand_n = np.concatenate([self.cand_n, np.zeros(cap, dtype=np.int64)])
        self.used = np.concatenate([self.used, np.zeros(cap, dtype=bool)])

    def add(self, mean: F64, std: F64) -> int:
        """Open a slot at ``mean`` (3,) with per-axis ``std`` (3,) and return it."""
        free = np.flatnonzero(~self.used)
        if free.size == 0:
            self._grow()
            free = np.flatnonzero(~self.used)
        slot = int(free[0])
        self.used[slot] = True
        self.reset(slot, mean, std)
        return slot

    def free(self, slot: int) -> None:
        self.used[slot] = False

    def reset(self, slot: int, mean: F64, std: F64) -> None:
        """Re-draw a slot's particles from N(mean, diag(std)²) (placing, moving, restart recovery)."""
        m = np.asarray(mean, dtype=np.float64).reshape(1, 3)
        s = np.maximum(np.asarray(std, dtype=np.float64).reshape(1, 3), 1e-6)
        if self.mode is FilterMode.NONE:
            self.P[slot] = m.T
        else:
            self.P[slot] = init_particles(self._rng, m, s, self.n)[0]
        self.W[slot] = 1.0 / self.n
        self.mean[slot] = m[0]
        self.std[slot] = s[0]
        self.cand_n[slot] = 0

    def add_measured(self, z: F64, depth_m: float) -> int:
        """Open a slot from a first measurement z (3,) taken at camera depth ``depth_m``."""
        sigma = float(measurement_sigma(np.array([depth_m]), self._s.meas_sigma_base_m, self._s.meas_sigma_per_m2)[0])
        if self.mode is FilterMode.PAPER:
            std = self._sigma0
        elif self.mode is FilterMode.ROBUST:
            std = np.full(3, sigma * self._s.init_sigma_scale)
        else:
            std = np.full(3, sigma)
        return self.add(np.asarray(z, dtype=np.float64), std)

    # -- one frame

    def update(self, slots: I64, z: F64, depth_m: F64) -> UpdateOutcome:
        """Fold measurements z (m, 3), taken at camera depths ``depth_m`` (m,), into ``slots`` (m,) at once."""
        slots = np.asarray(slots, dtype=np.int64)
        m = slots.size
        if m == 0:
            empty = np.zeros(0, dtype=bool)
            return UpdateOutcome(in_gate=empty, reinit=empty)
        z = np.asarray(z, dtype=np.float64).reshape(m, 3)
        sigma = measurement_sigma(depth_m, self._s.meas_sigma_base_m, self._s.meas_sigma_per_m2)
        if self.mode is FilterMode.NONE:
            self.P[slots, :, 0] = z
            self.mean[slots] = z
            self.std[slots] = sigma[:, None]
            ones = np.ones(m, dtype=bool)
            return UpdateOutcome(in_gate=ones, reinit=np.zeros(m, dtype=bool))
        if self.mode is FilterMode.PAPER:
            P = paper_predict(self._rng, self.P[slots], self._sigma0)
            W = paper_weights(P, z)
            self.P[slots], self.W[slots] = P, W
            self.mean[slots], self.std[slots] = weighted_mean_std(P, W)
            ones = np.ones(m, dtype=bool)
            return UpdateOutcome(in_gate=ones, reinit=np.zeros(m, dtype=bool))
        return self._update_robust(slots, z, sigma)

    def _update_robust(self, slots: I64, z: F64, sigma: F64) -> UpdateOutcome:
        s = self._s
        in_gate = gate_distance2(self.mean[slots], self.std[slots], z, sigma) <= s.gate_chi2
        g = slots[in_gate]
        if g.size:
            P = self.P[g]
            W, mean, std = gaussian_reweight(self.W[g], P, z[in_gate], sigma[in_gate])
            low = effective_sample_size(W) < s.resample_ess_fraction * self.n
            if low.any():
                # the static model's process noise is applied where it matters: to the copies made by
                # resampling (regularised resampling), so duplicated particles spread again
                Pr = systematic_resample(self._rng, P[low], W[low])
                if s.process_sigma_m > 0:
                    Pr += _normal(self._rng, Pr.shape[0], self.n) * s.process_sigma_m
                W[low] = 1.0 / self.n
                self.P[g[low]] = Pr  # the particles of the others did not move: only their weights changed
                mean[low], std[low] = weighted_mean_std(Pr.astype(np.float64), W[low].astype(np.float64))
            self.W[g] = W
            self.mean[g], self.std[g] = mean, std
            self.cand_n[g] = 0
        out = ~in_gate
        reinit = np.zeros(slots.size, dtype=bool)
        if out.any():
            o = slots[out]
            zo, so = z[out], sigma[out]
            cap = self.cand.shape[1]
            filled = np.arange(cap)[None, :] < np.minimum(self.cand_n[o], cap)[:, None]
            agree = filled & (
                np.linalg.norm(self.cand[o] - zo[:, None, :], axis=2) <= (s.reinit_agree_sigmas * so)[:, None]
            )
            n_agree = agree.sum(axis=1) + 1
            fire = n_agree >= s.reinit_after
            if fire.any():
                f = o[fire]
                agreeing = np.matmul(agree[fire][:, None, :].astype(np.float64), self.cand[f])[:, 0, :]
                centre = (agreeing + zo[fire]) / n_agree[fire][:, None]
                spread = (s.init_sigma_scale * so[fire] / np.sqrt(n_agree[fire]))[:, None] * np.ones(3)
                self.P[f] = init_particles(self._rng, centre, spread, self.n)
                self.W[f] = 1.0 / self.n
                self.mean[f], self.std[f] = centre, spread
                self.cand_n[f] = 0
                reinit[np.flatnonzero(out)[fire]] = True
            keep = o[~fire]
            if keep.size:
                self.cand[keep, self.cand_n[keep] % cap] = zo[~fire]
                self.cand_n[keep] += 1
        return UpdateOutcome(in_gate=in_gate, reinit=reinit)

    def translate(self, slot: int, delta: F64) -> None:
        """Shift a slot rigidly by ``delta`` (3,) metres (a held object following the gripper)."""
        d = np.asarray(delta, dtype=np.float64).reshape(3)
        self.P[slot] += d[:, None]
        self.mean[slot] += d
        self.cand_n[slot] = 0

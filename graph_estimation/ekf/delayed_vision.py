"""The delayed-vision buffer of the rigid-body EKF: segments kept to fuse a late visual pose.

``delay_mode='replay'``: the filter keeps a buffer of segments (one per measurement event:
the state and covariance at its start, the raw IMU samples, their preintegrated increments
``ΔR, Δw, Δp``, the transition ``Φ`` and process noise ``Q``, the event that closed it and
the closed-loop error transition ``L = F Φ`` over it, ``F = I - K H`` for an update, the
switch Jacobian ``T`` for a support switch). A visual pose captured at ``t_c`` inside the
buffer is fused without re-running the filter: its innovation at ``t_c`` corrects every
later buffered state and the current one through the products of ``L``
(:meth:`~graph_estimation.ekf.rigid_body_ekf.RigidBodyEkf._apply_delayed_vision`,
Alexander 1991 / Larsen et al. 1998, exact for a linear system with the gains the filter
used). The buffer holds, per segment ``k`` (between two events), the state and covariance
at its start and ``L_k = F_k Φ_k``. With the gains the filter used held fixed, the error
after each later event obeys ``e_{k+1} = L_k e_k + (noise after t_c)``, so the pose's
innovation ``ν`` (from the mean at ``t_c``) corrects every later state linearly (Larsen et
al. without their step at ``t_c``)::

    P_c = Φ_a P_j Φ_aᵀ + Q_a       (segment j holds t_c: Φ_a ≈ I + f (Φ_j - I),
                                    Q_a ≈ f Q_j, f = (t_c - t_j) / T_j)
    S = H P_c Hᵀ + R,   S = C Cᵀ (Cholesky),   ν = y(x̂(t_c))
    U_{j+1} = L_j (P_j Φ_aᵀ + Q_a) Hᵀ C⁻ᵀ,    U_{k+1} = L_k U_k
    x̂_k ← x̂_k ⊕ U_k C⁻¹ ν,   P_k ← P_k - U_k U_kᵀ       (every k > j and now)

This is the Kalman update of ``x_k`` on ``ν`` with ``Cov(e_k, ν) = U_k Cᵀ`` (exact for a
linear system with those gains), and it keeps ``e_{k+1} = L_k e_k + n`` true for the
corrected states, so later delayed poses correct them the same way. Against re-running the
filter from ``t_c`` it leaves out the re-tuning of the later gains to the smaller
covariance and the re-linearisation at the corrected states (both second order at these
delays; the test compares the two). The χ² gate uses ``S``. Cost: one 27x27 by 27x7
product per later segment (``U`` and the correction together); the buffered states and
covariances take their corrections when next read (:meth:`_Segment.corrected`).

Before the alignment is set, when the gate lets a pose in after a run of rejections, and
when ``t_c`` falls in the open segment, in a segment that already holds a fused pose, or
in one longer than 25 ms (no kinematics for a while), the filter instead rolls back to the
segment holding ``t_c``, re-propagates sample by sample to ``t_c``, applies the update,
then re-applies every later event and every pose fused by correction
(:meth:`~graph_estimation.ekf.rigid_body_ekf.RigidBodyEkf._replay`). Later segments are
re-propagated with their stored increments (``R⁺ = R ΔR``, ``w⁺ = w + g T + R Δw``,
``r⁺ = r + w T + ½ g T² + R Δp``) and ``P⁺ = Φ P Φᵀ + Q`` (:func:`_replay_segment`):
exact for the mean except for the bias correction inside the buffer (an error of order
``δb T²``, below 0.1 mm for the 0.2 s delays here), and ``Φ`` kept at its first
linearisation point.

``delay_mode='naive'`` keeps no buffer: the pose is applied on arrival as if it described
the current instant.
"""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graph_estimation.ekf.propagation import _covariance_step, _ImuPropagation, _Sample
from graph_estimation.ekf.state import _I3, _ZERO3, RigidBodyState, _retract
from graph_estimation.numerics.small_linalg import cholesky, inverse

_MAX_CORRECTED_SEGMENT_S = 0.025
"""A delayed pose captured in a longer segment re-runs the buffer (Φ_a is interpolated)."""


@dataclass(slots=True)
class _Segment:
    """Filter history between two events (replay buffer; module docstring).

    Slotted: one is made and dropped per event (every keyframe), so its construction and
    attribute access are on the filter's hot path.
    """

    start_state: RigidBodyState
    start_P: np.ndarray
    samples: list[_Sample] = field(default_factory=list)
    d_rot: np.ndarray = field(default_factory=lambda: _I3)
    d_vel: np.ndarray = field(default_factory=lambda: _ZERO3)
    d_pos: np.ndarray = field(default_factory=lambda: _ZERO3)
    duration_s: float = 0.0
    phi: np.ndarray | None = None
    _q: np.ndarray | None = None
    _half_qd: np.ndarray | None = None
    """With ``_q`` None, the segment's one covariance step has ``Q = ½ (Φ Q_d Φᵀ + Q_d)``,
    formed from ``½ Q_d`` when first read (:attr:`q`): most segments leave the buffer unread."""
    event: tuple | None = None
    transfer: np.ndarray | None = None
    """``L = F Φ``: the closed-loop error transition over the segment and its event (None: I)."""
    fused: list[tuple] = field(default_factory=list)
    """Visual poses captured in this segment and fused by correction (a re-run re-applies
    them at their capture times)."""
    pending: list[np.ndarray] = field(default_factory=list)
    """Delayed-pose corrections not applied yet, each ``[U | δx]`` (dim, 7): the state
    ``x ← x ⊕ Σ δx`` (corrections of one state add up to first order) and ``P ← P - Σ U Uᵀ``,
    applied when read (:meth:`corrected`)."""

    @property
    def q(self) -> np.ndarray | None:
        """The process noise accumulated over the segment (None before a covariance step)."""
        if self._q is None and self._half_qd is not None:
            assert self.phi is not None
            # Φ (½ Q_d) Φᵀ + ½ Q_d: halving is exact, so this is ½ (Φ Q_d Φᵀ + Q_d) to the bit.
            self._q = self.phi.dot(self._half_qd).dot(self.phi.T) + self._half_qd
            self._half_qd = None
        return self._q

    @q.setter
    def q(self, value: np.ndarray | None) -> None:
        self._q, self._half_qd = value, None

    def corrected(self, with_alignment: bool) -> tuple[RigidBodyState, np.ndarray]:
        """``start_state`` and ``start_P`` with the pending corrections applied."""
        if self.pending:
            W = np.concatenate(self.pending, axis=1)  # (dim, 7 n): [U_1 | δx_1 | U_2 | ...]
            _retract(self.start_state, W[:, 6::7].sum(axis=1), with_alignment)
            U = W.reshape(W.shape[0], -1, 7)[:, :, :6].reshape(W.shape[0], -1)
            self.start_P = self.start_P - U.dot(U.T)
            self.pending = []
        return self.start_state, self.start_P

    def state_at(self, t_s: float, with_alignment: bool, imu: _ImuPropagation
                 ) -> tuple[RigidBodyState, np.ndarray]:
        """A new state at the segment's last sample at or before ``t_s`` [s], and ``start_P``.

        The pending corrections are applied first (:meth:`corrected`), then the samples
        integrated (:meth:`~graph_estimation.ekf.propagation._ImuPropagation.preintegrate`).
        """
        start, P_j = self.corrected(with_alignment)
        state = start.snapshot()
        before = [smp for smp in self.samples if smp[0] <= t_s]
        if before:
            T, d_rot, d_vel, d_pos, _ = imu.preintegrate(state, before)
            imu.advance(state, before[-1][0], T, d_rot, d_vel, d_pos)
        return state, P_j

    def add_increments(self, T: float, d_rot: np.ndarray, d_vel: np.ndarray,
                       d_pos: np.ndarray) -> None:
        """Append the increments of IMU samples over ``T`` [s] (``_preintegrate``).

        ``d_p ← d_p + d_v T + D Δp``, ``d_v ← d_v + D Δv``, ``D ← D ΔR``.
        """
        if self.duration_s == 0.0:  # the first increments: D = I, d_v = d_p = 0
            self.d_pos, self.d_vel, self.d_rot = d_pos, d_vel, d_rot
        else:
            self.d_pos = self.d_pos + self.d_vel * T + self.d_rot.dot(d_pos)
            self.d_vel = self.d_vel + self.d_rot.dot(d_vel)
            self.d_rot = self.d_rot.dot(d_rot)
        self.duration_s += T

    def add_step(self, phi: np.ndarray, half_qd: np.ndarray) -> None:
        """Append one covariance step ``(Φ_s, ½ Q_d)``: ``Φ ← Φ_s Φ``, ``Q`` stepped as ``P``.

        ``Q ← Φ_s (Q + ½ Q_d) Φ_sᵀ + ½ Q_d``
        (:func:`~graph_estimation.ekf.propagation._covariance_step`).
        """
        if self.phi is None:
            self.phi, self._half_qd = phi, half_qd  # Q formed if read
        else:
            q_before = self.q  # formed with the segment's Φ so far
            assert q_before is not None
            self.phi = phi.dot(self.phi)
            self.q = _covariance_step(phi, q_before, half_qd)  # the segment's Q so far

    def interpolated(self, t_s: float, eye: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``(Φ_a, Q_a)`` from the segment's start to ``t_s`` [s] inside it (module docstring).

        ``Φ_a = I + f (Φ - I)``, ``Q_a = f Q``, ``f`` the fraction of the segment's duration
        (``(I, None)`` before a covariance step).
        """
        if self.phi is None or self.q is None or self.duration_s <= 0.0:
            return eye, None
        f = (t_s - self.start_state.t_s) / self.duration_s
        return eye + f * (self.phi - eye), f * self.q

    def take_history(self, old: _Segment) -> None:
        """Take ``old``'s samples, increments, duration, ``Φ`` and ``Q`` (a replayed segment)."""
        self.samples, self.d_rot, self.d_vel, self.d_pos = (
            old.samples, old.d_rot, old.d_vel, old.d_pos)
        self.duration_s, self.phi, self.q = old.duration_s, old.phi, old.q


def _segment_start_s(segment: _Segment) -> float:
    return segment.start_state.t_s


class _SegmentBuffer:
    """The buffered segments in time order, the last one open (module docstring).

    Events close the open segment and open a new one; segments that start more than the
    buffer's length before the latest event are dropped (two are always kept).
    """

    def __init__(self) -> None:
        self._segments: deque[_Segment] = deque()

    def __len__(self) -> int:
        return len(self._segments)

    def __getitem__(self, index: int) -> _Segment:
        return self._segments[index]

    def __iter__(self) -> Iterator[_Segment]:
        return iter(self._segments)

    @property
    def open(self) -> _Segment:
        """The open segment, the latest."""
        return self._segments[-1]

    def start(self, state: RigidBodyState, P: np.ndarray) -> None:
        """Open a new segment at ``state`` with covariance ``P`` (kept by reference)."""
        self._segments.append(_Segment(state, P))

    def forget_before(self, t_s: float) -> None:
        """Drop the oldest segments while the second one starts before ``t_s`` [s]."""
        segments = self._segments
        while len(segments) > 2 and segments[1].start_state.t_s < t_s:
            segments.popleft()

    def holding(self, t_s: float) -> int:
        """The index of the segment holding ``t_s`` [s], -1 when older than the buffer."""
        # Segments start in time order: the last one starting at or before t_s.
        return bisect.bisect_right(self._segments, t_s, key=_segment_start_s) - 1

    def cut(self, index: int) -> list[_Segment]:
        """Remove and return the segments from ``index`` on."""
        segments = self._segments
        old = list(segments)[index:]
        for _ in range(len(segments) - index):
            segments.pop()
        return old

    def carry(self, index: int, carried: np.ndarray) -> np.ndarray:
        """Queue ``[U | δx]`` on every segment after ``index``; return it at the latest state.

        ``carried`` is at the end of segment ``index``'s first part (``U_{j+1}`` before
        ``L_j``, module docstring): ``U_{k+1} = L_k U_k`` for every closed segment, then the
        open segment's ``Φ`` (what was integrated since it started).
        """
        segments = self._segments
        last = len(segments) - 1
        for k in range(index, last):
            transfer = segments[k].transfer
            if transfer is not None:
                carried = transfer.dot(carried)
            segments[k + 1].pending.append(carried)  # applied when read
        open_phi = segments[last].phi  # the open segment: what was integrated since its start
        if open_phi is not None:
            carried = open_phi.dot(carried)
        return carried


def _transfer(gain: tuple[np.ndarray, np.ndarray, slice] | np.ndarray | None,
              phi: np.ndarray | None, eye: np.ndarray) -> np.ndarray | None:
    """``L = F Φ`` of a segment closed by the event just applied (None for the identity).

    ``gain`` is that event's: ``(K, H_c, cols)`` after a measurement update, ``F = I - K H``
    (``H`` on the columns ``cols``: ``L = Φ - K (H_c Φ[cols])``); the switch Jacobian ``T``
    after a support switch, ``F = T``; None after a gated measurement, ``F = I``. ``phi``
    is the segment's ``Φ`` (None: I), ``eye`` the identity of the error state.
    """
    if gain is None:
        return phi
    if isinstance(gain, tuple):
        K, Hc, cols = gain
        base = eye if phi is None else phi
        return base - K.dot(Hc.dot(base[cols]))
    return gain if phi is None else gain.dot(phi)


def _delayed_innovation(P_j: np.ndarray, phi_a: np.ndarray, q_a: np.ndarray | None,
                        Hc: np.ndarray, noise: np.ndarray, y: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """``S``, ``P_j Φ_aᵀ + Q_a``, ``C⁻¹``, ``C⁻¹ ν`` and ``d² = νᵀ S⁻¹ ν`` of a delayed pose.

    ``H`` touches the columns ``cols = 3 .. 3 + H_c.shape[1]`` only: ``P_j Φ_aᵀ + Q_a`` and
    ``P_c`` are formed on those (module docstring's equations, ``noise`` the pose's ``R``).
    """
    cols = slice(3, 3 + Hc.shape[1])
    phi_a_cols = phi_a[cols]
    cross = P_j.dot(phi_a_cols.T)
    P_c = phi_a_cols.dot(cross)
    if q_a is not None:
        cross = cross + q_a[:, cols]
        P_c = P_c + q_a[cols, cols]
    S = Hc.dot(P_c).dot(Hc.T) + noise
    S = 0.5 * (S + S.T)
    chol_inv = inverse(cholesky(S))
    whitened = chol_inv.dot(y)
    d2 = float(whitened.dot(whitened))
    return S, cross, chol_inv, whitened, d2


def _carried_correction(cross: np.ndarray, Hc: np.ndarray, chol_inv: np.ndarray,
                        whitened: np.ndarray) -> np.ndarray:
    """``[U | U C⁻¹ ν]`` (dim, 7) with ``U = (P_j Φ_aᵀ + Q_a) Hᵀ C⁻ᵀ``, before ``L_j``.

    The two carried together: one product per later segment.
    """
    U = cross.dot(Hc.T.dot(chol_inv.T))
    carried = np.empty((U.shape[0], 7))
    carried[:, :6] = U
    carried[:, 6] = U.dot(whitened)
    return carried


def _replay_segment(x: RigidBodyState, P: np.ndarray, old: _Segment, gravity: np.ndarray
                    ) -> np.ndarray:
    """``x`` moved over the stored segment ``old`` by its increments; returns ``P`` stepped.

    ``R⁺ = R ΔR``, ``w⁺ = w + g T + R Δw``, ``r⁺ = r + w T + ½ g T² + R Δp`` and
    ``P⁺ = Φ P Φᵀ + Q`` (``P`` as it came before any covariance step of ``old``).
    """
    rot, w, T = x.world_R_base, x.world_v_base, old.duration_s
    g = gravity
    new_rot = rot @ old.d_rot
    x.world_p_base = x.world_p_base + w * T + 0.5 * g * T * T + rot @ old.d_pos
    x.world_v_base = w + g * T + rot @ old.d_vel
    x.world_R_base = new_rot
    if old.samples:
        x.t_s = old.samples[-1][0]
    if old.phi is not None and old.q is not None:
        P = old.phi @ P @ old.phi.T + old.q
    return P


def _replay_steps(old: list[_Segment], vision_event: tuple) -> Iterator[tuple[str, Any]]:
    """What a replay re-applies, in order, from the segments ``old`` it rewound.

    The first segment holds ``vision_event``'s capture time. It, and every later one
    holding a pose fused by correction, is re-run sample by sample (``"sample"``) with each
    pose (``"event"``) at its capture time, then its own event; the others by their stored
    increments, Φ and Q (``"segment"``), then their events. Each item is a sample
    (``_Sample``), a :class:`_Segment` or an event tuple, as its kind says.
    """
    for k, segment in enumerate(old):
        poses = sorted(segment.fused + ([vision_event] if k == 0 else []),
                       key=lambda event: event[1])
        if poses:
            for sample in segment.samples:
                while poses and sample[0] > poses[0][1]:
                    yield "event", poses.pop(0)
                yield "sample", sample
            for pose in poses:
                yield "event", pose
        else:
            yield "segment", segment
        if segment.event is not None:
            yield "event", segment.event

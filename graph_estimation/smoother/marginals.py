"""Joint marginal covariances of key groups, read off one Bayes tree by selected inversion.

The batch smoother (:mod:`graph_estimation.smoother.batch`) needs the joint marginal of
``X_k, V_k, B_k`` at every keyframe: :func:`joint_marginals` walks the tree of its last
elimination once, from the root down, instead of asking ``gtsam.Marginals`` per keyframe.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gtsam
import numpy as np

from graph_estimation.numerics.jit import kernel

__all__ = ["joint_marginals"]


def joint_marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                    order: Sequence[int], groups: Sequence[Sequence[int]],
                    bayes_tree: gtsam.GaussianBayesTree | None = None) -> list[np.ndarray]:
    """The joint marginal covariance of each key group, from one elimination.

    The graph is linearised at ``values`` and eliminated in ``order`` into a Bayes tree
    of cliques ``p(x_F | x_S)`` with ``R x_F + S x_S = d`` (unit noise). Walking the
    cliques from the root down (selected inversion), with ``K = -R⁻¹ S``, each clique's
    joint over ``(x_F, x_S)`` is::

        Σ_SS (from the parent's joint),   Σ_FS = K Σ_SS,   Σ_FF = R⁻¹ R⁻ᵀ + K Σ_SS Kᵀ

    (x_F deviates from its mean by ``K δx_S`` plus a noise independent of x_S). The
    separator lies within the parent clique's frontals and separator (the running
    intersection property of a Bayes tree; the parent eliminates the separator's key
    eliminated first), so a clique's joint is kept only until its children have read
    theirs, and the cost is linear in the log's length. Each clique's joint is one
    compiled kernel (:func:`_clique_joint`), one call per clique (one kernel for the whole
    tree would need the cliques' rows stacked in Python, which costs more than the calls
    it spares). Exact: the same numbers as ``gtsam.Marginals.jointMarginalCovariance``
    (to 1e-9 relative), which eliminates again for every query.

    Args:
        graph: the factor graph.
        values: the linearisation point (the optimum).
        order: the elimination order
            (:func:`~graph_estimation.smoother.solve.elimination_order`); a group's first key
            must be eliminated first among its keys, the others in the same clique or in
            its separator (true of ``X_k, V_k, B_k``, which the IMU factor ties); a group
            whose keys lie in cliques apart (a one-keyframe log's ``X_0, V_0, B_0``, with a
            prior each and no factor between them) is read from ``gtsam.Marginals``.
        groups: the key groups, e.g. ``(X_k, V_k, B_k)`` per keyframe.
        bayes_tree: the graph already eliminated in ``order`` (the batch smoother's last
            Gauss-Newton tree), or None to linearise at ``values`` and eliminate here.

    Returns:
        One covariance per group, over the group's keys in the given order (GTSAM's
        tangent spaces).

    Raises:
        RuntimeError: GTSAM's elimination failed (an indeterminate system).
    """
    tree = bayes_tree
    if tree is None:
        tree = graph.linearize(values).eliminateMultifrontal(gtsam.Ordering(list(order)))
    dims = values.dims()
    # The cliques in elimination order, (keys: frontals then separator, frontal count, R,
    # S), and each frontal key's clique. R and S are copied C-ordered and writeable: GTSAM
    # hands them in Fortran order, read-only, and each layout would compile the kernel again.
    cliques: list[tuple[list[int], int, np.ndarray, np.ndarray]] = []
    home: dict[int, int] = {}
    for key in order:
        if key in home:
            continue
        conditional = tree[key].conditional()
        keys = conditional.keys()
        r = conditional.R()
        n, size = 0, 0
        while size < r.shape[0]:
            size += dims[keys[n]]
            n += 1
        for frontal in keys[:n]:
            home[frontal] = len(cliques)
        cliques.append((keys, n, np.array(r, order="C"), np.array(conditional.S(), order="C")))
    # The parent eliminates the separator key eliminated first (GTSAM lists a separator's
    # keys in no such order: with the slip stance model, a foot key may come first).
    rank = {key: n for n, key in enumerate(order)}
    parents = [home[min(keys[n:], key=rank.__getitem__)] if len(keys) > n else -1
               for keys, n, _, _ in cliques]
    children = [0] * len(cliques)
    for parent in parents:
        if parent >= 0:
            children[parent] += 1
    wanted: dict[int, list[int]] = {}  # clique -> the groups read from its joint
    for g, group in enumerate(groups):
        wanted.setdefault(home[group[0]], []).append(g)
    out: list[np.ndarray | None] = [None] * len(groups)
    # The joints (and where each key sits in them) that a clique still to come conditions on.
    joints: dict[int, tuple[np.ndarray, dict[int, int]]] = {}
    known: dict[tuple[tuple[int, int], ...], np.ndarray] = {}
    no_parent, no_rows = np.zeros((0, 0)), np.zeros(0, dtype=np.int64)
    for i in range(len(cliques) - 1, -1, -1):  # parents before their children
        keys, n, r, s = cliques[i]
        at, row = {}, 0  # each key's first row in this clique's joint
        for key in keys:
            at[key] = row
            row += dims[key]
        parent = parents[i]
        if parent < 0:
            joint = _clique_joint(r, s, no_parent, no_rows)
        else:
            parent_joint, parent_at = joints[parent]
            place = _as_rows(_positions(parent_at, keys[n:], dims, known), known)
            joint = _clique_joint(r, s, parent_joint, place)
            children[parent] -= 1
            if not children[parent]:
                del joints[parent]
        if children[i]:
            joints[i] = (joint, at)
        for g in wanted.get(i, ()):
            if all(key in at for key in groups[g]):
                out[g] = _submatrix(joint, _positions(at, groups[g], dims, known)).copy()
    apart = [g for g, cov in enumerate(out) if cov is None]
    if apart:
        # Keys in cliques apart: independent given no factor between them, or tied only
        # through a clique's ancestors. GTSAM's general query (slow, but for few groups: a
        # one-keyframe log's X, V, B with a prior each).
        marginals = gtsam.Marginals(graph, values)
        for g in apart:
            joint_marginal = marginals.jointMarginalCovariance(gtsam.KeyVector(groups[g]))
            out[g] = np.block([[joint_marginal.at(a, b) for b in groups[g]] for a in groups[g]])
    return out  # type: ignore[return-value]


def _positions(offsets: Mapping[int, int], keys: Sequence[int], dims: Mapping[int, int],
               known: dict[tuple[tuple[int, int], ...], np.ndarray]) -> slice | np.ndarray:
    """Where ``keys`` sit in a clique's joint (``offsets``: each key's first row).

    A slice when they are one run of rows, else the rows (one array per layout, shared
    through ``known``: the chain's cliques repeat a few layouts).
    """
    runs: list[tuple[int, int]] = []
    for key in keys:
        start = offsets[key]
        if runs and runs[-1][1] == start:
            runs[-1] = (runs[-1][0], start + dims[key])
        else:
            runs.append((start, start + dims[key]))
    if len(runs) == 1:
        return slice(*runs[0])
    layout = tuple(runs)
    if layout not in known:
        known[layout] = np.concatenate([np.arange(a, b) for a, b in runs])
    return known[layout]


def _as_rows(index: slice | np.ndarray,
             known: dict[tuple[tuple[int, int], ...], np.ndarray]) -> np.ndarray:
    """:func:`_positions`' slice as its rows (shared through ``known`` as well)."""
    if isinstance(index, np.ndarray):
        return index
    layout = ((index.start, index.stop),)
    if layout not in known:
        known[layout] = np.arange(index.start, index.stop)
    return known[layout]


def _submatrix(matrix: np.ndarray, index: slice | np.ndarray) -> np.ndarray:
    """``matrix[index, index]``: a view for a slice, a copy for rows."""
    if isinstance(index, slice):
        return matrix[index, index]
    return matrix[index[:, None], index]


@kernel
def _clique_joint(r: np.ndarray, s: np.ndarray, parent_joint: np.ndarray,
                  place: np.ndarray) -> np.ndarray:
    """One clique's joint over ``(x_F, x_S)`` from its conditional and its parent's joint.

    The conditional ``R x_F + S x_S = d`` (``R`` (f, f) upper-triangular, ``S`` (f, n)),
    the separator's covariance ``Σ_SS = P[place, place]`` read from the parent's joint
    ``P`` (``place``: the separator's rows there, (n,) integers)::

        U = R⁻¹:   U_ii = 1 / R_ii,   U_ij = -(Σ_{k=i+1..j} R_ik U_kj) / R_ii   (j > i)
        K = -U S,   Σ_FS = K Σ_SS,   Σ_FF = U Uᵀ + Σ_FS Kᵀ

    returned as ``[[Σ_FF, Σ_FS], [Σ_FSᵀ, Σ_SS]]`` (f + n, f + n); a root (n = 0) gives
    ``U Uᵀ``. One call per clique instead of a dozen numpy calls of 1-2 us each
    (:func:`joint_marginals`).
    """
    f = r.shape[0]
    n = s.shape[1]
    u = np.zeros((f, f))
    for i in range(f - 1, -1, -1):
        u[i, i] = 1.0 / r[i, i]
        for j in range(i + 1, f):
            acc = 0.0
            for k in range(i + 1, j + 1):
                acc += r[i, k] * u[k, j]
            u[i, j] = -acc / r[i, i]
    joint = np.empty((f + n, f + n))
    for a in range(n):
        row = place[a]
        for b in range(n):
            joint[f + a, f + b] = parent_joint[row, place[b]]
    gain = np.zeros((f, n))
    for i in range(f):
        for k in range(i, f):
            uik = u[i, k]
            for j in range(n):
                gain[i, j] -= uik * s[k, j]
    for i in range(f):
        for b in range(n):
            joint[i, f + b] = 0.0
        for a in range(n):
            gia = gain[i, a]
            for b in range(n):
                joint[i, f + b] += gia * joint[f + a, f + b]
        for b in range(n):
            joint[f + b, i] = joint[i, f + b]
    for i in range(f):
        for j in range(i, f):
            acc = 0.0
            for k in range(j, f):
                acc += u[i, k] * u[j, k]
            for a in range(n):
                acc += joint[i, f + a] * gain[j, a]
            joint[i, j] = acc
            joint[j, i] = acc
    return joint

"""Joint marginals by selected inversion down a Bayes tree (graph_estimation.smoother.marginals)."""

from __future__ import annotations

import gtsam
import numpy as np

from factors.keys import X
from graph_estimation.smoother.marginals import _clique_joint, joint_marginals

SEED = 4


def test_several_groups_per_clique_and_across_separators_equal_gtsams() -> None:
    """A chain of four poses with between factors: groups that share a clique, groups over
    a clique's frontal and separator keys, and one per key."""
    rng = np.random.default_rng(SEED)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    for k in range(4):
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.2, 3)),
                                        rng.normal(0, 1.0, 3)))
        if k:
            sigmas = rng.uniform(0.05, 0.5, 6)
            graph.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(
                gtsam.Rot3.Expmap(rng.normal(0, 0.2, 3)), rng.normal(0, 1.0, 3)),
                gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    order = [X(0), X(1), X(2), X(3)]
    groups = [(X(0),), (X(0), X(1)), (X(1), X(2)), (X(2), X(3)), (X(3),), (X(1),)]
    got = joint_marginals(graph, values, order, groups)
    marginals = gtsam.Marginals(graph, values)
    for group, cov in zip(groups, got, strict=True):
        want = marginals.jointMarginalCovariance(list(group)).fullMatrix()
        np.testing.assert_allclose(cov, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())


def test_joint_marginals_of_independent_variables_as_a_forest_and_a_group_across_it() -> None:
    """Two unconnected poses: two root cliques, each its prior's covariance; jointly, both."""
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k, sigma in enumerate((0.1, 0.3)):
        graph.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(),
                                         gtsam.noiseModel.Isotropic.Sigma(6, sigma)))
        values.insert(X(k), gtsam.Pose3())
    got = joint_marginals(graph, values, [X(0), X(1)], [(X(0),), (X(1),)])
    for cov, sigma in zip(got, (0.1, 0.3), strict=True):
        np.testing.assert_allclose(cov, sigma**2 * np.eye(6), rtol=1e-12)
    # A group across the two trees (GTSAM's query): block-diagonal, in the group's order.
    (joint,) = joint_marginals(graph, values, [X(0), X(1)], [(X(1), X(0))])
    expected = np.zeros((12, 12))
    expected[:6, :6], expected[6:, 6:] = 0.3**2 * np.eye(6), 0.1**2 * np.eye(6)
    np.testing.assert_allclose(joint, expected, rtol=1e-12, atol=1e-15)


def test_clique_joint_equals_the_equations_with_numpy() -> None:
    """``Σ_FF = R⁻¹R⁻ᵀ + K Σ_SS Kᵀ``, ``Σ_FS = K Σ_SS``, ``K = -R⁻¹S``, ``Σ_SS`` gathered."""
    rng = np.random.default_rng(SEED)
    f, n, m = 15, 9, 20
    r = np.triu(rng.normal(size=(f, f))) + np.diag(rng.uniform(0.5, 5.0, f))
    s = rng.normal(size=(f, n))
    a = rng.normal(size=(m, m))
    parent = a @ a.T + np.eye(m)
    place = rng.choice(m, size=n, replace=False).astype(np.int64)
    sep = parent[place[:, None], place]
    r_inv = np.linalg.inv(r)
    gain = -r_inv @ s
    want = np.block([[r_inv @ r_inv.T + gain @ sep @ gain.T, gain @ sep],
                     [(gain @ sep).T, sep]])
    got = _clique_joint(r, s, parent, place)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * np.abs(want).max())
    root = _clique_joint(r, np.zeros((f, 0)), np.zeros((0, 0)), np.zeros(0, dtype=np.int64))
    np.testing.assert_allclose(root, r_inv @ r_inv.T, rtol=1e-10, atol=1e-14)



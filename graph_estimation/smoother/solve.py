"""The batch optimiser: Gauss-Newton in time order, Levenberg-Marquardt as its fallback.

:func:`optimise` minimises the whole-log graph's nonlinear error ``e(x) = ½ Σ ‖r_i(x)‖²``
(whitened residuals, robust kernels' weights at the current values) by Gauss-Newton
(:func:`gauss_newton`) in the elimination order of :func:`elimination_order`, keeping its
last Bayes tree for the marginals
(:func:`~graph_estimation.smoother.marginals.joint_marginals`), or by GTSAM's
Levenberg-Marquardt on request or when a Gauss-Newton step fails.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence

import gtsam

from factors.keys import B, V, X
from graph_estimation.smoother.params import SmootherParams

_log = logging.getLogger(__name__)

__all__ = ["PhaseProgress", "elimination_order", "gauss_newton", "optimise"]

PhaseProgress = Callable[[str, float], None]
"""A progress report: the phase (``"optimising"``...) and the fraction of it done."""


def optimise(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, params: SmootherParams,
             order: Sequence[int] | None = None, progress: PhaseProgress | None = None
             ) -> tuple[gtsam.Values, dict[str, object], gtsam.GaussianBayesTree | None]:
    """Gauss-Newton (:func:`gauss_newton`) or Levenberg-Marquardt on the whole graph.

    Gauss-Newton falls back to Levenberg-Marquardt, from its best values, if a step
    increases the error (GTSAM's own Gauss-Newton stops there and returns the worse
    values), or from the start if the elimination fails (the damping may cope).

    Args:
        graph: the factor graph.
        values: the initial values.
        params: ``offline_optimizer``, ``offline_max_iterations``,
            ``offline_relative_error_tol``.
        order: the elimination order (:func:`elimination_order`), or None for COLAMD
            (then Levenberg-Marquardt: Gauss-Newton here runs in a given order).
        progress: called with ``"optimising"`` and the iterations done over the cap, at
            the start, after each Gauss-Newton iteration, and at the end (reporting only).

    Returns:
        The optimised values, ``{"iterations", "initial_error", "final_error"}``, and
        Gauss-Newton's last Bayes tree
        (:func:`~graph_estimation.smoother.marginals.joint_marginals` reuses it) or None.
    """
    ordering = None if order is None else gtsam.Ordering(list(order))
    cap = params.offline_max_iterations

    def report(iterations: int) -> None:
        if progress is not None:
            progress("optimising", min(iterations / cap, 1.0))

    report(0)
    tree = None
    start, done, initial_error = values, 0, None
    if params.offline_optimizer == "gauss_newton" and ordering is None:
        _log.info("Gauss-Newton runs in a given elimination order; none given: "
                  "Levenberg-Marquardt (COLAMD) instead")
    elif params.offline_optimizer == "gauss_newton":
        assert ordering is not None
        try:
            result, errors, tree = gauss_newton(graph, values, ordering,
                                                params.offline_max_iterations,
                                                params.offline_relative_error_tol,
                                                iterated=report)
        except RuntimeError as exc:  # indeterminate: Levenberg-Marquardt's damping may cope
            _log.info("Gauss-Newton failed (%s): Levenberg-Marquardt instead",
                      str(exc).strip().splitlines()[0])
        else:
            if errors[-1] <= errors[-2]:
                report(cap)
                return result, {"iterations": len(errors) - 1, "initial_error": errors[0],
                                "final_error": errors[-1]}, tree
            _log.info("Gauss-Newton increased the error (%.6g -> %.6g): Levenberg-Marquardt "
                      "from its best values", errors[-2], errors[-1])
            start, done, initial_error = result, len(errors) - 1, errors[0]
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(max(params.offline_max_iterations - done, 1))
    lm.setRelativeErrorTol(params.offline_relative_error_tol)
    if ordering is not None:
        lm.setOrdering(ordering)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, start, lm)
    if initial_error is None:
        initial_error = optimizer.error()  # the optimiser's state holds it (no second pass)
    result = optimizer.optimize()
    report(cap)
    return result, {"iterations": done + int(optimizer.iterations()),
                    "initial_error": float(initial_error),
                    "final_error": float(optimizer.error())}, None


def gauss_newton(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                 ordering: gtsam.Ordering, max_iterations: int, relative_error_tol: float,
                 iterated: Callable[[int], None] | None = None
                 ) -> tuple[gtsam.Values, list[float], gtsam.GaussianBayesTree | None]:
    """Gauss-Newton in a fixed elimination order, keeping the last Bayes tree.

    Iteration i linearises the graph at ``x_i`` (whitened, the robust kernels' weights
    taken at ``x_i``) into ``A_i δ ≈ b_i``, eliminates it into the Bayes tree
    ``R_i δ = d_i`` (multifrontal Cholesky), back-substitutes and retracts::

        δ_i = argmin_δ ‖A_i δ - b_i‖²,     x_{i+1} = x_i ⊞ δ_i

    until ``e_i - e_{i+1} ≤ tol · e_i`` (``e`` the nonlinear error, ½ Σ ‖r‖²), an
    increase ``e_{i+1} > e_i``, or ``max_iterations``. The last tree is the system at
    ``x_{n-1}``, one step before ``x_n`` whose error change was within the tolerance: the
    marginals read from it (:func:`~graph_estimation.smoother.marginals.joint_marginals`) spare a
    fresh linearisation and elimination at ``x_n`` (their 1-σ differ from those at
    ``x_n`` only by the last, small step's effect). Every elimination reuses the first
    linearisation's variable index (which factors hold which variable: the structure does
    not change).

    Args:
        graph: the factor graph.
        values: the initial values ``x_0``.
        ordering: the elimination order.
        max_iterations: iteration cap.
        relative_error_tol: ``tol``.
        iterated: called with the number of iterations done after each (reporting only).

    Returns:
        The last values ``x_n`` (on an increase the values before it, ``x_{n-1}``), the
        errors ``e_0 .. e_n`` (an increase is the last), and the last Bayes tree when the
        tolerance ended the loop (None after an increase or at ``max_iterations``: the
        last step was not small, so the marginals must be read at ``x_n`` afresh).

    Raises:
        RuntimeError: GTSAM's elimination failed (an indeterminate system).
    """
    x = values
    errors = [float(graph.error(x))]
    tree = None
    converged = False
    index = None  # which factors hold which variable: the same at every linearisation point
    for _ in range(max_iterations):
        linear = graph.linearize(x)
        if index is None:
            index = gtsam.VariableIndex(linear)
        tree = linear.eliminateMultifrontal(ordering, variableIndex=index)
        step = x.retract(tree.optimize())
        errors.append(float(graph.error(step)))
        if iterated is not None:
            iterated(len(errors) - 1)
        if errors[-1] > errors[-2]:
            break
        x = step
        if errors[-2] - errors[-1] <= relative_error_tol * errors[-2]:
            converged = True
            break
    assert tree is not None, "max_iterations >= 1 (SmootherParams)"
    return x, errors, tree if converged else None


def elimination_order(keyframes: int, foot_keys: Sequence[Mapping[str, int]],
                      values: gtsam.Values) -> list[int]:
    """The batch elimination order: keys in time order.

    ``X_k, V_k, B_k`` per keyframe, each foot key after the last keyframe it anchors,
    every other key (the vision alignment) last. On this chain the fill stays local:
    eliminating keyframe k leaves a separator of ``X, V, B`` of keyframe k + 1, the feet
    in stance and the alignment (27-39 dimensions), so every clique of the Bayes tree
    holds one keyframe's ``X, V, B``.
    """
    last: dict[int, int] = {}
    for k, feet in enumerate(foot_keys):
        for key in feet.values():
            last[key] = k
    after: dict[int, list[int]] = {}
    for key, k in last.items():
        after.setdefault(k, []).append(key)
    order: list[int] = []
    for k in range(keyframes):
        order += [X(k), V(k), B(k)]
        order += sorted(after.get(k, ()))
    seen = set(order)
    return order + [key for key in values.keys() if key not in seen]

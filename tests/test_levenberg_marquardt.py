"""The tracker's Levenberg-Marquardt against MINPACK's, iterate for iterate, and its normal equations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from pdbv.capture.levenberg_marquardt import levenberg_marquardt


def _exponentials():
    t = np.linspace(0.0, 4.0, 60)
    y = 2.5 * np.exp(-1.3 * t) + 0.5 * np.exp(-0.2 * t) + np.random.default_rng(0).normal(0.0, 0.01, t.size)

    def fun(x):
        return x[0] * np.exp(-x[1] * t) + x[2] * np.exp(-x[3] * t) - y

    def jac(x):
        return np.stack([np.exp(-x[1] * t), -x[0] * t * np.exp(-x[1] * t),
                         np.exp(-x[3] * t), -x[2] * t * np.exp(-x[3] * t)], axis=1)

    return fun, jac, np.array([1.0, 1.0, 1.0, 0.1])


def _rosenbrock():
    def fun(x):
        return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])

    def jac(x):
        return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])

    return fun, jac, np.array([-1.2, 1.0])


def _powell_singular():
    # Its Jacobian is singular at the minimum (Moré, Garbow and Hillstrom's problem 13).
    def fun(x):
        return np.array([x[0] + 10 * x[1], np.sqrt(5) * (x[2] - x[3]), (x[1] - 2 * x[2]) ** 2,
                         np.sqrt(10) * (x[0] - x[3]) ** 2])

    def jac(x):
        return np.array([[1.0, 10.0, 0.0, 0.0], [0.0, 0.0, np.sqrt(5), -np.sqrt(5)],
                         [0.0, 2 * (x[1] - 2 * x[2]), -4 * (x[1] - 2 * x[2]), 0.0],
                         [2 * np.sqrt(10) * (x[0] - x[3]), 0.0, 0.0, -2 * np.sqrt(10) * (x[0] - x[3])]])

    return fun, jac, np.array([3.0, -1.0, 0.0, 1.0])


def _both(problem, x_scale: float, max_nfev: int):
    fun, jac, x0 = problem()
    minpack = least_squares(fun, x0, jac=jac, method="lm", x_scale=x_scale, max_nfev=max_nfev)

    def normal_equations(x):
        J = jac(x)
        return J.T @ J, J.T @ fun(x)

    return minpack, levenberg_marquardt(fun, normal_equations, x0, 1.0 / x_scale, max_nfev)


@pytest.mark.parametrize("problem, x_scale, max_nfev", [
    (_exponentials, 1.0, 200), (_exponentials, 0.05, 40), (_exponentials, 0.05, 7),
    (_rosenbrock, 1.0, 15), (_rosenbrock, 0.05, 7), (_powell_singular, 1.0, 15), (_powell_singular, 0.05, 7)])
def test_each_iterate_is_minpacks(problem, x_scale, max_nfev):
    minpack, ours = _both(problem, x_scale, max_nfev)
    # The same steps: the same number of evaluations and the same point, to rounding.
    assert ours.evaluations == minpack.nfev
    np.testing.assert_allclose(ours.x, minpack.x, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(ours.fun, minpack.fun, rtol=1e-7, atol=1e-9)
    # And it stops for the same reason (scipy renumbers MINPACK's info).
    assert {1: 2, 2: 3, 3: 4, 4: 1, 5: 0}[ours.status] == minpack.status


@pytest.mark.parametrize("problem", [_rosenbrock, _powell_singular])
def test_a_zero_residual_minimum_is_reached_as_minpack_reaches_it(problem):
    # At an exact zero, or where the Jacobian is singular at the minimum, the last steps are
    # rounding's: both stop at the minimum, within a few evaluations of each other.
    minpack, ours = _both(problem, 1.0, 200)
    assert np.linalg.norm(ours.fun) < 1e-12 and np.linalg.norm(minpack.fun) < 1e-12
    np.testing.assert_allclose(ours.x, minpack.x, atol=1e-6)
    assert abs(ours.evaluations - minpack.nfev) <= 8


def test_a_rank_deficient_jacobian_still_descends():
    # Only x0 + x1 matters: J^T J is singular everywhere.
    def fun(x):
        return np.array([x[0] + x[1] - 1.0, 2.0 * (x[0] + x[1]) - 2.0, (x[0] + x[1]) ** 2 - 1.0])

    def normal_equations(x):
        s = x[0] + x[1]
        J = np.array([[1.0, 1.0], [2.0, 2.0], [2 * s, 2 * s]])
        return J.T @ J, J.T @ fun(x)

    result = levenberg_marquardt(fun, normal_equations, np.array([3.0, -4.0]), 1.0, 50)
    assert abs(result.x.sum() - 1.0) < 1e-6
    assert np.linalg.norm(result.fun) < 1e-6


def test_a_non_positive_scale_is_refused():
    fun, jac, x0 = _rosenbrock()
    with pytest.raises(ValueError, match="diag"):
        levenberg_marquardt(fun, lambda x: (jac(x).T @ jac(x), jac(x).T @ fun(x)), x0, 0.0, 10)


def test_the_frame_fits_normal_equations_are_its_residuals_derivatives():
    from scipy.spatial import cKDTree

    from pdbv.capture.tracking import (
        TIPS,
        VolumeTrackingParams,
        _FrameFit,
        proportional_model,
        standing_pose,
    )

    rng = np.random.default_rng(3)
    model = proportional_model(1.7)
    pose = standing_pose(1.7, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    # A volume of points about the standing pose's bones; the fit starts from a pose moved off it.
    bones = model.bones
    u = rng.random((len(bones), 60, 1))
    points = (pose[model.parents[bones]][:, None] + u * (pose[bones] - pose[model.parents[bones]])[:, None]
              + rng.normal(0.0, 0.03, (len(bones), 60, 3))).reshape(-1, 3)
    start = pose + rng.normal(0.0, 0.02, pose.shape)
    tips = (np.array([model.joints.index(t) for t in TIPS[:3]]), pose[[model.joints.index(t) for t in TIPS[:3]]])
    params = VolumeTrackingParams(max_points=len(points))
    problem = _FrameFit(model, points, cKDTree(points), 0.025, params, previous=pose, tips=tips)
    x = start.ravel()
    f = problem.residuals(x)
    step = 1e-7
    columns = []
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = step
        columns.append((problem.residuals(x + dx) - problem.residuals(x - dx)) / (2 * step))
    J = np.stack(columns, axis=1)
    normal, gradient = problem.normal_equations(x)
    np.testing.assert_allclose(gradient, J.T @ f, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(normal, J.T @ J, rtol=1e-4, atol=1e-4)
    # The dense Jacobian (the benchmark's, for MINPACK) is the same rows.
    np.testing.assert_allclose(problem.jacobian(x), J, rtol=1e-4, atol=1e-5)


def test_the_trunk_twist_limits_row_is_its_residuals_derivative():
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    from pdbv.capture.tracking import (
        VolumeTrackingParams,
        _FrameFit,
        proportional_model,
        standing_pose,
        trunk_twist,
    )

    model = proportional_model(1.7)
    pose = standing_pose(1.7, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    j = model.joints.index
    # The hips turned 120 degrees about the vertical under the shoulders: past the limit,
    # where the limit's residual is live (at 180 its derivative vanishes by symmetry).
    turn = Rotation.from_rotvec(np.radians(120.0) * np.array([0.0, 1.0, 0.0]))
    for name in ("left_hip", "right_hip"):
        pose[j(name)] = pose[j("pelvis")] + turn.apply(pose[j(name)] - pose[j("pelvis")])
    assert trunk_twist(model, pose) == pytest.approx(120.0, abs=1e-6)
    points = pose[model.bones]
    params = VolumeTrackingParams(max_points=len(points))
    problem = _FrameFit(model, points, cKDTree(points), 0.025, params)
    x = pose.ravel()
    f = problem.residuals(x)
    twist = f[-1]
    assert twist == pytest.approx(params.twist_weight * (np.cos(np.radians(params.max_trunk_twist))
                                                         - np.cos(np.radians(120.0))))
    step = 1e-7
    column = np.array([(problem.residuals(x + step * e)[-1] - problem.residuals(x - step * e)[-1]) / (2 * step)
                       for e in np.eye(len(x))])
    np.testing.assert_allclose(problem.jacobian(x)[-1], column, rtol=1e-5, atol=1e-6)
    # Within the limit it is nil, and so is its row.
    straight = standing_pose(1.7, np.zeros(3), np.array([0.0, 0.0, 1.0])).ravel()
    assert problem.residuals(straight)[-1] == 0.0 and not problem.jacobian(straight)[-1].any()

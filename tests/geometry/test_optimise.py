"""Checked numerics: an optimiser that stops short is a ConvergenceError naming the fit.

The call sites are forced not to converge by handing scipy ``max_nfev=1`` (or too few
iterations) through a wrapper, so each test shows that site checks its result.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from planner3d.errors import ConvergenceError, PlannerError
from planner3d.geometry.optimise import converged, require_converged


def _rosenbrock(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def test_a_converged_least_squares_result_passes_and_is_returned():
    fit = scipy.optimize.least_squares(_rosenbrock, [-1.2, 1.0])
    assert fit.status > 0 and require_converged(fit, "Rosenbrock") is fit
    assert converged(fit, max_cost=1e-12)


def test_out_of_evaluations_is_an_error_naming_the_fit_and_the_status():
    fit = scipy.optimize.least_squares(_rosenbrock, [-1.2, 1.0], max_nfev=1)
    assert fit.status == 0 and not converged(fit)
    with pytest.raises(
        ConvergenceError, match=r"the test fit did not converge \(status 0: The maximum number of function evaluations"
    ):
        require_converged(fit, "the test fit")


def test_a_cost_above_its_bound_is_an_error():
    fit = scipy.optimize.least_squares(lambda x: np.array([x[0] - 1.0, x[0] + 1.0]), [0.3])  # best cost 1
    assert converged(fit) and not converged(fit, max_cost=0.5)
    with pytest.raises(ConvergenceError, match="final cost 1 above the bound 0.5"):
        require_converged(fit, "an inconsistent fit", max_cost=0.5)


def test_minimize_results_are_checked_too():
    quadratic = lambda x: float(np.sum((x - 3.0) ** 2))  # noqa: E731
    good = scipy.optimize.minimize(quadratic, [0.0, 0.0], method="Nelder-Mead")
    assert require_converged(good, "a quadratic") is good
    short = scipy.optimize.minimize(quadratic, [0.0, 0.0], method="Nelder-Mead", options={"maxiter": 2})
    with pytest.raises(ConvergenceError, match="a quadratic did not converge"):
        require_converged(short, "a quadratic")


def test_a_non_finite_result_is_an_error():
    fit = scipy.optimize.least_squares(_rosenbrock, [-1.2, 1.0])
    fit.x = np.array([np.nan, 1.0])
    with pytest.raises(ConvergenceError, match="non-finite"):
        require_converged(fit, "a fit")


def test_convergence_error_is_a_planner_error():
    assert issubclass(ConvergenceError, PlannerError)  # the command line reports it in one line


@pytest.fixture()
def one_evaluation(monkeypatch):
    """Make every ``scipy.optimize.least_squares`` call in the given modules stop after one evaluation."""
    original = scipy.optimize.least_squares

    def patch(*modules):
        def short(*args, **kwargs):
            kwargs["max_nfev"] = 1
            return original(*args, **kwargs)

        for module in modules:
            if hasattr(module, "least_squares"):
                monkeypatch.setattr(module, "least_squares", short)
            else:  # ``import scipy.optimize`` at the top, or ``from scipy.optimize import ...`` where it is used
                monkeypatch.setattr(scipy.optimize, "least_squares", short)

    return patch


def test_calibration_fits_refuse_to_return_an_unconverged_camera(one_evaluation, carm_views, object_points):
    from planner3d.geometry import calibration
    from planner3d.geometry.camera import project
    from planner3d.geometry.distortion import ThesisRadial

    centre = (639.5, 511.5)
    raw = ThesisRadial(centre, -3.0e-5, -1.1e-7).to_raw(project(carm_views[0], object_points))
    one_evaluation(calibration)
    with pytest.raises(ConvergenceError, match="the thesis loop's distortion fit"):
        calibration.calibrate_thesis_loop(object_points, raw, centre)
    with pytest.raises(ConvergenceError, match="did not converge"):
        calibration.calibrate_view(object_points, raw, centre, model="intensifier")


def test_the_targeting_refinement_refuses_an_unconverged_fit(one_evaluation, carm_views, object_points):
    from planner3d.geometry.calibration import ViewCalibration
    from planner3d.geometry.camera import project
    from planner3d.geometry.distortion import ThesisRadial
    from planner3d.targeting import view_refinement

    views = [ViewCalibration(P, ThesisRadial((639.5, 511.5)), np.zeros((1, 2)), "test") for P in carm_views]
    markers = np.array([[0.0, 0.0, 0.0], [30.0, 0.0, 0.0], [0.0, 25.0, 5.0], [10.0, 10.0, 20.0]])
    points = np.array([[-40.0, 0.0, 0.0], [-50.0, 1.0, 3.0]])
    m1, m2 = (project(P, markers) for P in carm_views)
    p1, p2 = (project(P, points) for P in carm_views)
    start = markers + [2.0, -1.0, 1.5]  # a start away from the optimum
    assert view_refinement.refine_target_views(*views, markers, m1, m2, p1, p2, points, start).marker_rms_px < 1e-3
    one_evaluation(view_refinement)
    with pytest.raises(ConvergenceError, match="the targeting refinement"):
        view_refinement.refine_target_views(*views, markers, m1, m2, p1, p2, points, start)


def test_the_joint_fit_of_touching_spheres_refuses_an_unconverged_fit(one_evaluation):
    from planner3d.detection import spheres

    ys, xs = np.mgrid[:40, :60].astype(np.float64)
    image = spheres.sphere_profiles(np.array([22.0, 20.0, 6.0, 1.0, 33.0, 20.0, 6.0, 1.0]), xs, ys)
    starts = [np.array([21.0, 19.0]), np.array([34.0, 21.0])]
    assert np.allclose(spheres.split_merged(image, starts, [6.0, 6.0], 0.0), [[22.0, 20.0], [33.0, 20.0]], atol=1e-6)
    one_evaluation(spheres)
    with pytest.raises(ConvergenceError, match="the joint fit of touching spheres near"):
        spheres.split_merged(image, starts, [6.0, 6.0], 0.0)


def test_inverse_kinematics_of_an_unreachable_point_refuses_unconverged_closest_fits(one_evaluation):
    from planner3d.arm import inverse_kinematics
    from planner3d.arm.description import load_arm

    arm = load_arm()
    far = np.array([2000.0, 0.0, 0.0])  # out of reach: the closest reachable pose is fitted
    assert inverse_kinematics.inverse_kinematics(arm, far, np.array([0.0, 0.0, -1.0])).reachable is False
    one_evaluation(inverse_kinematics)
    with pytest.raises(ConvergenceError, match="closest reachable gyro-centre"):
        inverse_kinematics.inverse_kinematics(arm, far, np.array([0.0, 0.0, -1.0]))


def test_optimal_triangulation_stopped_short_is_a_convergence_error_not_a_point(monkeypatch, carm_views):
    from planner3d.geometry import triangulation
    from planner3d.geometry.camera import project

    X = np.array([[10.0, -20.0, -60.0], [0.0, 5.0, -100.0]])
    rng = np.random.default_rng(5)
    x1, x2 = (project(P, X) + rng.normal(0.0, 2.0, (2, 2)) for P in carm_views)
    assert np.all(np.isfinite(triangulation.triangulate_optimal(*carm_views, x1, x2)))
    monkeypatch.setattr(triangulation, "GAUSS_NEWTON_ITERATIONS", 1)  # one step from the DLT start
    with pytest.raises(ConvergenceError, match="optimal triangulation did not converge in 1 Gauss-Newton steps"):
        triangulation.triangulate_optimal(*carm_views, x1, x2)


def test_unknown_triangulation_method_and_registration_are_errors():
    from planner3d.geometry.triangulation import triangulator
    from planner3d.workflow.plan import plan_from_picks

    with pytest.raises(PlannerError, match="unknown triangulation method 'midpoint'"):
        triangulator("midpoint")
    with pytest.raises(PlannerError, match=r"unknown registration 'rigd' \(expected one of refined, .*rigid, thesis\)"):
        plan_from_picks({}, {}, None, np.zeros(5), 40.0, np.ones(5), None, registration="rigd")

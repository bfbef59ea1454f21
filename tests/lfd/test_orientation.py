"""Orientation: quaternion maps against scipy and finite differences, demos with orientations, and orientation
plans against dense Gaussian solves in the tangent space."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from robocell.data import RAIL_P01_DIR
from robocell.lfd.demos import checked_demo, checked_demos, load_demo_csv
from robocell.lfd.errors import DemonstrationError, ViaPointError
from robocell.lfd.gmm import conditional_covariances
from robocell.lfd.kernels import kernel
from robocell.lfd.orientation import (
    checked_quaternions,
    continuous,
    exp_map,
    geodesic_distance,
    inverse_right_jacobian,
    inverse_right_jacobians,
    log_map,
    mean_orientation,
    right_jacobians,
)
from robocell.lfd.skill import METHODS, Skill, learn_skill, plan

unit_quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1)


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


@settings(max_examples=40, deadline=None)
@given(unit_quaternions, unit_quaternions)
def test_log_and_exp_maps_round_trip_and_measure_the_geodesic_angle(q, reference):
    q, reference = unit(q), unit(reference)
    tangent = log_map(q, reference)[0]
    assert np.linalg.norm(tangent) <= np.pi + 1e-12
    back = exp_map(tangent, reference)[0]
    assert geodesic_distance(back, q) < 1e-7  # the same rotation, either sign
    assert np.linalg.norm(tangent) == pytest.approx(float(geodesic_distance(q, reference)), abs=1e-7)
    # The angle is scipy's magnitude of the relative rotation.
    relative = Rotation.from_quat(reference).inv() * Rotation.from_quat(q)
    assert float(geodesic_distance(q, reference)) == pytest.approx(relative.magnitude(), abs=1e-7)
    if np.linalg.norm(tangent) < np.pi - 1e-3:
        np.testing.assert_allclose(log_map(exp_map(tangent, reference), reference)[0], tangent, atol=1e-9)


def test_the_maps_equal_scipys_rotations_at_every_angle_and_sign():
    """log_map / exp_map written out on arrays against scipy's Rotation composition: angles from 1e-9 rad (the
    series) to pi (w = 0 exactly, where the sign convention picks the rotation vector), either quaternion sign."""
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([10.0 ** rng.uniform(-9, 0.4, 50), np.pi - 10.0 ** rng.uniform(-8, -1, 9), [np.pi]])
    tangents = axes * angles[:, None]
    half_turn = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])  # w = 0: a half turn, and the identity
    for reference in (unit(rng.normal(size=4)), np.array([0.0, 0.0, 0.0, 1.0])):
        ours = exp_map(tangents, reference)
        theirs = continuous((Rotation.from_quat(reference) * Rotation.from_rotvec(tangents)).as_quat())
        theirs *= 1.0 if theirs[0] @ reference >= 0 else -1.0
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-15)
        quaternions = np.concatenate([ours * rng.choice([-1.0, 1.0], size=(60, 1)), half_turn])
        expected = (Rotation.from_quat(reference).inv() * Rotation.from_quat(quaternions)).as_rotvec()
        np.testing.assert_allclose(log_map(quaternions, reference), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(log_map(half_turn, [0.0, 0.0, 0.0, 1.0])[0], [0.0, np.pi, 0.0], atol=1e-15)


def test_right_jacobians_invert_the_inverse_ones():
    """The closed form (series below 1e-2 rad) against the matrix inverse of the finite-difference-checked
    inverse_right_jacobians, from 0 to nearly pi."""
    rng = np.random.default_rng(8)
    axes = rng.normal(size=(40, 3))
    angles = np.concatenate([[0.0, 1e-9, 1e-4, 0.0099, 0.0101], np.linspace(0.02, np.pi - 1e-3, 35)])
    r = axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None]
    np.testing.assert_allclose(right_jacobians(r), np.linalg.inv(inverse_right_jacobians(r)), rtol=0, atol=1e-13)


def test_inverse_right_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    for r in [np.zeros(3), 1e-8 * np.ones(3), 0.8 * unit(rng.normal(size=3)), 2.5 * unit(rng.normal(size=3))]:
        reference = unit(rng.normal(size=4))
        base = exp_map(r, reference)[0]
        eps = 1e-6
        columns = []
        for k in range(3):
            step = np.zeros(3)
            step[k] = eps
            plus = (Rotation.from_quat(base) * Rotation.from_rotvec(step)).as_quat()
            minus = (Rotation.from_quat(base) * Rotation.from_rotvec(-step)).as_quat()
            columns.append((log_map(plus, reference)[0] - log_map(minus, reference)[0]) / (2 * eps))
        np.testing.assert_allclose(inverse_right_jacobian(r), np.column_stack(columns), atol=1e-6)
    rows = [np.zeros(3), 1e-8 * np.ones(3), 0.8 * unit(rng.normal(size=3)), 2.5 * unit(rng.normal(size=3))]
    batch = inverse_right_jacobians(np.array(rows))
    for r, jacobian in zip(rows, batch):  # the batch is the per-vector closed form, row by row
        angle = np.linalg.norm(r)
        k = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        c = 1 / 12 if angle < 1e-6 else 1 / angle**2 - (1 + np.cos(angle)) / (2 * angle * np.sin(angle))
        np.testing.assert_allclose(jacobian, np.eye(3) + 0.5 * k + c * k @ k, rtol=1e-14, atol=1e-15)


def test_continuity_and_mean_ignore_quaternion_signs():
    rng = np.random.default_rng(0)
    path = Rotation.from_rotvec(np.outer(np.linspace(0, 2.0, 50), unit([1.0, 2.0, 0.5]))).as_quat()
    flipped = path * rng.choice([-1.0, 1.0], size=(50, 1))
    fixed = continuous(flipped)
    assert np.all(np.einsum("ij,ij->i", fixed[1:], fixed[:-1]) > 0)
    assert np.all(geodesic_distance(fixed, path) < 1e-12)
    np.testing.assert_allclose(mean_orientation(flipped), mean_orientation(path), atol=1e-12)
    # The mean of orientations symmetric about one rotation is that rotation.
    centre = unit([0.2, -0.1, 0.3, 0.9])
    spread = exp_map(np.array([[0.3, 0, 0], [-0.3, 0, 0], [0, 0.2, 0], [0, -0.2, 0]]), centre)
    assert geodesic_distance(mean_orientation(spread), centre) < 1e-9


@pytest.mark.parametrize(
    ("value", "field"),
    [
        ([[0.0, 0.0, 0.0, 0.0]], "q[0]"),
        ([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.5, 0.5]], "q[1]"),
        ([[0.0, np.nan, 0.0, 1.0]], "q[0]"),
        ([[0.0, 0.0, 1.0]], "q"),
    ],
)
def test_bad_quaternions_name_the_row(value, field):
    with pytest.raises(ValueError) as caught:
        checked_quaternions("q", value)
    assert caught.value.field == field


def test_rail_orientations_load_unit_and_without_sign_flips():
    path = RAIL_P01_DIR / "writing" / "p01_d01.csv"
    raw = np.loadtxt(path, delimiter=",", skiprows=1)[:, 4:8]
    assert np.any(np.einsum("ij,ij->i", raw[1:], raw[:-1]) < 0)  # the recording flips signs
    demo = load_demo_csv(path)
    np.testing.assert_allclose(np.linalg.norm(demo.orientations, axis=1), 1.0, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", demo.orientations[1:], demo.orientations[:-1]) >= 0)
    assert np.all(geodesic_distance(demo.orientations, raw) < 1e-6)


def test_orientations_on_some_samples_or_demos_only_are_refused(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("t,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n1,1,0,0,,,,\n")
    with pytest.raises(DemonstrationError) as caught:
        load_demo_csv(path)
    assert caught.value.field == "orientations" and "some samples only" in caught.value.message
    path.write_text("t,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n1,1,0,0,0,0,0,2\n")
    with pytest.raises(DemonstrationError) as caught:
        load_demo_csv(path)
    assert caught.value.field == "orientations[1]" and caught.value.value == [0.0, 0.0, 0.0, 2.0]
    with_q = checked_demo([0, 1], [[0.0], [1.0]], "a", orientations=[[0, 0, 0, 1], [0, 0, 0, 1]])
    with pytest.raises(DemonstrationError) as caught:
        checked_demos([with_q, checked_demo([0, 1], [[0.0], [1.0]], "b")])
    assert caught.value.field == "orientations" and caught.value.value == ["b"]


def rotating_demos(n_demos=4, n=40, constant=None):
    """Reaches that turn about z by a demo-dependent angle while tilting, or hold ``constant`` (4,)."""
    demos = []
    for m in range(n_demos):
        t = np.linspace(0.0, 2.0 + 0.1 * m, n)
        s = t / t[-1]
        positions = np.column_stack([0.3 * s, 0.05 * m * np.sin(np.pi * s), 0.1 + 0.02 * s])
        if constant is None:
            turn = np.array([0.2 - 0.08 * m, 0.1 * (m % 2), 0.6 + 0.1 * m])
            rotvec = np.column_stack([np.sin(np.pi * s), s, s]) * turn
            orientations = (Rotation.from_quat([1.0, 0.0, 0.0, 0.0]) * Rotation.from_rotvec(rotvec)).as_quat()
        else:
            orientations = np.tile(constant, (n, 1))
        demos.append(checked_demo(t, positions, f"d{m}", orientations=orientations))
    return demos


@pytest.fixture(scope="module")
def turning_skill() -> Skill:
    return learn_skill(rotating_demos(), n_components=3, n_points=40, optimise_hyperparameters=False)[0]


def test_a_constant_orientation_gives_a_constant_plan():
    constant = unit([0.1, 0.7, -0.2, 0.5])
    skill, _ = learn_skill(rotating_demos(constant=constant), n_components=2, n_points=30)
    query = np.linspace(0.0, skill.duration, 25)
    for method in METHODS:
        result = plan(skill, method, query)
        assert np.all(geodesic_distance(result.orientations, constant) < 1e-6), method


def test_planned_orientations_are_unit_continuous_and_pass_the_via_orientations(turning_skill):
    query = np.linspace(0.0, turning_skill.duration, 100)
    times = np.array([0.3, 0.6, 0.9]) * turning_skill.duration
    prior = plan(turning_skill, "mpgpr", times).orientations
    targets = (Rotation.from_quat(prior) * Rotation.from_rotvec([[0, 0, 0.1], [0.1, 0, 0], [0, -0.05, 0.05]])).as_quat()
    for method in METHODS:
        result = plan(turning_skill, method, query, orientation_times=times, via_orientations=targets)
        np.testing.assert_allclose(np.linalg.norm(result.orientations, axis=1), 1.0, atol=1e-12)
        steps = geodesic_distance(result.orientations[1:], result.orientations[:-1])
        assert np.all(np.einsum("ij,ij->i", result.orientations[1:], result.orientations[:-1]) > 0)
        assert steps.max() < 0.1, method
        assert result.orientation_covariance.shape == (100, 3, 3)
        assert np.all(np.linalg.eigvalsh(result.orientation_covariance)[:, 0] > -1e-12)
        # GMR ignores via-points; ProMP's weight covariance from 4 demos spans few directions (bench pose
        # reports its misses on the RAIL data).
        if method in ("mpgpr", "kmp"):
            at = plan(turning_skill, method, times, orientation_times=times, via_orientations=targets)
            assert np.degrees(geodesic_distance(at.orientations, targets)).max() < 0.5, method
    # Positions are planned as without orientations.
    skill_without = Skill(turning_skill.prior, turning_skill.promp, turning_skill.n_points)
    np.testing.assert_array_equal(plan(turning_skill, "mpgpr", query).mean, plan(skill_without, "mpgpr", query).mean)


def test_one_component_conditioning_is_a_dense_gaussian_solve_in_the_tangent_space():
    skill, _ = learn_skill(rotating_demos(), n_components=1, n_points=30, optimise_hyperparameters=False)
    tangent, reference = skill.orientation.tangent, skill.orientation.reference
    gmm = tangent.prior.gmm
    mu, sigma = gmm.means[0], gmm.covariances[0]
    conditional = conditional_covariances(gmm)[0]
    lengthscale, name = float(tangent.prior.lengthscales[0]), tangent.prior.kernels[0]

    def mean(t):  # the one component's linear regression on time
        return mu[1:] + np.outer(t - mu[0], sigma[1:, 0] / sigma[0, 0])

    def cov(a, b):  # C kappa(|a - b|), time-major blocks
        return np.kron(kernel(name, a[:, None] - b[None, :], lengthscale), conditional)

    query = np.linspace(0.0, skill.duration, 20)
    via_t = np.array([0.5, 1.4])
    via_q = exp_map(np.array([[0.1, 0.2, 0.5], [0.3, -0.1, 0.9]]), reference)
    via_s = np.array([np.diag([1e-3, 2e-3, 5e-4]), 1e-4 * np.eye(3)])
    result = plan(skill, "mpgpr", query, orientation_times=via_t, via_orientations=via_q, orientation_covariances=via_s)
    # Direct solve: targets log_q0(q_v), covariances carried to q0 by the Jacobian of the log map.
    targets = log_map(via_q, reference)
    jac = [inverse_right_jacobian(r) for r in targets]
    noise = np.zeros((6, 6))
    for j in range(2):
        noise[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = jac[j] @ via_s[j] @ jac[j].T
    gain = cov(query, via_t) @ np.linalg.inv(cov(via_t, via_t) + noise)
    post_mean = mean(query).reshape(-1) + gain @ (targets - mean(via_t)).reshape(-1)
    post_cov = cov(query, query) - gain @ cov(via_t, query)
    expected = exp_map(post_mean.reshape(-1, 3), reference)
    assert geodesic_distance(result.orientations, expected).max() < 1e-8
    blocks = np.stack([post_cov[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(query.size)])
    to_local = np.linalg.inv(np.stack([inverse_right_jacobian(r) for r in post_mean.reshape(-1, 3)]))
    np.testing.assert_allclose(
        result.orientation_covariance, to_local @ blocks @ to_local.transpose(0, 2, 1), atol=1e-10, rtol=1e-6
    )


def test_learned_orientations_are_the_tangent_prior_every_time_and_callers_get_their_own_arrays():
    skill, _ = learn_skill(rotating_demos(), n_components=1, n_points=30, optimise_hyperparameters=False)
    tangent, reference = skill.orientation.tangent, skill.orientation.reference
    mu, sigma = tangent.prior.gmm.means[0], tangent.prior.gmm.covariances[0]
    conditional = conditional_covariances(tangent.prior.gmm)[0]
    for n in (20, 21):  # two grids: each its own cached entry
        query = np.linspace(0.0, skill.duration, n)
        prior_mean = mu[1:] + np.outer(query - mu[0], sigma[1:, 0] / sigma[0, 0])
        to_local = np.linalg.inv(np.stack([inverse_right_jacobian(r) for r in prior_mean]))
        expected_cov = to_local @ conditional @ to_local.transpose(0, 2, 1)
        first = plan(skill, "mpgpr", query)
        first.orientations[:] = 0.0  # a caller's change must not reach the next plan
        first.orientation_covariance[:] = 0.0
        for result in (plan(skill, "mpgpr", query), plan(skill, "mpgpr", query)):
            assert geodesic_distance(result.orientations, exp_map(prior_mean, reference)).max() < 1e-8
            np.testing.assert_allclose(result.orientation_covariance, expected_cov, atol=1e-12, rtol=1e-9)


def test_the_orientation_model_round_trips_through_its_dict(turning_skill):
    again = Skill.from_dict(turning_skill.to_dict())
    query = np.linspace(0.0, turning_skill.duration, 10)
    np.testing.assert_allclose(plan(again, "kmp", query).orientations, plan(turning_skill, "kmp", query).orientations)


@pytest.mark.parametrize(
    ("orientations", "covariances", "field"),
    [
        ([[0.0, 0.0, 0.0, 0.0]], None, "via_orientations.orientation[0]"),
        ([[0.0, 0.0, 0.0, 3.0]], None, "via_orientations.orientation[0]"),
        ([[np.nan, 0.0, 0.0, 1.0]], None, "via_orientations.orientation[0]"),
        ([[1.0, 0.0, 0.0, 0.0]], [[[1e-6, 1e-3, 0], [0, 1e-6, 0], [0, 0, 1e-6]]], "via_orientations[0].covariance"),
        ([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]], None, "orientation_times"),  # two, one time
    ],
)
def test_bad_via_orientations_name_the_field(turning_skill, orientations, covariances, field):
    with pytest.raises(ViaPointError) as caught:
        plan(turning_skill, "mpgpr", [0.5], orientation_times=[0.5], via_orientations=orientations,
             orientation_covariances=covariances)  # fmt: skip
    assert caught.value.field == field


def test_via_orientations_without_their_times_say_so(turning_skill):
    with pytest.raises(ViaPointError) as caught:
        plan(turning_skill, "mpgpr", [0.5], via_orientations=[[0, 0, 0, 1.0]])
    assert caught.value.field == "orientation_times" and "1 via-orientations but 0 orientation_times" in str(
        caught.value
    )


def test_via_orientations_need_an_orientation_model(turning_skill):
    positions_only = Skill(turning_skill.prior, turning_skill.promp, turning_skill.n_points)
    with pytest.raises(ViaPointError) as caught:
        plan(positions_only, "mpgpr", [0.5], orientation_times=[0.5], via_orientations=[[0, 0, 0, 1.0]])
    assert caught.value.field == "via_orientations"

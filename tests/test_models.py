"""Motion and observation models: Jacobians against finite differences, inverse model,
closed-form linear algebra against numpy."""

import numpy as np
import pytest

from fastslam.core.angles import wrap_angle
from fastslam.core.config import MotionConfig, SensorConfig
from fastslam.core.kernels import _chol3
from fastslam.core.motion import motion_jacobians, predict
from fastslam.core.observation import landmark_from_observation, observe, visible

RNG = np.random.default_rng(2024)


def numeric_jacobian(f, x, eps=1e-6):
    cols = []
    for k in range(len(x)):
        d = np.zeros_like(x)
        d[k] = eps
        diff = f(x + d) - f(x - d)
        cols.append(diff / (2 * eps))
    return np.stack(cols, axis=-1)


ACKERMANN = {"encoder_offset_m": 0.76, "sensor_ahead_m": 3.78, "sensor_left_m": 0.5}


def motion_of(kind: str, **kw) -> MotionConfig:
    """A motion model of `kind`; the ackermann one with the Victoria Park car's offsets."""
    return MotionConfig(kind=kind, **(ACKERMANN if kind == "ackermann" else {}), **kw)


@pytest.mark.parametrize("kind", ["bicycle", "unicycle", "ackermann"])
def test_motion_jacobians_match_finite_differences(kind):
    motion = motion_of(kind, wheelbase_m=2.5)
    pose = np.array([1.0, -2.0, 0.7])
    control = np.array([2.0, 0.3])
    dt = 0.1
    _, gv, gu = motion_jacobians(pose[None], control, dt, motion)

    def moved(p, c=control):
        out = motion_jacobians(p[None], c, dt, motion)[0][0]
        return out

    np.testing.assert_allclose(gv[0], numeric_jacobian(moved, pose), atol=1e-8)
    np.testing.assert_allclose(
        gu[0], numeric_jacobian(lambda c: moved(pose, c), control), atol=1e-8
    )


@pytest.mark.parametrize("kind", ["bicycle", "unicycle", "ackermann"])
def test_predicted_covariance_is_the_linearised_propagation(kind):
    motion = motion_of(kind)
    poses = RNG.normal(size=(20, 3))
    a = RNG.normal(size=(20, 3, 3))
    cov = a @ a.transpose(0, 2, 1)
    control = np.array([3.0, 0.2])
    _, gv, gu = motion_jacobians(poses, control, 0.025, motion)
    _, new_cov = predict(poses, cov, control, 0.025, motion)
    expected = gv @ cov @ gv.transpose(0, 2, 1) + gu @ motion.control_cov @ gu.transpose(0, 2, 1)
    np.testing.assert_allclose(new_cov, expected, atol=1e-13)


@pytest.mark.parametrize("kind", ["bicycle", "unicycle", "ackermann"])
def test_compiled_prediction_equals_the_numpy_model(kind):
    motion = motion_of(kind, wheelbase_m=2.83)
    poses = RNG.normal(size=(30, 3)) * [20, 20, 3]
    moved, _, _ = motion_jacobians(poses, np.array([4.0, -0.4]), 0.025, motion)
    out, _ = predict(poses, np.zeros((30, 3, 3)), np.array([4.0, -0.4]), 0.025, motion)
    np.testing.assert_allclose(out, moved, atol=1e-12)


def test_ackermann_moves_the_sensor_as_a_rigid_point_of_a_car_on_its_arc():
    """Independent of the model's formulas: a car whose rear axle's centre drives an arc of
    radius L / tan(alpha) at the speed the rear-left encoder implies (the wheel H to the left
    runs on radius R - H) carries its sensor, a ahead and b left of the axle's centre, rigidly.
    Many small Euler steps of the model from the sensor's pose follow that point."""
    big_l, alpha, v_e, seconds = 2.83, 0.35, 5.0, 2.0
    motion = motion_of("ackermann", wheelbase_m=big_l)
    a, b, h = ACKERMANN["sensor_ahead_m"], ACKERMANN["sensor_left_m"], 0.76
    radius = big_l / np.tan(alpha)
    v_axle = v_e * radius / (radius - h)  # the encoder wheel is H left of the axle's centre
    w = v_axle / radius

    def sensor(t):
        phi = 0.3 + w * t
        # The axle's centre on its circle about (-R sin 0.3, R cos 0.3) from the start.
        axle = radius * np.array([np.sin(phi) - np.sin(0.3), np.cos(0.3) - np.cos(phi)])
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        return np.append(axle + rot @ np.array([a, b]), phi)

    pose = sensor(0.0)[None]
    steps = 20_000
    for _ in range(steps):
        pose, _, _ = motion_jacobians(pose, np.array([v_e, alpha]), seconds / steps, motion)
    np.testing.assert_allclose(pose[0], sensor(seconds), atol=2e-3)


def test_observation_jacobians_match_finite_differences():
    pose = np.array([0.5, 1.0, -2.9])
    lm = np.array([-3.0, 4.0])
    _, hv, hf = observe(pose, lm)

    def h_pose(p):
        z = observe(p, lm)[0]
        return z

    def h_lm(m):
        return observe(pose, m)[0]

    np.testing.assert_allclose(hv, numeric_jacobian(h_pose, pose), atol=1e-7)
    np.testing.assert_allclose(hf, numeric_jacobian(h_lm, lm), atol=1e-7)


def test_landmark_from_observation_inverts_the_observation():
    poses = RNG.normal(size=(50, 3)) * [10, 10, 3]
    lms = RNG.normal(size=(50, 2)) * 20
    z = observe(poses, lms)[0]
    mean, cov = landmark_from_observation(poses, z, np.diag([0.01, 0.0003]))
    np.testing.assert_allclose(mean, lms, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_visibility_respects_range_and_field_of_view():
    sensor = SensorConfig(max_range_m=10.0, fov_rad=np.pi / 2)
    pose = np.array([0.0, 0.0, np.pi / 2])  # facing +y
    lms = np.array([[0.0, 5.0], [0.0, 11.0], [5.0, 0.1], [3.0, 3.5], [-3.0, 2.0], [0.0, -5.0]])
    np.testing.assert_array_equal(
        visible(pose, lms, sensor), [True, False, False, True, False, False]
    )


def chol3_psd(a):
    """The compiled kernels' clamped Cholesky factor, one matrix at a time."""
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        _chol3(np.ascontiguousarray(a[i]), out[i])
    return out


def test_chol3_equals_numpy_for_positive_definite_and_handles_rank_deficiency():
    a = RNG.normal(size=(100, 3, 3))
    spd = a @ a.transpose(0, 2, 1) + 1e-3 * np.eye(3)
    np.testing.assert_allclose(chol3_psd(spd), np.linalg.cholesky(spd), rtol=1e-10, atol=1e-12)
    g = RNG.normal(size=(100, 3, 2))
    rank2 = g @ g.transpose(0, 2, 1)  # singular, as after one motion step
    low = chol3_psd(rank2)
    assert np.all(np.isfinite(low))
    np.testing.assert_allclose(low @ low.transpose(0, 2, 1), rank2, atol=1e-9)
    np.testing.assert_array_equal(chol3_psd(np.zeros((2, 3, 3))), np.zeros((2, 3, 3)))


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 10001)
    w = wrap_angle(a)
    assert np.all((w >= -np.pi) & (w <= np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


@pytest.mark.parametrize("window", [None, 0.1])
def test_step_control_vars_are_each_steps_variance(window):
    motion = MotionConfig(kind="unicycle", wheelbase_m=0.0, noise_window_s=window)
    dt_s = np.array([0.0, 0.01, 0.025, 0.3, 1e-9])
    each = np.array([motion.step_control_var(float(dt)) for dt in dt_s])
    np.testing.assert_array_equal(motion.step_control_vars(dt_s), each)
    assert window is None or len(np.unique(each[:, 0])) == 5  # the window scales them

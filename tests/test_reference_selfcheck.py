"""Sanity checks of the per-particle reference alone (tests/reference_fastslam2.py).

These do not involve the vectorised core: they check the reference against hand computations
and textbook identities, so that a wrong reference cannot silently bless a wrong core.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import tests.reference_fastslam2 as ref
from fastslam.config import FilterConfig, MotionConfig, RobotModel, SensorConfig
from fastslam.frames import Frame
from fastslam.rng import Stream, normals, uniforms


def _particle(pose, cov, landmarks=None, log_w=0.0):
    return ref.RefParticle(
        pose=np.asarray(pose, dtype=float),
        pose_cov=np.asarray(cov, dtype=float),
        log_w=log_w,
        landmarks={} if landmarks is None else landmarks,
    )


def _still_frame(seq, z, ids=None):
    """A frame with dt = 0: the prediction leaves pose and covariance unchanged."""
    return Frame.make(seq, 0.0, 0.0, [0.0, 0.0], z, ids)


def _random_spd(rng, n, scale=1.0):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + 0.1 * np.eye(n))


def _rot(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


# --- helpers ---------------------------------------------------------------------------------


def test_wrap_range():
    for a in [-10.0, -math.pi, -1.0, 0.0, 1.0, math.pi, 3 * math.pi, 7.5]:
        w = ref.wrap(a)
        assert -math.pi <= w < math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-12)
    assert ref.wrap(math.pi) == -math.pi


def test_gauss_logpdf_matches_closed_form():
    v = np.array([0.3, -0.2])
    cov = np.array([[0.5, 0.1], [0.1, 0.2]])
    det = 0.5 * 0.2 - 0.1 * 0.1
    inv = np.array([[0.2, -0.1], [-0.1, 0.5]]) / det
    expected = -0.5 * v @ inv @ v - math.log(2 * math.pi) - 0.5 * math.log(det)
    assert ref.gauss_logpdf(v, cov) == pytest.approx(expected, abs=1e-12)


def test_observation_jacobians_by_finite_differences():
    pose = np.array([1.0, -2.0, 0.4])
    mu = np.array([6.0, 3.0])
    h, Hv, Hf, d = ref.observe(pose, mu)
    assert d == pytest.approx(math.hypot(5.0, 5.0))
    assert h[1] == pytest.approx(ref.wrap(math.atan2(5.0, 5.0) - 0.4))
    eps = 1e-6
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = eps
        num = (ref.observe(pose + dp, mu)[0] - ref.observe(pose - dp, mu)[0]) / (2 * eps)
        np.testing.assert_allclose(num, Hv[:, i], atol=1e-8)
    for i in range(2):
        dm = np.zeros(2)
        dm[i] = eps
        num = (ref.observe(pose, mu + dm)[0] - ref.observe(pose, mu - dm)[0]) / (2 * eps)
        np.testing.assert_allclose(num, Hf[:, i], atol=1e-8)


@pytest.mark.parametrize("kind", ["bicycle", "unicycle"])
def test_prediction_jacobians_by_finite_differences(kind):
    robot = RobotModel(motion=MotionConfig(kind=kind, wheelbase_m=2.5, control_std=(0.2, 0.1)))
    pose = np.array([1.0, 2.0, 0.7])
    u = np.array([3.0, 0.2])
    dt = 0.1
    eps = 1e-6
    x0, _ = ref.predict(pose, np.zeros((3, 3)), u, dt, robot)
    Gv = np.zeros((3, 3))
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = eps
        a = ref.predict(pose + dp, np.zeros((3, 3)), u, dt, robot)[0]
        b = ref.predict(pose - dp, np.zeros((3, 3)), u, dt, robot)[0]
        Gv[:, i] = (a - b) / (2 * eps)
    Gu = np.zeros((3, 2))
    for i in range(2):
        du = np.zeros(2)
        du[i] = eps
        a = ref.predict(pose, np.zeros((3, 3)), u + du, dt, robot)[0]
        b = ref.predict(pose, np.zeros((3, 3)), u - du, dt, robot)[0]
        Gu[:, i] = (a - b) / (2 * eps)
    Pv = _random_spd(np.random.default_rng(0), 3, 0.01)
    _, P1 = ref.predict(pose, Pv, u, dt, robot)
    Q = np.diag([0.2**2, 0.1**2])
    np.testing.assert_allclose(P1, Gv @ Pv @ Gv.T + Gu @ Q @ Gu.T, atol=1e-10)
    assert -math.pi <= x0[2] < math.pi


# --- (a) the proposal mean moves towards the observation ------------------------------------


def test_proposal_mean_moves_toward_observation_by_hand():
    # Pose (0, 0, 0), landmark (10, 0) known almost exactly, observed at range 9, bearing 0:
    # the pose consistent with the observation is (1, 0, 0). With Pv = diag(a, a, c):
    # v = (-1, 0), Hv = [[-1, 0, 0], [0, -0.1, -1]], S is diagonal with S11 = a + sr^2 + tiny,
    # so K v = (a / S11, 0, 0).
    robot = RobotModel()
    sr = robot.sensor.range_std_m
    a, c, tiny = 1.0, 0.01, 1e-10
    lm = {3: (np.array([10.0, 0.0]), tiny * np.eye(2))}
    part = _particle([0.0, 0.0, 0.0], np.diag([a, a, c]), lm)
    cfg = FilterConfig(particles=1)
    frame = _still_frame(4, [[9.0, 0.0]], [3])
    det = ref.step_particle(part, 0, frame, robot, cfg)
    assert det.status == [ref.ASSOCIATED]
    s11 = a + sr**2 + tiny
    np.testing.assert_allclose(det.proposal_mean, [a / s11, 0.0, 0.0], atol=1e-12)
    assert det.proposal_cov[0, 0] == pytest.approx(a - a * a / s11, abs=1e-12)
    # the sample is xm + L n with the PROPOSAL stream draw of particle 0
    n = normals(cfg.seed, Stream.PROPOSAL, 4, np.array([0]), 3)[0]
    expected = det.proposal_mean + np.linalg.cholesky(det.proposal_cov) @ n
    expected[2] = ref.wrap(expected[2])
    np.testing.assert_allclose(det.sampled_pose, expected, atol=1e-14)
    result = ref.reference_step([part], frame, robot, cfg)
    np.testing.assert_allclose(result.sampled_poses[0], expected, atol=1e-14)
    # the pose is untouched in the input
    np.testing.assert_array_equal(part.pose, [0.0, 0.0, 0.0])


def test_proposal_mean_moves_toward_consistent_pose_general_geometry():
    robot = RobotModel()
    true_pose = np.array([0.5, -0.3, 0.3])
    prior_pose = np.array([0.0, 0.0, 0.3])
    lm = {
        0: (np.array([10.0, 8.0]), 1e-8 * np.eye(2)),
        1: (np.array([-4.0, 9.0]), 1e-8 * np.eye(2)),
    }
    z = [ref.observe(true_pose, lm[k][0])[0] for k in (0, 1)]
    part = _particle(prior_pose, np.diag([1.0, 1.0, 1e-4]), lm)
    det = ref.step_particle(part, 0, _still_frame(1, z, [0, 1]), robot, FilterConfig(particles=1))
    before = np.linalg.norm(prior_pose[:2] - true_pose[:2])
    after = np.linalg.norm(det.proposal_mean[:2] - true_pose[:2])
    assert after < 0.2 * before
    assert np.dot(det.proposal_mean[:2] - prior_pose[:2], true_pose[:2] - prior_pose[:2]) > 0


# --- (b) Kalman form == information form ----------------------------------------------------


@pytest.mark.parametrize("trial", range(5))
def test_proposal_kalman_form_equals_information_form(trial):
    rng = np.random.default_rng(100 + trial)
    R = np.diag([0.1**2, 0.02**2])
    pose = np.array([rng.normal(), rng.normal(), rng.uniform(-math.pi, math.pi)])
    Pv = _random_spd(rng, 3, 0.05)
    obs = []
    for _ in range(3):
        mu = pose[:2] + rng.uniform(3.0, 10.0) * _rot(rng.uniform(0, 2 * math.pi)) @ [1.0, 0.0]
        sigma = _random_spd(rng, 2, 0.01)
        z = ref.observe(pose, mu)[0] + rng.normal(size=2) * [0.1, 0.02]
        obs.append((z, mu, sigma))

    # single observation
    xm, Pm = ref.proposal(pose, Pv, obs[:1], R)
    z, mu, sigma = obs[0]
    h, Hv, Hf, _ = ref.observe(pose, mu)
    Sf_inv = np.linalg.inv(Hf @ sigma @ Hf.T + R)
    P_info = np.linalg.inv(Hv.T @ Sf_inv @ Hv + np.linalg.inv(Pv))
    np.testing.assert_allclose(Pm, P_info, atol=1e-10)
    np.testing.assert_allclose(xm, pose + P_info @ Hv.T @ Sf_inv @ ref.innovation(z, h), atol=1e-10)

    # several observations, Bailey's sample_proposal loop (Jacobians at the running mean)
    xm, Pm = ref.proposal(pose, Pv, obs, R)
    xb, Pb = pose.copy(), Pv.copy()
    for z, mu, sigma in obs:
        h, Hv, Hf, _ = ref.observe(xb, mu)
        Sf_inv = np.linalg.inv(Hf @ sigma @ Hf.T + R)
        Pb = np.linalg.inv(Hv.T @ Sf_inv @ Hv + np.linalg.inv(Pb))
        xb = xb + Pb @ Hv.T @ Sf_inv @ ref.innovation(z, h)
    np.testing.assert_allclose(Pm, Pb, atol=1e-10)
    np.testing.assert_allclose(xm, xb, atol=1e-10)


# --- (c) importance weight ~ marginal likelihood at the predicted pose ----------------------


def test_importance_weight_is_marginal_likelihood_to_first_order():
    robot = RobotModel()
    R = ref.obs_cov(robot)
    pose = np.array([1.0, 2.0, 0.3])
    Pv = np.array([[1e-4, 2e-5, 1e-6], [2e-5, 2e-4, -1e-6], [1e-6, -1e-6, 1e-6]])
    mu, sigma = np.array([9.0, 7.0]), np.array([[1e-4, 3e-5], [3e-5, 2e-4]])
    part = _particle(pose, Pv, {7: (mu, sigma)})
    h, Hv, Hf, _ = ref.observe(pose, mu)
    z = h + np.array([0.15, 0.02])
    v = ref.innovation(z, h)
    S = Hv @ Pv @ Hv.T + Hf @ sigma @ Hf.T + R
    expected = (
        -0.5 * v @ np.linalg.inv(S) @ v - math.log(2 * math.pi) - 0.5 * math.log(np.linalg.det(S))
    )
    cfg = FilterConfig(particles=1)
    increments = []
    for seq in range(8):
        det = ref.step_particle(part, 0, _still_frame(seq, [z], [7]), robot, cfg)
        assert det.log_p0_total == 0.0  # known association: no p0 term
        assert det.log_increment == pytest.approx(
            det.log_like + det.log_prior - det.log_proposal, abs=1e-12
        )
        assert det.particle.log_w == pytest.approx(det.log_increment, abs=1e-12)
        increments.append(det.log_increment)
    np.testing.assert_allclose(increments, expected, atol=2e-3)
    # and the weight barely depends on where the sample fell
    assert max(increments) - min(increments) < 2e-3


def test_weight_terms_cancel_without_associated_observation():
    robot = RobotModel()
    part = _particle([0.0, 0.0, 0.0], 0.01 * np.eye(3))
    det = ref.step_particle(part, 0, _still_frame(2, [[5.0, 0.1]], [4]), robot, FilterConfig())
    assert det.status == [ref.NEW]
    assert det.log_increment == 0.0
    np.testing.assert_allclose(det.proposal_mean, part.pose)
    np.testing.assert_allclose(det.proposal_cov, part.pose_cov)


# --- (d) resampling -------------------------------------------------------------------------


@pytest.mark.parametrize("P", [1, 2, 7, 50, 100])
def test_systematic_resampling_floor_ceil_copies(P):
    rng = np.random.default_rng(P)
    for seq in range(6):
        for w in (rng.dirichlet(np.full(P, 0.3)), rng.dirichlet(np.ones(P)), np.full(P, 1.0 / P)):
            cfg = FilterConfig(particles=P, seed=seq * 7 + 1, resampler="systematic")
            a = ref.resample_ancestors(w, cfg, seq)
            assert a.shape == (P,)
            assert np.all(np.diff(a) >= 0)
            counts = np.bincount(a, minlength=P)
            assert np.all(counts >= np.floor(P * w - 1e-9))
            assert np.all(counts <= np.ceil(P * w + 1e-9))
    one_hot = np.zeros(P)
    one_hot[P // 2] = 1.0
    a = ref.resample_ancestors(one_hot, FilterConfig(particles=P), 3)
    assert np.all(a == P // 2)


def test_stratified_resampling_is_sorted_and_close_to_expected_counts():
    P = 40
    w = np.random.default_rng(9).dirichlet(np.ones(P))
    a = ref.resample_ancestors(w, FilterConfig(particles=P, resampler="stratified"), 5)
    assert np.all(np.diff(a) >= 0)
    assert np.all(np.abs(np.bincount(a, minlength=P) - P * w) < 2.0)


def test_step_resamples_copies_and_resets_weights():
    robot = RobotModel()
    P = 4
    cfg = FilterConfig(particles=P, resample_threshold=1.0)
    lm = {1: (np.array([8.0, 2.0]), 0.01 * np.eye(2))}
    parts = [
        _particle([0.0, 0.1 * p, 0.0], 0.05 * np.eye(3), dict(lm), -math.log(P)) for p in range(P)
    ]
    frame = _still_frame(3, [[8.1, 0.2], [5.0, -0.4]], [1, 2])
    result = ref.reference_step(parts, frame, robot, cfg)
    assert result.weights.sum() == pytest.approx(1.0, abs=1e-12)
    assert result.ancestors is not None
    for i, a in enumerate(result.ancestors):
        np.testing.assert_array_equal(result.particles[i].pose, result.sampled_poses[a])
        assert result.particles[i].log_w == pytest.approx(-math.log(P))
        assert set(result.particles[i].landmarks) == {1, 2}
    assert result.best == int(np.argmax(result.weights))
    # inputs not mutated
    for p, part in enumerate(parts):
        np.testing.assert_array_equal(part.pose, [0.0, 0.1 * p, 0.0])
        assert set(part.landmarks) == {1}
    # without resampling, log weights are the normalised ones
    result = ref.reference_step(
        parts, frame, robot, FilterConfig(particles=P, resample_threshold=0)
    )
    assert result.ancestors is None
    np.testing.assert_allclose(
        [p.log_w for p in result.particles], np.log(result.weights), atol=1e-12
    )


# --- (e) new landmark initialisation --------------------------------------------------------


def test_new_landmark_at_observed_position():
    sensor = SensorConfig(range_std_m=0.2, bearing_std_rad=0.01)
    robot = RobotModel(sensor=sensor)
    pose = np.array([2.0, -1.0, 0.7])
    target = np.array([8.0, 3.0])
    r = math.hypot(*(target - pose[:2]))
    b = ref.wrap(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2])
    part = _particle(pose, 1e-14 * np.eye(3))
    result = ref.reference_step([part], _still_frame(1, [[r, b]], [5]), robot, FilterConfig(1))
    mu, sigma = result.particles[0].landmarks[5]
    np.testing.assert_allclose(mu, target, atol=1e-5)
    xs = result.sampled_poses[0]
    np.testing.assert_allclose(
        mu, xs[:2] + r * np.array([math.cos(xs[2] + b), math.sin(xs[2] + b)]), atol=1e-12
    )
    # covariance: range variance along the ray, (r * bearing std)^2 across it
    rot = _rot(xs[2] + b)
    expected = rot @ np.diag([0.2**2, (r * 0.01) ** 2]) @ rot.T
    np.testing.assert_allclose(sigma, expected, atol=1e-12)
    np.testing.assert_allclose(result.map_estimate[5][0], mu, atol=1e-12)
    np.testing.assert_allclose(result.particles[0].pose_cov, np.zeros((3, 3)))


def test_unknown_association_creates_associates_and_ignores():
    robot = RobotModel()
    cfg = FilterConfig(particles=1, association="unknown")
    pose = np.array([0.0, 0.0, 0.0])
    lm = {0: (np.array([10.0, 0.0]), 1e-4 * np.eye(2))}
    part = _particle(pose, 1e-6 * np.eye(3), lm)
    h = ref.observe(pose, lm[0][0])[0]
    sr = robot.sensor.range_std_m
    z = [
        h + np.array([0.5 * sr, 0.0]),  # nis 0.25: associated with landmark 0
        h + np.array([0.6 * sr, 0.0]),  # would also pick landmark 0, already taken: ignored
        h + np.array([3.0 * sr, 0.0]),  # nis ~9: ambiguous
        [20.0, 1.0],  # far from everything: new, key 1
        [15.0, -1.0],  # new, key 2
    ]
    det = ref.step_particle(part, 0, _still_frame(1, z, [0, 0, 0, 0, 0]), robot, cfg)
    assert det.status == [ref.ASSOCIATED, ref.IGNORED, ref.AMBIGUOUS, ref.NEW, ref.NEW]
    assert det.keys == [0, None, None, 1, 2]
    assert sorted(det.particle.landmarks) == [0, 1, 2]
    lp0 = (
        -cfg.gate_new / 2
        - math.log(2 * math.pi)
        - 0.5 * math.log(np.linalg.det(ref.obs_cov(robot)))
    )
    assert det.log_p0_total == pytest.approx(4 * lp0, abs=1e-12)


# --- frames without observations and the estimates ------------------------------------------


def test_frame_without_observations_only_predicts():
    robot = RobotModel()
    cfg = FilterConfig(particles=3)
    parts = ref.initial_particles(robot, cfg)
    assert all(p.log_w == pytest.approx(-math.log(3)) for p in parts)
    result = ref.reference_step(parts, Frame.make(0, 0.1, 0.1, [2.0, 0.05]), robot, cfg)
    assert result.weights is None and result.ancestors is None and result.sampled_poses is None
    x, Pv = ref.predict(parts[0].pose, parts[0].pose_cov, np.array([2.0, 0.05]), 0.1, robot)
    for p in result.particles:
        np.testing.assert_array_equal(p.pose, x)
        np.testing.assert_array_equal(p.pose_cov, Pv)
        assert p.log_w == pytest.approx(-math.log(3))
    np.testing.assert_allclose(result.mean_pose, x, atol=1e-12)
    np.testing.assert_allclose(result.mean_cov, Pv, atol=1e-15)
    assert result.best == 0
    np.testing.assert_array_equal(parts[0].pose_cov, np.zeros((3, 3)))


def test_pose_and_map_estimates_by_hand():
    w = np.array([0.25, 0.75])
    parts = [
        _particle([0.0, 0.0, math.pi - 0.1], np.zeros((3, 3)), {3: (np.zeros(2), np.eye(2))}),
        _particle(
            [4.0, 0.0, -math.pi + 0.1], np.zeros((3, 3)), {3: (np.array([2.0, 0.0]), np.eye(2))}
        ),
    ]
    mean, cov = ref.pose_estimate(parts, w)
    assert mean[0] == pytest.approx(3.0)
    # circular mean across the +-pi seam
    assert abs(ref.wrap(mean[2] - math.pi)) < 0.1
    assert cov[0, 0] == pytest.approx(0.25 * 9 + 0.75 * 1)
    m = ref.reference_map(parts, w, FilterConfig(particles=2))
    np.testing.assert_allclose(m[3][0], [1.5, 0.0])
    np.testing.assert_allclose(m[3][1], np.eye(2) + np.diag([0.25 * 1.5**2 + 0.75 * 0.5**2, 0]))
    m = ref.reference_map(parts, w, FilterConfig(particles=2, association="unknown"))
    np.testing.assert_allclose(m[3][0], [2.0, 0.0])


@pytest.mark.parametrize("resampler", ["systematic", "stratified"])
def test_resampling_uses_the_resample_stream(resampler):
    # P = 2: ancestor i is 0 exactly when pos_i = (i + u_i) / 2 < w_0.
    cfg = FilterConfig(particles=2, seed=11, resampler=resampler)
    seq = 6
    u = uniforms(cfg.seed, Stream.RESAMPLE, seq, np.array([0, 1]), 1)[:, 0]
    if resampler == "systematic":
        u = np.array([u[0], u[0]])
    for i in range(2):
        pos = (i + u[i]) / 2
        for delta, expected in ((1e-6, 0), (-1e-6, 1)):
            w0 = pos + delta
            a = ref.resample_ancestors(np.array([w0, 1.0 - w0]), cfg, seq)
            assert a[i] == expected

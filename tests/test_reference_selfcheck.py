"""Sanity checks of the per-particle reference alone (tests/reference_fastslam2.py).

These do not involve the vectorised core: they check the reference against hand computations
and textbook identities, so that a wrong reference cannot silently bless a wrong core.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import tests.reference_fastslam2 as ref
from fastslam.core.config import FilterConfig, MotionConfig, RobotModel, SensorConfig
from fastslam.core.frames import Frame
from fastslam.core.rng import Stream, normals, uniforms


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
    xm, Pm, factors = ref.proposal(pose, Pv, obs[:1], R)
    z, mu, sigma = obs[0]
    h, Hv, Hf, _ = ref.observe(pose, mu)
    Sf_inv = np.linalg.inv(Hf @ sigma @ Hf.T + R)
    P_info = np.linalg.inv(Hv.T @ Sf_inv @ Hv + np.linalg.inv(Pv))
    np.testing.assert_allclose(Pm, P_info, atol=1e-10)
    np.testing.assert_allclose(xm, pose + P_info @ Hv.T @ Sf_inv @ ref.innovation(z, h), atol=1e-10)
    assert len(factors) == 1

    # several observations, Bailey's sample_proposal loop (Jacobians at the running mean), with
    # the factor of each step written out as a closed-form bivariate normal density at the
    # running mean and covariance BEFORE that step's update
    xm, Pm, factors = ref.proposal(pose, Pv, obs, R)
    xb, Pb = pose.copy(), Pv.copy()
    expected_factors = []
    for z, mu, sigma in obs:
        h, Hv, Hf, _ = ref.observe(xb, mu)
        v = ref.innovation(z, h)
        Sf = Hf @ sigma @ Hf.T + R
        S = Hv @ Pb @ Hv.T + Sf
        det_s = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        quad = (S[1, 1] * v[0] ** 2 - 2 * S[0, 1] * v[0] * v[1] + S[0, 0] * v[1] ** 2) / det_s
        expected_factors.append(-0.5 * quad - math.log(2 * math.pi) - 0.5 * math.log(det_s))
        Sf_inv = np.linalg.inv(Sf)
        Pb = np.linalg.inv(Hv.T @ Sf_inv @ Hv + np.linalg.inv(Pb))
        xb = xb + Pb @ Hv.T @ Sf_inv @ v
    np.testing.assert_allclose(Pm, Pb, atol=1e-10)
    np.testing.assert_allclose(xm, xb, atol=1e-10)
    np.testing.assert_allclose(factors, expected_factors, rtol=0, atol=1e-9)


# --- (c) importance weight: the chain-rule marginal likelihood, before the draw --------------


def _closed_form_logpdf(v, S):
    """log N(v; 0, S) for a 2-vector, with the 2x2 inverse and determinant written out."""
    det_s = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    quad = (S[1, 1] * v[0] ** 2 - 2 * S[0, 1] * v[0] * v[1] + S[0, 0] * v[1] ** 2) / det_s
    return -0.5 * quad - math.log(2 * math.pi) - 0.5 * math.log(det_s)


def _joint_logpdf(v, C):
    """log N(v; 0, C) of any dimension via slogdet and solve (not the reference's inv/det)."""
    sign, logdet = np.linalg.slogdet(C)
    assert sign > 0
    return -0.5 * v @ np.linalg.solve(C, v) - 0.5 * len(v) * math.log(2 * math.pi) - 0.5 * logdet


def _block_diag(blocks):
    n = sum(b.shape[0] for b in blocks)
    out = np.zeros((n, n))
    k = 0
    for b in blocks:
        out[k : k + b.shape[0], k : k + b.shape[0]] = b
        k += b.shape[0]
    return out


def test_single_observation_weight_is_exact_marginal_likelihood_at_predicted_pose():
    robot = RobotModel()
    R = ref.obs_cov(robot)
    pose = np.array([1.0, 2.0, 0.3])
    cov0 = np.array([[1e-4, 2e-5, 1e-6], [2e-5, 2e-4, -1e-6], [1e-6, -1e-6, 1e-6]])
    control, dt = np.array([2.0, 0.1]), 0.1
    x, Pv = ref.predict(pose, cov0, control, dt, robot)
    mu, sigma = np.array([9.0, 7.0]), np.array([[1e-4, 3e-5], [3e-5, 2e-4]])
    h, Hv, Hf, _ = ref.observe(x, mu)
    z = h + np.array([0.15, 0.02])
    expected = _closed_form_logpdf(ref.innovation(z, h), Hv @ Pv @ Hv.T + Hf @ sigma @ Hf.T + R)
    part = _particle(pose, cov0, {7: (mu, sigma)}, log_w=-0.7)
    log_ws, drawn = [], []
    for seed in (0, 7):
        cfg = FilterConfig(particles=1, seed=seed)
        for seq in range(4):
            frame = Frame.make(seq, 0.0, dt, control, [z], [7])
            det = ref.step_particle(part, seq, frame, robot, cfg)
            assert det.status == [ref.ASSOCIATED]
            np.testing.assert_allclose(det.predicted_pose, x, atol=1e-15)
            assert det.log_p0_total == 0.0  # known association: no p0 term
            assert len(det.log_factors) == 1
            assert det.log_factors[0] == pytest.approx(expected, abs=1e-12)
            assert det.log_increment == pytest.approx(expected, abs=1e-12)
            assert det.particle.log_w == pytest.approx(-0.7 + expected, abs=1e-12)
            log_ws.append(det.particle.log_w)
            drawn.append(det.sampled_pose)
    # the weight is computed before the draw: bit-identical whatever the draw
    assert len(set(log_ws)) == 1
    assert min(np.linalg.norm(a - b) for a, b in itertools.combinations(drawn, 2)) > 1e-8


def _held_jacobian_observe(x0):
    """The observation model linearised at the pose x0 (Jacobians held there, affine in pose)."""
    true_observe = ref.observe

    def observe(pose, mu):
        h0, Hv0, Hf0, d0 = true_observe(x0, mu)
        return h0 + Hv0 @ ref.pose_difference(pose, x0), Hv0, Hf0, d0

    return observe


def _joint_gaussian(x, Pv, obs, R):
    """Stacked innovation at x and its covariance [Hv_1; ..] Pv [..]^T + blockdiag(Sf_j)."""
    vs, Hvs, Sfs = [], [], []
    for z, mu, sigma in obs:
        h, Hv, Hf, _ = ref.observe(x, mu)
        vs.append(ref.innovation(z, h))
        Hvs.append(Hv)
        Sfs.append(Hf @ sigma @ Hf.T + R)
    H = np.vstack(Hvs)
    return np.concatenate(vs), H @ Pv @ H.T + _block_diag(Sfs), Hvs, Sfs, vs


@pytest.mark.parametrize("n_obs", [2, 3])
def test_chain_rule_equals_joint_gaussian_with_jacobians_held(monkeypatch, n_obs):
    # With the observation model affine in the pose (Jacobians held at the predicted pose), the
    # product of the refinement factors p(z_j | z_<j) is EXACTLY the joint Gaussian density of
    # the stacked innovation: this pins the chain rule (factor j uses the running Pm and the
    # innovation at the running xm, recorded before step j's update).
    robot = RobotModel()
    R = ref.obs_cov(robot)
    x = np.array([1.0, 2.0, 0.3])
    Pv = np.array([[4e-2, 1e-2, 1e-3], [1e-2, 3e-2, -1e-3], [1e-3, -1e-3, 4e-4]])
    obs = []
    for k, (dist, angle) in enumerate([(9.0, 0.7), (12.0, 2.6), (7.0, -1.9)][:n_obs]):
        mu = x[:2] + dist * np.array([math.cos(angle), math.sin(angle)])
        sigma = np.array([[0.02, 0.005 * (-1) ** k], [0.005 * (-1) ** k, 0.03]])
        z = ref.observe(x, mu)[0] + np.array([0.3, 0.02 * (-1) ** k])
        obs.append((z, mu, sigma))
    v, C, Hvs, Sfs, vs = _joint_gaussian(x, Pv, obs, R)
    joint = _joint_logpdf(v, C)

    monkeypatch.setattr(ref, "observe", _held_jacobian_observe(x))
    xm, Pm, factors = ref.proposal(x, Pv, obs, R)
    assert len(factors) == n_obs
    assert sum(factors) == pytest.approx(joint, abs=1e-10)
    # the same through a whole particle step (known association, dt = 0)
    lm = {k: (mu, sigma) for k, (_, mu, sigma) in enumerate(obs)}
    frame = _still_frame(3, [z for z, _, _ in obs], list(range(n_obs)))
    det = ref.step_particle(_particle(x, Pv, lm), 0, frame, robot, FilterConfig(particles=1))
    assert det.log_increment == pytest.approx(joint, abs=1e-10)

    # ... and (the spec's claim) equal to likelihood x prior / proposal at ANY pose
    rng = np.random.default_rng(3)
    for _ in range(4):
        xs = xm + np.linalg.cholesky(Pm) @ rng.normal(size=3) * 3.0
        value = _joint_logpdf(ref.pose_difference(xs, x), Pv) - _joint_logpdf(
            ref.pose_difference(xs, xm), Pm
        )
        for z, mu, sigma in obs:
            h, _, Hf, _ = ref.observe(xs, mu)
            value += _closed_form_logpdf(ref.innovation(z, h), Hf @ sigma @ Hf.T + R)
        assert value == pytest.approx(joint, abs=1e-8)

    # the check discriminates: ignoring the correlation (every S_j with Pv) is off by far more
    # than the 1e-10 tolerance
    naive = sum(
        _closed_form_logpdf(vj, Hv @ Pv @ Hv.T + Sf)
        for vj, Hv, Sf in zip(vs, Hvs, Sfs, strict=True)
    )
    assert abs(naive - joint) > 1e-3


def test_chain_rule_with_relinearisation_tends_to_joint_gaussian_for_far_landmarks():
    # The real model relinearises at the running xm. The only differences to the held-Jacobian
    # joint density come from how h and Hv change over the shift |xm - x| (~0.2 m here): the
    # position columns of Hv scale like 1/D and rotate by ~|xm - x| / D, and the second-order
    # term of h is ~|xm - x|^2 / D (the heading column is exactly constant). So the
    # discrepancy is O(|xm - x| / D) ~ 1e-4 on log-density terms of order 1 at D = 2 km, and
    # must shrink about tenfold when D grows tenfold; a wrong chain rule (e.g. S_j with Pv, or
    # the factor taken after the update) is off by O(1) whatever D.
    robot = RobotModel()
    R = ref.obs_cov(robot)
    x = np.array([1.0, 2.0, 0.3])
    Pv = np.array([[4e-2, 1e-2, 1e-3], [1e-2, 3e-2, -1e-3], [1e-3, -1e-3, 4e-4]])
    sigmas = [np.array([[0.02, 0.005], [0.005, 0.03]]), np.array([[0.03, -0.004], [-0.004, 0.01]])]
    diffs = []
    for D in (2000.0, 20000.0):
        obs = []
        for k, angle in enumerate((0.7, 2.6)):
            mu = x[:2] + D * np.array([math.cos(angle), math.sin(angle)])
            z = ref.observe(x, mu)[0] + np.array([0.3, 0.02 * (-1) ** k])
            obs.append((z, mu, sigmas[k]))
        v, C, Hvs, Sfs, vs = _joint_gaussian(x, Pv, obs, R)
        joint = _joint_logpdf(v, C)
        xm, _, factors = ref.proposal(x, Pv, obs, R)
        assert 0.05 < np.linalg.norm(xm - x) < 0.5  # the proposal did move: relinearised
        diffs.append(abs(sum(factors) - joint))
        naive = sum(
            _closed_form_logpdf(vj, Hv @ Pv @ Hv.T + Sf)
            for vj, Hv, Sf in zip(vs, Hvs, Sfs, strict=True)
        )
        assert abs(naive - joint) > 0.1
    assert diffs[0] < 1e-3
    assert diffs[1] < 0.2 * diffs[0] + 1e-12


def test_weights_and_estimates_do_not_depend_on_the_draw():
    robot = RobotModel()
    lm = {1: (np.array([8.0, 2.0]), 0.01 * np.eye(2)), 2: (np.array([3.0, -6.0]), 0.02 * np.eye(2))}
    parts = [
        _particle([0.0, 0.1 * p, 0.05 * p], 0.05 * np.eye(3), dict(lm), -math.log(3))
        for p in range(3)
    ]
    frame = Frame.make(4, 0.0, 0.1, [1.0, 0.05], [[8.1, 0.2], [6.5, -1.1]], [1, 2])
    a = ref.reference_step(parts, frame, robot, FilterConfig(particles=3, seed=1))
    b = ref.reference_step(parts, frame, robot, FilterConfig(particles=3, seed=2))
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.mean_pose, b.mean_pose)
    np.testing.assert_array_equal(a.mean_cov, b.mean_cov)
    assert a.best == b.best
    assert np.min(np.linalg.norm(a.sampled_poses - b.sampled_poses, axis=1)) > 1e-6


def test_particle_without_associated_observation_keeps_weight_and_draws_from_prediction():
    robot = RobotModel()
    R = ref.obs_cov(robot)
    cfg = FilterConfig(particles=2, seed=5, resample_threshold=0.0)
    control, dt = np.array([2.0, 0.05]), 0.1
    cov0 = np.diag([0.01, 0.02, 0.001])
    mu, sigma = np.array([8.0, 2.0]), 0.01 * np.eye(2)
    parts = [
        _particle([0.0, 0.0, 0.1], cov0, {1: (mu, sigma)}, math.log(0.3)),
        _particle([0.5, -0.2, 0.0], cov0, {}, math.log(0.7)),
    ]
    z = np.array([8.1, 0.1])
    frame = Frame.make(6, 0.0, dt, control, [z], [1])

    prop1 = ref.propose_particle(parts[1], frame, robot, cfg)
    x1, Pv1 = ref.predict(parts[1].pose, cov0, control, dt, robot)
    assert prop1.status == [ref.NEW]
    assert prop1.log_factors == [] and prop1.log_increment == 0.0
    assert prop1.log_w == math.log(0.7)
    np.testing.assert_array_equal(prop1.proposal_mean, x1)
    np.testing.assert_array_equal(prop1.proposal_cov, Pv1)

    x0, Pv0 = ref.predict(parts[0].pose, cov0, control, dt, robot)
    h, Hv, Hf, _ = ref.observe(x0, mu)
    f0 = _closed_form_logpdf(ref.innovation(z, h), Hv @ Pv0 @ Hv.T + Hf @ sigma @ Hf.T + R)
    l0, l1 = math.log(0.3) + f0, math.log(0.7)
    w1 = 1.0 / (1.0 + math.exp(l0 - l1))

    result = ref.reference_step(parts, frame, robot, cfg)
    assert result.ancestors is None
    np.testing.assert_allclose(result.weights, [1.0 - w1, w1], rtol=1e-12)
    assert result.particles[1].log_w == pytest.approx(math.log(w1), abs=1e-12)
    n1 = normals(cfg.seed, Stream.PROPOSAL, 6, np.array([1]), 3)[0]
    xs1 = x1 + np.linalg.cholesky(Pv1) @ n1
    xs1[2] = ref.wrap(xs1[2])
    np.testing.assert_allclose(result.sampled_poses[1], xs1, atol=1e-14)
    np.testing.assert_allclose(result.particles[1].pose, xs1, atol=1e-14)
    np.testing.assert_array_equal(result.particles[1].pose_cov, np.zeros((3, 3)))
    new_mu, new_sigma = ref.new_landmark(xs1, z, R)
    np.testing.assert_allclose(result.particles[1].landmarks[1][0], new_mu, atol=1e-14)
    np.testing.assert_allclose(result.particles[1].landmarks[1][1], new_sigma, atol=1e-14)

    # a frame whose observations are all ignored: no weight change, every particle draws from
    # its prediction
    ignored = Frame.make(7, 0.0, dt, control, [z], [-1])
    result = ref.reference_step(parts, ignored, robot, cfg)
    np.testing.assert_allclose(result.weights, [0.3, 0.7], rtol=1e-12)
    for i, x, Pv in ((0, x0, Pv0), (1, x1, Pv1)):
        n = normals(cfg.seed, Stream.PROPOSAL, 7, np.array([i]), 3)[0]
        expected = x + np.linalg.cholesky(Pv) @ n
        expected[2] = ref.wrap(expected[2])
        np.testing.assert_allclose(result.sampled_poses[i], expected, atol=1e-14)
        assert set(result.particles[i].landmarks) == set(parts[i].landmarks)


def test_estimates_are_the_mixture_of_proposals_before_resampling():
    robot = RobotModel()
    P = 3
    cfg = FilterConfig(particles=P, seed=2, resample_threshold=1.0)
    lm = {1: (np.array([8.0, 2.0]), 0.01 * np.eye(2))}
    parts = [
        _particle([0.0, 0.2 * p, 0.1 - 0.05 * p], np.diag([0.04, 0.03, 0.002]), dict(lm), lw)
        for p, lw in enumerate(np.log([0.2, 0.3, 0.5]))
    ]
    frame = Frame.make(2, 0.0, 0.1, [1.0, 0.0], [[8.0, 0.25]], [1])
    result = ref.reference_step(parts, frame, robot, cfg)
    assert result.ancestors is not None
    props = [ref.propose_particle(p, frame, robot, cfg) for p in parts]
    w = result.weights
    lse = np.log(np.sum(np.exp([p.log_w for p in props])))
    np.testing.assert_allclose(w, np.exp([p.log_w - lse for p in props]), rtol=1e-12)
    xm = np.array([p.proposal_mean for p in props])
    Pm = [p.proposal_cov for p in props]
    # all headings are small: no seam, the plain weighted mean is the circular one to O(spread^2)
    np.testing.assert_allclose(result.mean_pose[:2], w @ xm[:, :2], atol=1e-12)
    assert result.mean_pose[2] == pytest.approx(
        math.atan2(w @ np.sin(xm[:, 2]), w @ np.cos(xm[:, 2])), abs=1e-12
    )
    spread = sum(
        w[p] * np.outer(xm[p] - result.mean_pose, xm[p] - result.mean_pose) for p in range(P)
    )
    np.testing.assert_allclose(
        result.mean_cov, spread + sum(w[p] * Pm[p] for p in range(P)), atol=1e-12
    )
    # not the moments of the drawn poses, nor of the predictions
    assert np.linalg.norm(result.mean_pose - w @ result.sampled_poses) > 1e-4
    pred = sum(w[p] * props[p].predicted_cov for p in range(P))
    assert np.trace(result.mean_cov) < np.trace(pred)
    assert result.best == int(np.argmax(w))
    # the map estimate of the step is the one of the final particles with their final weights
    final_w = np.full(P, 1.0 / P)
    expected_map = ref.reference_map(result.particles, final_w, cfg)
    np.testing.assert_allclose(result.map_estimate[1][0], expected_map[1][0], atol=1e-14)
    np.testing.assert_allclose(
        result.map_estimate[1][0], np.mean([p.landmarks[1][0] for p in result.particles], axis=0)
    )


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
    for i in range(P):
        np.testing.assert_array_equal(result.particles[i].pose, result.sampled_poses[i])
        np.testing.assert_array_equal(result.particles[i].pose_cov, np.zeros((3, 3)))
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


def test_resampled_copies_draw_their_own_indices_from_the_ancestors_proposal():
    robot = RobotModel()
    R = ref.obs_cov(robot)
    P = 4
    cfg = FilterConfig(particles=P, seed=3, resample_threshold=1.0)
    z1, z2 = np.array([8.0, 0.25]), np.array([5.0, -0.4])
    good = (np.array([7.8, 2.0]), 0.01 * np.eye(2))  # consistent with z1 from about (0, 0, 0)
    parts = [_particle([0.0, 0.0, 0.0], np.diag([0.04, 0.04, 0.002]), {1: good}, -math.log(P))]
    for p in range(1, P):  # landmark 1 metres off: the others' weights are ~1e-6
        off = (good[0] + np.array([0.0, 1.5 + 0.5 * p]), good[1])
        parts.append(
            _particle([0.0, 0.0, 0.0], np.diag([0.04, 0.04, 0.002]), {1: off}, -math.log(P))
        )
    frame = _still_frame(9, [z1, z2], [1, 2])
    result = ref.reference_step(parts, frame, robot, cfg)
    assert result.weights[0] > 0.99  # so every systematic ancestor is 0
    np.testing.assert_array_equal(result.ancestors, np.zeros(P, dtype=int))

    prop0 = ref.propose_particle(parts[0], frame, robot, cfg)
    L0 = np.linalg.cholesky(prop0.proposal_cov)
    for i in range(P):
        n_i = normals(cfg.seed, Stream.PROPOSAL, 9, np.array([i]), 3)[0]
        xs = prop0.proposal_mean + L0 @ n_i  # the ancestor's proposal, the copy's own draw
        xs[2] = ref.wrap(xs[2])
        np.testing.assert_allclose(result.sampled_poses[i], xs, atol=1e-14)
        part = result.particles[i]
        np.testing.assert_allclose(part.pose, xs, atol=1e-14)
        np.testing.assert_array_equal(part.pose_cov, np.zeros((3, 3)))
        assert part.log_w == pytest.approx(-math.log(P))
        # map update at the copy's own pose, from the ancestor's map before this frame
        mu, sigma = ref.landmark_update(xs, good[0], good[1], z1, R)
        np.testing.assert_allclose(part.landmarks[1][0], mu, atol=1e-14)
        np.testing.assert_allclose(part.landmarks[1][1], sigma, atol=1e-14)
        mu, sigma = ref.new_landmark(xs, z2, R)
        np.testing.assert_allclose(part.landmarks[2][0], mu, atol=1e-14)
        np.testing.assert_allclose(part.landmarks[2][1], sigma, atol=1e-14)
    # duplicates of one ancestor draw DIFFERENT poses (and so end with different maps)
    for i, j in itertools.combinations(range(P), 2):
        assert np.linalg.norm(result.sampled_poses[i] - result.sampled_poses[j]) > 1e-4
        assert (
            np.linalg.norm(
                result.particles[i].landmarks[2][0] - result.particles[j].landmarks[2][0]
            )
            > 1e-4
        )
    # the inputs are not mutated (the copies do not share the ancestor's arrays either)
    for part in parts:
        np.testing.assert_array_equal(part.pose, [0.0, 0.0, 0.0])
        assert set(part.landmarks) == {1}
    result.particles[1].landmarks[1][0][0] += 1.0
    assert result.particles[2].landmarks[1][0][0] != result.particles[1].landmarks[1][0][0]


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
    assert len(det.log_factors) == 1
    assert det.log_increment == pytest.approx(det.log_factors[0] + 4 * lp0, abs=1e-12)
    assert det.particle.log_w == pytest.approx(det.log_increment, abs=1e-12)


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
    covs = [np.diag([0.5, 0.2, 0.01]), np.diag([0.1, 0.4, 0.03])]
    mean, cov = ref.pose_estimate([p.pose for p in parts], covs, w)
    assert mean[0] == pytest.approx(3.0)
    assert mean[1] == pytest.approx(0.0)
    # circular mean across the +-pi seam: the headings are pi - 0.1 and -pi + 0.1 (= pi + 0.1)
    s = 0.25 * math.sin(math.pi - 0.1) + 0.75 * math.sin(math.pi + 0.1)
    c = 0.25 * math.cos(math.pi - 0.1) + 0.75 * math.cos(math.pi + 0.1)
    assert mean[2] == pytest.approx(math.atan2(s, c), abs=1e-12)
    assert abs(ref.wrap(mean[2] - math.pi)) < 0.1
    # mixture moments: spread of the means plus the weighted component covariances
    assert cov[0, 0] == pytest.approx(0.25 * (9 + 0.5) + 0.75 * (1 + 0.1))
    assert cov[1, 1] == pytest.approx(0.25 * 0.2 + 0.75 * 0.4)
    d_phi = [ref.wrap(math.pi - 0.1 - mean[2]), ref.wrap(-math.pi + 0.1 - mean[2])]
    assert cov[2, 2] == pytest.approx(
        0.25 * (d_phi[0] ** 2 + 0.01) + 0.75 * (d_phi[1] ** 2 + 0.03), abs=1e-12
    )
    assert cov[0, 2] == pytest.approx(0.25 * (-3) * d_phi[0] + 0.75 * 1 * d_phi[1], abs=1e-12)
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

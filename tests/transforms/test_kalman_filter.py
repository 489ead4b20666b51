import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.stats import multivariate_normal

from grate.transforms.kalman import ConstantVelocityKalmanFilter, KalmanConfig, fuse, gaussian_density


class ReferenceKF:
    """Textbook constant-velocity Kalman filter with every matrix written out."""

    def __init__(self, dt, accel_var, meas_std, pos_std, vel_std):
        self.F = np.array([[1.0, 0.0, dt, 0.0], [0.0, 1.0, 0.0, dt], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
        self.H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
        # Discrete white-noise acceleration: G = [dt^2 / 2, dt] per axis, Q = G G^T var.
        q_pp, q_pv, q_vv = dt**4 / 4, dt**3 / 2, dt**2
        self.Q = accel_var * np.array(
            [[q_pp, 0.0, q_pv, 0.0], [0.0, q_pp, 0.0, q_pv], [q_pv, 0.0, q_vv, 0.0], [0.0, q_pv, 0.0, q_vv]]
        )
        self.R = meas_std**2 * np.eye(2)
        self.P0 = np.diag([pos_std**2, pos_std**2, vel_std**2, vel_std**2])

    def reset(self, z):
        self.x = np.array([z[0], z[1], 0.0, 0.0])
        self.P = self.P0.copy()

    def step(self, z):
        x_prior = self.F @ self.x
        p_prior = self.F @ self.P @ self.F.T + self.Q
        s = self.H @ p_prior @ self.H.T + self.R
        k = p_prior @ self.H.T @ np.linalg.inv(s)
        self.x = x_prior + k @ (np.asarray(z) - self.H @ x_prior)
        self.P = (np.eye(4) - k @ self.H) @ p_prior

    def prediction(self):
        x_prior = self.F @ self.x
        p_prior = self.F @ self.P @ self.F.T + self.Q
        return self.H @ x_prior, self.H @ p_prior @ self.H.T + self.R


def straight_noisy_track(n=30, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None]
    return np.array([40.0, 300.0]) + t * np.array([12.0, -5.0]) + rng.normal(0.0, 1.5, size=(n, 2))


def turning_track():
    # East along a corridor, a right-angle turn north, then a diagonal, as graph nodes would be.
    east = [(16.0 * i, 100.0) for i in range(8)]
    north = [(112.0, 100.0 + 16.0 * i) for i in range(1, 7)]
    diagonal = [(112.0 + 16.0 * i, 196.0 + 16.0 * i) for i in range(1, 6)]
    return np.array(east + north + diagonal)


CONFIGS = [
    KalmanConfig(),
    KalmanConfig(
        dt=0.5, process_noise=3.0, measurement_noise=0.7, initial_position_std=1.0, initial_velocity_std=80.0
    ),
    KalmanConfig(
        dt=2.0, process_noise=100.0, measurement_noise=5.0, initial_position_std=4.0, initial_velocity_std=20.0
    ),
]


def reference_for(cfg):
    return ReferenceKF(
        cfg.dt, cfg.process_noise, cfg.measurement_noise, cfg.initial_position_std, cfg.initial_velocity_std
    )


# A filter that trusts the waypoints: shows the mechanism (the defaults smooth much more).
SHARP = KalmanConfig(process_noise=25.0, measurement_noise=2.0)


def test_default_config():
    cfg = KalmanConfig()
    assert (cfg.dt, cfg.process_noise, cfg.measurement_noise) == (1.0, 400.0, 20.0)
    assert (cfg.initial_position_std, cfg.initial_velocity_std) == (2.0, 50.0)


@pytest.mark.parametrize(
    "field", ["dt", "process_noise", "measurement_noise", "initial_position_std", "initial_velocity_std"]
)
def test_config_rejects_non_positive(field):
    with pytest.raises(ValueError):
        KalmanConfig(**{field: 0.0})
    with pytest.raises(ValueError):
        KalmanConfig(**{field: float("nan")})


@pytest.mark.parametrize("cfg", CONFIGS)
def test_matrices_match_the_written_out_model(cfg):
    ref = reference_for(cfg)
    np.testing.assert_allclose(cfg.transition_matrix(), ref.F, rtol=0, atol=1e-15)
    np.testing.assert_allclose(cfg.observation_matrix(), ref.H, rtol=0, atol=1e-15)
    np.testing.assert_allclose(cfg.process_noise_matrix(), ref.Q, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(cfg.measurement_noise_matrix(), ref.R, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(cfg.initial_covariance(), ref.P0, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize("cfg", CONFIGS)
@pytest.mark.parametrize("track", [straight_noisy_track(), straight_noisy_track(n=12, seed=3), turning_track()])
def test_filter_matches_reference(cfg, track):
    kf, ref = ConstantVelocityKalmanFilter(cfg), reference_for(cfg)
    kf.reset(track[0])
    ref.reset(track[0])
    for point in track[1:]:
        mean, cov = kf.predict_position()
        ref_mean, ref_cov = ref.prediction()
        np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(cov, ref_cov, rtol=1e-9, atol=1e-9)
        kf.update(point)
        ref.step(point)
        np.testing.assert_allclose(kf.state, ref.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(kf.covariance, ref.P, rtol=1e-9, atol=1e-9)
    mean, cov = kf.predict_position()
    ref_mean, ref_cov = ref.prediction()
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cov, ref_cov, rtol=1e-9, atol=1e-9)


def test_constant_velocity_prediction_converges_to_next_point():
    velocity = np.array([14.0, 9.0])
    track = np.array([50.0, 20.0]) + np.arange(40)[:, None] * velocity
    kf = ConstantVelocityKalmanFilter(SHARP)
    kf.reset(track[0])
    errors = []
    for i in range(1, len(track) - 1):
        kf.update(track[i])
        mean, _ = kf.predict_position()
        errors.append(np.linalg.norm(mean - track[i + 1]))
    assert errors[-1] < 1e-6
    assert errors[-1] < errors[0]
    np.testing.assert_allclose(kf.state[2:], velocity, atol=1e-6)


def test_first_prediction_stays_put_with_a_wide_spread():
    kf = ConstantVelocityKalmanFilter()
    kf.reset((10.0, 20.0))
    mean, cov = kf.predict_position()
    np.testing.assert_allclose(mean, [10.0, 20.0])
    # Wide: the initial velocity std (50 px/step) dominates.
    assert np.all(np.sqrt(np.diag(cov)) > 45.0)


def test_predict_position_does_not_mutate():
    kf = ConstantVelocityKalmanFilter()
    kf.reset((0.0, 0.0))
    kf.update((10.0, 0.0))
    state, covariance = kf.state, kf.covariance
    first = kf.predict_position()
    second = kf.predict_position()
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])
    np.testing.assert_array_equal(kf.state, state)
    np.testing.assert_array_equal(kf.covariance, covariance)


def test_reset_clears_the_track():
    kf = ConstantVelocityKalmanFilter()
    kf.reset((0.0, 0.0))
    for i in range(1, 10):
        kf.update((20.0 * i, 5.0 * i))
    kf.reset((300.0, 200.0))
    fresh = ConstantVelocityKalmanFilter()
    fresh.reset((300.0, 200.0))
    np.testing.assert_array_equal(kf.state, [300.0, 200.0, 0.0, 0.0])
    np.testing.assert_array_equal(kf.covariance, KalmanConfig().initial_covariance())
    for got, expected in zip(kf.predict_position(), fresh.predict_position()):
        np.testing.assert_array_equal(got, expected)


def test_use_before_reset_and_bad_positions_raise():
    kf = ConstantVelocityKalmanFilter()
    assert not kf.initialised
    with pytest.raises(RuntimeError):
        kf.update((1.0, 2.0))
    with pytest.raises(RuntimeError):
        kf.predict_position()
    with pytest.raises(ValueError):
        kf.reset((1.0, 2.0, 3.0))
    kf.reset((1.0, 2.0))
    assert kf.initialised
    with pytest.raises(ValueError):
        kf.update((np.nan, 2.0))


# --- density ---------------------------------------------------------------------------------


COVS = [
    np.array([[9.0, 0.0], [0.0, 9.0]]),
    np.array([[16.0, 6.0], [6.0, 4.0]]),
    np.array([[2.0, -1.2], [-1.2, 3.0]]),
]


@pytest.mark.parametrize("cov", COVS)
def test_density_matches_scipy_and_integrates_to_one(cov):
    mean = np.array([100.0, 50.0])
    rng = np.random.default_rng(1)
    points = mean + rng.normal(0.0, 4.0, size=(50, 2))
    expected = multivariate_normal(mean, cov).pdf(points)
    np.testing.assert_allclose(gaussian_density(points, mean, cov), expected, rtol=1e-12)
    # Riemann sum over +-10 std: close to 1.
    half = 10.0 * math.sqrt(cov.diagonal().max())
    step = 0.1
    axis = np.arange(-half, half + step / 2, step)
    grid = np.stack(np.meshgrid(mean[0] + axis, mean[1] + axis), axis=-1).reshape(-1, 2)
    assert gaussian_density(grid, mean, cov).sum() * step**2 == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("cov", COVS)
def test_density_peaks_at_the_mean(cov):
    mean = np.array([-3.0, 7.5])
    axis = np.linspace(-10.0, 10.0, 81)  # contains 0
    grid = np.stack(np.meshgrid(mean[0] + axis, mean[1] + axis), axis=-1).reshape(-1, 2)
    density = gaussian_density(grid, mean, cov)
    np.testing.assert_allclose(grid[np.argmax(density)], mean, atol=1e-12)
    peak = 1.0 / (2 * math.pi * math.sqrt(np.linalg.det(cov)))
    assert gaussian_density(mean[None], mean, cov)[0] == pytest.approx(peak)


def test_density_is_numerically_safe():
    mean = np.array([0.0, 0.0])
    far = np.array([[1e4, 0.0], [0.0, -1e6]])
    assert np.all(gaussian_density(far, mean, np.eye(2)) == 0.0)
    # Singular and slightly indefinite covariances still give finite, non-negative values.
    for cov in (np.zeros((2, 2)), np.array([[1.0, 1.0], [1.0, 1.0]]), np.array([[1.0, 0.0], [0.0, -1e-12]])):
        density = gaussian_density(np.array([[0.0, 0.0], [1.0, 1.0], [3.0, -2.0]]), mean, cov)
        assert np.all(np.isfinite(density)) and np.all(density >= 0.0)
    assert gaussian_density(np.zeros((0, 2)), mean, np.eye(2)).shape == (0,)
    with pytest.raises(ValueError):
        gaussian_density(np.zeros((3, 3)), mean, np.eye(2))
    with pytest.raises(ValueError):
        gaussian_density(np.zeros((3, 2)), mean, np.full((2, 2), np.nan))


# --- fusion ----------------------------------------------------------------------------------


def test_fuse_formula():
    probs = np.array([0.5, 0.2, 0.3, 0.9])
    density = np.array([1.0, 3.0, 0.0, 100.0])
    valid = np.array([True, True, True, False])
    fused = fuse(probs, density, valid)
    np.testing.assert_allclose(fused[:3], [0.5 + 0.25, 0.2 + 0.75, 0.3])
    assert fused[3] == -np.inf
    assert np.argmax(fused) == 1


def test_fuse_falls_back_to_probs_when_density_underflows():
    probs = np.array([0.1, 0.6, 0.3])
    valid = np.array([True, True, False])
    far = gaussian_density(np.array([[0.0, 0.0], [1.0, 0.0], [5000.0, 0.0]]), np.array([5000.0, 0.0]), np.eye(2))
    assert far[0] == far[1] == 0.0 and far[2] > 0  # only the invalid slot has density
    fused = fuse(probs, far, valid)
    np.testing.assert_array_equal(fused, [0.1, 0.6, -np.inf])


def test_fuse_batches_rows_independently():
    probs = np.array([[0.5, 0.5], [0.4, 0.6]])
    density = np.array([[1.0, 0.0], [0.0, 0.0]])
    valid = np.ones((2, 2), dtype=bool)
    np.testing.assert_allclose(fuse(probs, density, valid), [[1.5, 0.5], [0.4, 0.6]])


def test_fuse_rejects_bad_input():
    with pytest.raises(ValueError):
        fuse(np.ones(3), np.ones(3), np.zeros(3, dtype=bool))  # no valid slot
    with pytest.raises(ValueError):
        fuse(np.ones(3), np.ones(2), np.ones(3, dtype=bool))
    with pytest.raises(ValueError):
        fuse(np.array([np.nan, 1.0]), np.ones(2), np.ones(2, dtype=bool))


slot_count = st.integers(min_value=1, max_value=16)
densities = st.one_of(
    st.floats(min_value=0.0, max_value=1e300),
    st.sampled_from([0.0, 5e-324, 1e-300, np.inf, np.nan, -1.0]),
)


@st.composite
def fusion_inputs(draw):
    k = draw(slot_count)
    probs = draw(arrays(np.float64, k, elements=st.floats(min_value=0.0, max_value=1.0)))
    density = draw(arrays(np.float64, k, elements=densities))
    valid = draw(arrays(np.bool_, k))
    valid[draw(st.integers(0, k - 1))] = True
    return probs, density, valid


@settings(max_examples=300, deadline=None)
@given(fusion_inputs())
def test_fuse_never_picks_an_invalid_slot(inputs):
    probs, density, valid = inputs
    fused = fuse(probs, density, valid)
    assert fused.shape == probs.shape
    assert valid[np.argmax(fused)]
    assert np.all(fused[~valid] == -np.inf)
    assert np.all(np.isfinite(fused[valid]))
    bonus = fused[valid] - probs[valid]
    assert np.all(bonus >= -1e-15)
    assert bonus.sum() == pytest.approx(1.0, abs=1e-9) or np.allclose(bonus, 0.0)


def test_straight_corridor_prefers_going_straight():
    # The robot has driven east along a corridor on a 16-px lattice of graph nodes.
    step = 16.0
    kf = ConstantVelocityKalmanFilter(SHARP)
    kf.reset((0.0, 240.0))
    for i in range(1, 6):
        kf.update((step * i, 240.0))
    here = np.array([5 * step, 240.0])
    candidates = np.array(
        [
            here + [step, 0.0],  # straight ahead
            here + [step, step],  # ahead, diagonal
            here + [-step, 0.0],  # back
            here + [step, 0.0],  # padded slot at the best position: invalid, high prob
        ]
    )
    probs = np.array([0.30, 0.32, 0.08, 0.30])
    valid = np.array([True, True, True, False])
    mean, cov = kf.predict_position()
    np.testing.assert_allclose(mean, here + [step, 0.0], atol=1e-3)
    density = gaussian_density(candidates, mean, cov)
    assert np.argmax(np.where(valid, probs, -np.inf)) == 1  # the policy alone goes diagonal
    fused = fuse(probs, density, valid)
    assert np.argmax(fused) == 0

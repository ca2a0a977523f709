import numpy as np
import pytest

from fsglove_sdk.mounting import nominal_link_R_imu
from fsglove_sdk.rotations import quat_angle, quat_multiply, quat_conjugate, quat_to_matrix, quat_rotate
from fsglove_sdk.sim.imu_model import (
    A_NOMINAL,
    EARTH_FIELD_IMUWORLD,
    PROFILES,
    ImuSimulator,
    draw_wearing,
    get_profile,
    model_R_imuworld,
)
from fsglove_sdk.sim.motion import MotionSpec, generate_motion

RATE = 100.0


@pytest.fixture(scope="module")
def motion():
    return generate_motion(MotionSpec(duration_s=60.0, rate_hz=RATE), np.random.default_rng(11))


def _simulate(motion, profile, seed=0, chunks=1):
    rng = np.random.default_rng(seed)
    wearing = draw_wearing(profile, rng)
    sim = ImuSimulator(wearing, profile, rng, RATE)
    R = motion.link_rotations()
    parts = [sim.measure(r, a) for r, a in zip(np.array_split(R, chunks), np.array_split(motion.wrist_acceleration, chunks))]
    cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in parts[0].__dataclass_fields__}
    return wearing, cat, R


def test_a_nominal_maps_z_up_to_model_y_up():
    np.testing.assert_allclose(A_NOMINAL @ [0, 0, 1], [0, 1, 0])
    np.testing.assert_allclose(np.linalg.det(A_NOMINAL), 1.0)


def test_noiseless_readings_satisfy_measurement_equation(motion):
    profile = PROFILES["hi229"].noiseless()
    wearing, r, R = _simulate(motion, profile)
    A = model_R_imuworld(wearing.heading_rad)
    lhs = A @ quat_to_matrix(r["quat"])
    rhs = R @ wearing.link_R_imu
    np.testing.assert_allclose(lhs, rhs, atol=1e-9)
    # The wearing is not trivial: headings and installations are really there.
    assert np.rad2deg(np.abs(wearing.heading_rad)).max() > 5.0
    error = wearing.link_R_imu @ nominal_link_R_imu("right").T
    assert np.rad2deg(np.abs(np.arccos((np.trace(error, axis1=1, axis2=2) - 1) / 2))).max() > 10.0


def test_wearing_ranges():
    profile = PROFILES["hi229"]
    headings, installs = [], []
    for seed in range(30):
        w = draw_wearing(profile, np.random.default_rng(seed))
        headings.append(w.heading_rad)
        installs.append(w.link_R_imu)
    h = np.rad2deg(np.concatenate(headings))
    assert np.abs(h).max() <= 10.0 and np.abs(h).max() > 9.0
    assert abs(np.std(h) - 20 / np.sqrt(12)) < 0.5  # uniform ±10°
    C = np.concatenate(installs) @ nominal_link_R_imu("right").T
    angle = np.rad2deg(np.arccos(np.clip((np.trace(C, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    # Three independent uniform ±20° axes: never beyond 20·√3 ≈ 34.6°, typically ~20°.
    assert angle.max() <= 34.7 and 15.0 < angle.mean() < 25.0


def test_error_statistics_match_profile(motion):
    profile = PROFILES["hi229"]
    wearing, r, _ = _simulate(motion, profile, seed=1)
    bias = np.rad2deg(np.linalg.norm(wearing.imu_bias_rotvec, axis=-1))
    white_only = np.rad2deg(np.linalg.norm(r["error_rotvec"] - r["dynamic_rotvec"] - wearing.imu_bias_rotvec, axis=-1))
    # Errors compose as rotations, so subtracting vectors leaves second-order terms (< 0.05°).
    assert 0.25 < np.sqrt(np.mean(white_only**2)) < 0.35
    biases = np.concatenate([np.rad2deg(np.linalg.norm(draw_wearing(profile, np.random.default_rng(s)).imu_bias_rotvec, axis=-1)) for s in range(20)])
    assert 0.7 < np.sqrt(np.mean(biases**2)) < 0.9
    assert bias.max() < 3.0
    speed = np.linalg.norm(r["gyro"] - wearing.gyro_bias_dps, axis=-1)
    dyn = np.rad2deg(np.linalg.norm(r["dynamic_rotvec"], axis=-1))
    fast = speed > 400.0
    assert fast.sum() > 100
    assert 1.6 < np.sqrt(np.mean(dyn[fast] ** 2)) < 3.5
    still = speed < 1.0
    assert dyn[still].max() < 0.01
    # The reported orientation differs from the truth by exactly the recorded error.
    err = np.rad2deg(quat_angle(r["quat"], r["true_quat"]))
    np.testing.assert_allclose(err, np.rad2deg(np.linalg.norm(r["error_rotvec"], axis=-1)), atol=1e-6)


def test_heading_drift_is_slow(motion):
    profile = PROFILES["hi229"]
    wearing, r, _ = _simulate(motion, profile, seed=2)
    drift = np.rad2deg(r["heading_rad"] - wearing.heading_rad)
    assert np.abs(drift).max() < 4.0  # 1σ = 1° after a minute
    assert np.rad2deg(np.abs(np.diff(r["heading_rad"], axis=0))).max() < 0.1  # 1σ step 0.013°


def test_gravity_in_acc_matches_orientation(motion):
    profile = PROFILES["hi229"].noiseless()
    wearing, r, R = _simulate(motion, profile, seed=3)
    # Up in each IMU world is +z; the accelerometer reads (a − g) in the body frame.
    up_body = quat_rotate(quat_conjugate(r["true_quat"]), np.array([0.0, 0.0, 1.0]))
    a_model = motion.wrist_acceleration / 9.81
    a_body = np.einsum("tnji,tj->tni", R @ wearing.link_R_imu, a_model)
    np.testing.assert_allclose(r["acc"], up_body + a_body, atol=1e-9)
    still = np.linalg.norm(motion.wrist_acceleration, axis=-1) < 1e-9
    np.testing.assert_allclose(np.linalg.norm(r["acc"][still], axis=-1), 1.0, atol=1e-9)


def test_mag_follows_own_heading(motion):
    profile = PROFILES["hi229"].noiseless()
    _, r, _ = _simulate(motion, profile, seed=4)
    world = quat_rotate(r["true_quat"], r["mag"])
    np.testing.assert_allclose(world, np.broadcast_to(EARTH_FIELD_IMUWORLD, world.shape), atol=1e-9)


def test_gyro_integrates_back_to_orientation(motion):
    profile = PROFILES["hi229"].noiseless()
    _, r, _ = _simulate(motion.slice(0, 1500), profile, seed=5, chunks=4)
    q = r["true_quat"]
    rotvec = np.deg2rad(r["gyro"]) / RATE
    integrated = [q[0]]
    for k in range(1, len(q)):
        step = np.concatenate([np.cos(np.linalg.norm(rotvec[k], axis=-1, keepdims=True) / 2),
                               rotvec[k] * np.sinc(np.linalg.norm(rotvec[k], axis=-1, keepdims=True) / (2 * np.pi)) / 2], -1)
        integrated.append(quat_multiply(integrated[-1], step))
    err = np.rad2deg(quat_angle(np.array(integrated), q))
    assert err.max() < 1e-4  # arccos near 1 resolves ~1e-6°


def test_deterministic_and_chunking_invariant_for_noiseless(motion):
    m = motion.slice(0, 800)
    profile = PROFILES["hi229"].noiseless()
    _, a, _ = _simulate(m, profile, seed=6, chunks=1)
    _, b, _ = _simulate(m, profile, seed=6, chunks=3)
    np.testing.assert_allclose(a["quat"], b["quat"], atol=1e-12)
    np.testing.assert_allclose(a["gyro"], b["gyro"], atol=1e-9)
    _, c, _ = _simulate(m, PROFILES["hi229"], seed=6)
    _, d, _ = _simulate(m, PROFILES["hi229"], seed=6)
    np.testing.assert_array_equal(c["quat"], d["quat"])


def test_unknown_profile_is_named():
    with pytest.raises(ValueError, match="unknown noise profile 'hi300'.*hi229"):
        get_profile("hi300")

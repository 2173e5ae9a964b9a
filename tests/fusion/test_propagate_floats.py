"""The IMU step on Python floats: a state's cached floats are its arrays' numbers, so a chain of
steps gives bit for bit what steps from freshly built states (no cache) give."""

from __future__ import annotations

import numpy as np

from fusion.filter_history import _mid
from fusion.noise import ImuNoise
from fusion.propagate import covariance_step, nominal_step
from fusion.state import DIM, NominalState


def _state(rng) -> NominalState:
    q = rng.normal(size=4)
    return NominalState(rng.normal(size=3), rng.normal(size=3) * 0.2, q / np.linalg.norm(q),
                        rng.normal(size=3) * 1e-3, rng.normal(size=3) * 0.05, rng.normal(size=(3, 3)) * 0.01)


def _fresh(x: NominalState) -> NominalState:
    """The same state built anew from copies of its arrays: nothing cached."""
    return NominalState(*(np.array(a, copy=True) for a in (x.p_world_imu, x.v_world, x.q_world_imu_wxyz,
                                                            x.gyro_bias, x.accel_bias, x.accel_gain)))


def test_floats_are_the_arrays_numbers():
    x = _state(np.random.default_rng(0))
    p, v, q, bg, ba, k = x.floats()
    assert p == x.p_world_imu.tolist() and v == x.v_world.tolist() and q == x.q_world_imu_wxyz.tolist()
    assert bg == x.gyro_bias.tolist() and ba == x.accel_bias.tolist() and k == x.accel_gain.ravel().tolist()
    assert x.floats() is x.floats()  # taken once


def test_a_chain_of_steps_equals_steps_from_fresh_states_bit_for_bit():
    rng = np.random.default_rng(1)
    noise = ImuNoise()
    x = x_ref = _state(rng)
    A = rng.normal(size=(DIM, DIM))
    P = A @ A.T * 1e-4 + np.eye(DIM) * 1e-6
    for _ in range(40):
        accel = rng.normal(size=3) + np.array([0.0, 0.0, 9.8])
        gyro = rng.normal(size=3) * 0.3
        dt = 0.01 * (1.0 + 0.1 * rng.random())
        x_new, kin = nominal_step(x, accel, gyro, dt, noise.gravity)
        ref_new, kin_ref = nominal_step(_fresh(x_ref), accel, gyro, dt, noise.gravity)
        assert kin == kin_ref
        for a, b in ((x_new.p_world_imu, ref_new.p_world_imu), (x_new.v_world, ref_new.v_world),
                     (x_new.q_world_imu_wxyz, ref_new.q_world_imu_wxyz)):
            assert a.tobytes() == b.tobytes()
        # the floats a step gives its new state are the new arrays' own
        assert x_new.floats()[:3] == (x_new.p_world_imu.tolist(), x_new.v_world.tolist(),
                                      x_new.q_world_imu_wxyz.tolist())
        assert covariance_step(x, P, kin, dt, noise).tobytes() == \
            covariance_step(_fresh(x_ref), P, kin_ref, dt, noise).tobytes()
        x, x_ref = x_new, ref_new


def test_readings_as_lists_step_as_arrays_do():
    rng = np.random.default_rng(2)
    x = _state(rng)
    accel, gyro = rng.normal(size=3), rng.normal(size=3)
    a = nominal_step(x, accel, gyro, 0.01, 9.81)
    b = nominal_step(_fresh(x), accel.tolist(), gyro.tolist(), 0.01, 9.81)
    assert a[1] == b[1] and a[0].q_world_imu_wxyz.tobytes() == b[0].q_world_imu_wxyz.tobytes()


def test_mean_readings_are_numpys_numbers():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = rng.normal(size=3) * 10.0 ** rng.integers(-6, 3), rng.normal(size=3)
        assert _mid(a, b) == (0.5 * (a + b)).tolist()
    # other dtypes keep the numpy formulation (float32 arithmetic stays float32)
    a32, b32 = np.float32([1.1, 2.2, 3.3]), np.float32([0.1, 0.2, 0.3])
    got = _mid(a32, b32)
    assert got.dtype == np.float32 and np.array_equal(got, 0.5 * (a32 + b32))

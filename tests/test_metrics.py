import numpy as np
import pytest

from bitrap.metrics import ade_fde, constant_velocity, displacement_errors, kalman_constant_velocity


def test_best_of_k_known_answer():
    gt = np.zeros((1, 2, 2))
    pred = np.array([[[[3.0, 4.0], [3.0, 4.0]],  # ADE 5, FDE 5
                      [[0.0, 0.0], [6.0, 8.0]]]])  # ADE 5, FDE 10 -> mean ADE 5, FDE picks sample 0
    ade, fde = displacement_errors(pred, gt)
    assert ade.tolist() == [5.0] and fde.tolist() == [5.0]
    pred2 = np.array([[[[0.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 0.0]]]])
    ade, fde = displacement_errors(pred2, gt)  # ADE min(0.5, 0.5); FDE min(1, 0) separately
    assert ade.tolist() == [0.5] and fde.tolist() == [0.0]


def test_metrics_shape_errors():
    with pytest.raises(ValueError, match=r"expected \(N, K, T, D\)"):
        ade_fde(np.zeros((2, 12, 2)), np.zeros((2, 12, 2)))


def test_constant_velocity_extrapolates():
    obs = np.array([[[0.0, 0.0], [1.0, 0.5]]])
    cv = constant_velocity(obs, 3)
    np.testing.assert_allclose(cv[0, 0], [[2.0, 1.0], [3.0, 1.5], [4.0, 2.0]])
    assert ade_fde(cv, cv[:, 0]) == {"ade": 0.0, "fde": 0.0}


def test_kalman_equals_constant_velocity_on_noise_free_lines_and_beats_it_on_noisy_ones():
    slope = np.array([2.0, -1.0, 3.0, 0.5])
    track = np.arange(15)[None, :, None] * slope + 10.0
    np.testing.assert_allclose(kalman_constant_velocity(track, 45), constant_velocity(track, 45), atol=0.01)
    truth = np.arange(15, 60)[None, :, None] * slope + 10.0
    noisy = np.repeat(track, 200, 0) + np.random.default_rng(0).normal(0, 2.0, (200, 15, 4))
    kf = np.abs(kalman_constant_velocity(noisy, 45)[:, 0] - truth).mean()
    cv = np.abs(constant_velocity(noisy, 45)[:, 0] - truth).mean()
    assert kf < 0.9 * cv

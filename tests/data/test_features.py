import math

import numpy as np
import torch

from bitrap.data.features import backward_derivatives, normalised_inputs
from bitrap.data.windows import Track, make_windows


def curved_track(n=30, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.4
    pos = np.stack([np.cos(t) * 3 + 0.1 * t, np.sin(0.7 * t) * 2], -1) + rng.normal(0, 0.01, (n, 2))
    return Track("f.txt", 1, np.arange(n) * 10, pos)


def test_backward_derivatives_known_values():
    obs = np.array([[[0, 0], [1, 0], [3, 0], [6, 0]]], dtype=float)
    d = backward_derivatives(obs, np.array([4]), dt=0.5)
    np.testing.assert_allclose(d[0, :, 0], [0, 2, 4, 6])  # velocity
    np.testing.assert_allclose(d[0, :, 2], [0, 0, 4, 4])  # acceleration


def test_honest_features_ignore_the_future():
    tr = curved_track()
    base = make_windows([tr], 0.4, "honest", min_history=2)
    perturbed = Track(tr.file, tr.agent_id, tr.frames, tr.positions.copy())
    # Perturb every position after the last observed step of window i; its features must not move.
    for i in range(len(base)):
        last = int(np.flatnonzero(tr.frames == base.frame[i])[0])
        perturbed.positions = tr.positions.copy()
        perturbed.positions[last + 1:] += 5.0
        again = make_windows([perturbed], 0.4, "honest", min_history=2)
        np.testing.assert_array_equal(again.feat[i], base.feat[i])
        np.testing.assert_array_equal(again.obs[i], base.obs[i])


def test_legacy_features_leak_the_first_future_positions():
    tr = curved_track()
    base = make_windows([tr], 0.4, "legacy")
    moved = Track(tr.file, tr.agent_id, tr.frames, tr.positions.copy())
    last = 7  # window 0 observes steps 0..7
    moved.positions[last + 1] += 1.0
    again = make_windows([moved], 0.4, "legacy")
    assert not np.allclose(again.feat[0, -1, 2:4], base.feat[0, -1, 2:4])  # velocity reads x_{t+1}
    np.testing.assert_array_equal(again.feat[0, :, 0:2], base.feat[0, :, 0:2])  # positions do not


def test_padding_is_zero_and_positions_are_relative():
    tr = curved_track()
    w = make_windows([tr], 0.4, "honest", min_history=3)
    x = normalised_inputs(w.feat, w.obs_len)
    first = w.subset(w.obs_len == 3)
    xf = normalised_inputs(first.feat, first.obs_len)
    assert len(first) > 0 and np.all(xf[:, :5] == 0)
    np.testing.assert_allclose(x[:, -1, 0:2], 0)  # last observed position is the origin


def test_batch_rotation_equals_rotating_the_world():
    tr = curved_track()
    angle = math.radians(75)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    w = make_windows([tr], 0.4, "honest", min_history=2)
    w_rot = make_windows([Track(tr.file, 1, tr.frames, tr.positions @ rot.T)], 0.4, "honest", min_history=2)
    b = w.batch(np.arange(len(w))).rotated(torch.full((len(w),), angle))
    br = w_rot.batch(np.arange(len(w_rot)))
    torch.testing.assert_close(b.x, br.x, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(b.y, br.y, atol=1e-5, rtol=1e-5)


def test_rotation_turns_the_scene_position_about_the_scene_origin():
    tr = curved_track()
    angle = math.radians(75)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    origin = tr.positions.mean(0)
    w = make_windows([tr], 0.4, "legacy")
    w.scene_origin = np.broadcast_to(origin, (len(w), 2)).astype(np.float32)
    # The official augmentation: centre the file on its mean, then rotate the whole scene about it.
    w_rot = make_windows([Track(tr.file, 1, tr.frames, (tr.positions - origin) @ rot.T)], 0.4, "legacy")
    w_rot.scene_origin = np.zeros((len(w_rot), 2), np.float32)
    b = w.batch(np.arange(len(w))).rotated(torch.full((len(w),), angle))
    br = w_rot.batch(np.arange(len(w_rot)))
    torch.testing.assert_close(b.scene_pos, br.scene_pos, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(b.x, br.x, atol=1e-5, rtol=1e-5)
    assert w.subset(np.arange(2)).batch(slice(None)).scene_pos.shape == (2, 2)

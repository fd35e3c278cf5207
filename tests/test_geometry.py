"""Rotation and pose conversions: round trips, conventions (UMI rows), numpy/torch agreement."""

import numpy as np
import pytest
import torch

from gelfusion import geometry as G


def random_rotvecs(n, seed=0, max_angle=np.pi):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=(n, 1))


def test_rot6d_round_trips_through_the_matrix():
    R = G.axis_angle_to_matrix(random_rotvecs(200))
    np.testing.assert_allclose(G.rot6d_to_matrix(G.matrix_to_rot6d(R)), R, atol=1e-10)


def test_rot6d_is_the_first_two_rows():
    R = G.axis_angle_to_matrix(random_rotvecs(5, seed=1))
    np.testing.assert_array_equal(G.matrix_to_rot6d(R)[:, :3], R[:, 0])
    np.testing.assert_array_equal(G.matrix_to_rot6d(R)[:, 3:], R[:, 1])


def test_rot6d_to_matrix_orthonormalises_noisy_input():
    d6 = G.axis_angle_to_rot6d(random_rotvecs(50, seed=2)) + 0.05 * np.random.default_rng(3).normal(
        size=(50, 6)
    )
    R = G.rot6d_to_matrix(d6)
    np.testing.assert_allclose(
        R @ R.swapaxes(-1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-10
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-10)


@pytest.mark.parametrize("max_angle", [1e-6, 0.5, np.pi - 1e-3])
def test_axis_angle_round_trips_including_near_zero_and_pi(max_angle):
    r = random_rotvecs(100, seed=4, max_angle=max_angle)
    back = G.matrix_to_axis_angle(G.axis_angle_to_matrix(r))
    np.testing.assert_allclose(G.axis_angle_to_matrix(back), G.axis_angle_to_matrix(r), atol=1e-6)


def test_torch_and_numpy_agree():
    r = random_rotvecs(20, seed=5)
    np.testing.assert_allclose(
        G.axis_angle_to_rot6d(torch.from_numpy(r)).numpy(), G.axis_angle_to_rot6d(r), atol=1e-12
    )


def test_pose10_round_trips():
    rng = np.random.default_rng(6)
    T = G.pose_to_matrix(rng.normal(size=(10, 3)), random_rotvecs(10, seed=6))
    grip = rng.uniform(0, 0.08, size=(10, 1))
    T2, grip2 = G.pose10_to_matrix(G.matrix_to_pose10(T, grip))
    np.testing.assert_allclose(T2, T, atol=1e-10)
    np.testing.assert_array_equal(grip2, grip)


def test_relative_pose_of_the_reference_is_identity_and_inverts():
    rng = np.random.default_rng(7)
    T = G.pose_to_matrix(rng.normal(size=(8, 3)), random_rotvecs(8, seed=7))
    ref = T[-1]
    rel = G.relative_transform(T, ref)
    np.testing.assert_allclose(rel[-1], np.eye(4), atol=1e-10)
    np.testing.assert_allclose(G.absolute_transform(rel, ref), T, atol=1e-10)
    np.testing.assert_allclose(
        G.invert_transform(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-10
    )

import numpy as np
import torch

from texpose.geometry import (T_CV2GL, T_cam_cv_to_blender_world, T_m2c_to_bop, bop_to_T_m2c, invert_T, make_T,
                              perturb_pose, random_rotations, rotation_error_deg, transform_points)
from texpose.geometry import rotations as rot


def test_make_split_invert(rng):
    R = random_rotations(rng, 1)[0]
    T = make_T(R, [1.0, 2.0, 3.0])
    assert np.allclose(invert_T(T) @ T, np.eye(4))
    p = rng.normal(size=(5, 3))
    assert np.allclose(transform_points(invert_T(T), transform_points(T, p)), p)


def test_bop_roundtrip_row_major():
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    T = bop_to_T_m2c(R.reshape(-1).tolist(), [10, 20, 30])
    assert np.allclose(T[:3, :3], R) and np.allclose(T[:3, 3], [10, 20, 30])
    Rl, tl = T_m2c_to_bop(T)
    assert Rl == R.reshape(-1).tolist() and tl == [10.0, 20.0, 30.0]


def test_cv2gl_camera_looks_down_minus_z():
    T_m2c = make_T(np.eye(3), [0, 0, 500.0])  # object 500 mm in front of the camera
    M = T_cam_cv_to_blender_world(T_m2c)
    # Blender camera looks along its local -z: in the world that must point at the object (+z of cv cam)
    look = M[:3, :3] @ np.array([0, 0, -1.0])
    cam_pos = M[:3, 3]
    assert np.allclose(cam_pos, [0, 0, -500]) and np.allclose(look, [0, 0, 1])
    assert np.allclose(T_CV2GL @ T_CV2GL, np.eye(4))


def test_conversions_roundtrip(rng):
    R = random_rotations(rng, 20)
    assert np.allclose(rot.axis_angle_to_matrix(rot.matrix_to_axis_angle(R)), R, atol=1e-10)
    q = rot.matrix_to_quaternion(R)
    assert np.all(q[:, 0] >= 0) and np.allclose(np.linalg.norm(q, axis=1), 1)
    assert np.allclose(rot.quaternion_to_matrix(q), R, atol=1e-10)
    # known quaternion: 90 deg about z, (w, x, y, z)
    Rz = rot.quaternion_to_matrix(np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]))
    assert np.allclose(Rz, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_rot6d_roundtrip_and_gram_schmidt(rng):
    R = torch.from_numpy(random_rotations(rng, 10))
    assert torch.allclose(rot.rot6d_to_matrix(rot.matrix_to_rot6d(R)), R, atol=1e-10)
    noisy = rot.matrix_to_rot6d(R) + 0.05 * torch.randn(10, 6, generator=torch.Generator().manual_seed(0), dtype=R.dtype)
    Rn = rot.rot6d_to_matrix(noisy)
    eye = torch.eye(3, dtype=R.dtype).expand(10, 3, 3)
    assert torch.allclose(Rn @ Rn.transpose(1, 2), eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(Rn), torch.ones(10, dtype=R.dtype))


def test_allocentric_roundtrip_and_centre_identity(rng):
    R = random_rotations(rng, 8)
    t = np.c_[rng.uniform(-200, 200, (8, 2)), rng.uniform(400, 1200, 8)]
    allo = rot.egocentric_to_allocentric(R, t)
    assert np.allclose(rot.allocentric_to_egocentric(allo, t), R, atol=1e-10)
    # an object on the optical axis looks the same either way
    assert np.allclose(rot.egocentric_to_allocentric(R[:1], np.array([[0, 0, 800.0]])), R[:1])
    # torch version agrees
    Rt = rot.allocentric_to_egocentric_torch(torch.from_numpy(allo), torch.from_numpy(t))
    assert np.allclose(Rt.numpy(), R, atol=1e-9)
    # allocentric: the ray through t maps to +z
    C = rot._allo_correction(t)
    ray = t / np.linalg.norm(t, axis=1, keepdims=True)
    assert np.allclose(np.einsum("nij,j->ni", C, [0, 0, 1.0]), ray)


def test_perturb_pose_exact_magnitudes(rng):
    T = make_T(random_rotations(rng, 1)[0], [30, -20, 900.0])
    for _ in range(20):
        Tp = perturb_pose(T, rng, rot_deg=5, lateral_mm=5, depth_frac=0.02, exact=True)
        assert abs(rotation_error_deg(Tp[:3, :3], T[:3, :3]) - 5) < 1e-6
        assert abs(np.linalg.norm(Tp[:2, 3] - T[:2, 3]) - 5) < 1e-9
        assert abs(abs(Tp[2, 3] / T[2, 3] - 1) - 0.02) < 1e-12
    # random mode: statistics roughly as asked
    errs = [rotation_error_deg(perturb_pose(T, rng, 5, 5, 0.02)[:3, :3], T[:3, :3]) for _ in range(400)]
    assert 3.0 < np.mean(errs) < 5.0  # E|N(0, 5)| = 3.99


def test_is_rotation_rejects():
    assert rot.is_rotation(np.eye(3))
    assert not rot.is_rotation(np.diag([1, 1, -1.0]))
    assert not rot.is_rotation(np.eye(3) * 2)
    assert rot.is_rotation(rot.project_to_so3(np.eye(3) + 0.01))

"""Symmetry-aware xyz targets: symmetry-equivalent GT poses give the same labels."""
import numpy as np
import trimesh

from texpose.data.bop import ModelInfo
from texpose.eval.pose_metrics import adi_error
from texpose.geometry.symmetry import symmetry_transforms
from texpose.geometry.conventions import make_T
from texpose.geometry.mesh import Mesh
from texpose.geometry.raycast import MeshRaycaster
from texpose.geometry.rotations import axis_angle_to_matrix, egocentric_to_allocentric, rotation_error_deg
from texpose.pose.crops import closest_symmetry, input_and_output_crops, symmetric_equivalent, xyz_targets
from texpose.pose.objects import ObjectModel
from texpose.pose.pnp import pose_from_maps
from texpose.pose.synth import projected_bbox

from .conftest import TINY_K


def _mesh(tm):
    return Mesh(np.asarray(tm.vertices, float), np.asarray(tm.faces), np.asarray(tm.vertex_normals, float))


def _flip_z():
    return make_T(axis_angle_to_matrix(np.array([0, 0, np.pi])), np.zeros(3))


def test_discrete_symmetry_gives_identical_targets():
    """A box (60 x 40 x 30, symmetric under 180 deg about z): the GT pose and its symmetric
    twin produce the same xyz target map and the same canonical pose."""
    mesh = _mesh(trimesh.creation.box((60.0, 40.0, 30.0)))
    info = ModelInfo(1, mesh.diameter, mesh.bbox_min, mesh.extent, symmetries_discrete=[_flip_z()])
    ob = ObjectModel.from_mesh(1, mesh, info)
    assert ob.syms is not None and len(ob.syms) == 2
    caster = MeshRaycaster(mesh)
    rng = np.random.default_rng(0)
    for _ in range(5):
        R = axis_angle_to_matrix(rng.normal(size=3))
        T = make_T(R, np.array([10.0, -5.0, 400.0]))
        T2 = T @ _flip_z()
        _, c_out = input_and_output_crops(projected_bbox(mesh, T, TINY_K), 64)
        h1, x1 = xyz_targets(caster, T, TINY_K, c_out, ob.nocs, ob.syms)
        h2, x2 = xyz_targets(caster, T2, TINY_K, c_out, ob.nocs, ob.syms)
        assert np.array_equal(h1, h2)
        assert np.abs(x1 - x2).max() < 1e-6
        Ta, _ = symmetric_equivalent(T, ob.syms)
        Tb, _ = symmetric_equivalent(T2, ob.syms)
        assert np.abs(Ta[:3, :3] - Tb[:3, :3]).max() < 1e-9
        # the canonical pose is the equivalent with allocentric rotation closest to identity
        ang = [rotation_error_deg(egocentric_to_allocentric((T @ S)[:3, :3], T[:3, 3]), np.eye(3))
               for S in ob.syms]
        assert np.isclose(rotation_error_deg(egocentric_to_allocentric(Ta[:3, :3], T[:3, 3]), np.eye(3)),
                          min(ang))
        # PnP on the symmetric targets recovers an equivalent pose: ADD-S ~ 0
        r = pose_from_maps(x1, h1.astype(float), c_out, TINY_K, ob.nocs)
        assert adi_error(r.T_m2c, T, mesh.vertices)[0] < 0.01 * mesh.diameter


def test_continuous_symmetry_targets_do_not_depend_on_the_spin():
    """A cylinder spun about its axis: the targets stay the same (up to the discretisation)."""
    tm = trimesh.creation.cylinder(radius=30.0, height=60.0, sections=64)
    mesh = _mesh(tm)
    info = ModelInfo(1, mesh.diameter, mesh.bbox_min, mesh.extent,
                     symmetries_continuous=[(np.array([0.0, 0, 1]), np.zeros(3))])
    ob = ObjectModel.from_mesh(1, mesh, info)
    caster = MeshRaycaster(mesh)
    R = axis_angle_to_matrix(np.array([1.0, 0.3, 0.0]))
    T = make_T(R, np.array([0.0, 0.0, 450.0]))
    _, c_out = input_and_output_crops(projected_bbox(mesh, T, TINY_K), 64)
    h0, x0 = xyz_targets(caster, T, TINY_K, c_out, ob.nocs, ob.syms)
    _, xraw = xyz_targets(caster, T @ make_T(axis_angle_to_matrix(np.array([0, 0, 1.3])), np.zeros(3)),
                          TINY_K, c_out, ob.nocs, None)
    for spin in (0.7, 2.0, 4.5):
        Ts = T @ make_T(axis_angle_to_matrix(np.array([0, 0, spin])), np.zeros(3))
        h, x = xyz_targets(caster, Ts, TINY_K, c_out, ob.nocs, ob.syms)
        both = h & h0
        step = 2 * np.pi / (len(ob.syms))  # one discretisation step of the spin
        # a point at radius 30 mm moves by <= 30 * step in NOCS units of the box diagonal
        assert np.abs(x[both] - x0[both]).max() < 30 * step / ob.nocs.diag + 1e-6
    # without symmetry handling the same spin changes the targets a lot
    assert np.abs(xraw[h0] - x0[h0]).max() > 0.2


def test_closest_symmetry_identity_for_asymmetric():
    T = make_T(np.eye(3), np.array([0, 0, 500.0]))
    assert np.array_equal(closest_symmetry(T, None), np.eye(4))
    syms = symmetry_transforms([_flip_z()], [], 100.0)
    assert np.allclose(closest_symmetry(T, syms), np.eye(4))

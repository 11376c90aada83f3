"""Every coordinate convention of texpose, in one place.

- Camera frame: OpenCV (x right, y down, z forward).
- Pixels: integer (u, v) are pixel *centres* (OpenCV, BOP). The continuous image
  spans [-0.5, W - 0.5] x [-0.5, H - 0.5].
- Poses: ``T_m2c`` maps model coordinates to camera coordinates, 4x4 float64.
- Units: millimetres inside geometry/, data/ and eval/ (BOP on disk is mm too);
  the neural field rescales at its own boundary (see texpose.texture).
- BOP stores ``cam_R_m2c`` as 9 row-major floats and ``cam_t_m2c`` in mm.
- Blender / OpenGL camera: x right, y up, z backward. ``T_cv2gl`` flips y and z.
  Blender's pixel i spans [i, i + 1] with y up; OpenCV's pixel i is centred at i
  with y down (see :func:`blender_camera_from_K`).
- Exported models: BOP's model frame in mm, +z up (the LM/BOP objects stand on their +z; the renders'
  "upper" views look down it). glTF is metres with +Y up: ``T_GLTF_FROM_BOP`` is the node matrix of our
  GLBs ((x, y, z) mm -> (x, z, -y) / 1000 m), and Blender's glTF importer, turning +Y up into its +Z
  up, shows the BOP coordinates / 1000. USD states its units and axis instead (metersPerUnit 0.001,
  upAxis Z) and keeps the coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MM_PER_M = 1000.0

#: OpenCV camera frame -> OpenGL/Blender camera frame (and back: it is its own inverse).
T_CV2GL = np.diag([1.0, -1.0, -1.0, 1.0])

#: BOP model frame (mm, +z up) -> glTF scene (m, +Y up): a rotation by -90 deg about x, then mm -> m.
T_GLTF_FROM_BOP = np.array([[1.0, 0.0, 0.0, 0.0],
                            [0.0, 0.0, 1.0, 0.0],
                            [0.0, -1.0, 0.0, 0.0],
                            [0.0, 0.0, 0.0, MM_PER_M]]) / MM_PER_M


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build a 4x4 rigid transform from R (3, 3) and t (3,) or (3, 1)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64).reshape(3, 3)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def split_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 4, 4) -> R (..., 3, 3), t (..., 3)."""
    T = np.asarray(T)
    return T[..., :3, :3], T[..., :3, 3]


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4) without a general matrix inverse."""
    R, t = split_T(T)
    Ti = np.zeros_like(np.asarray(T, dtype=np.float64))
    Rt = np.swapaxes(R, -1, -2)
    Ti[..., :3, :3] = Rt
    Ti[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    Ti[..., 3, 3] = 1.0
    return Ti


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply T (4, 4) to points (N, 3)."""
    R, t = split_T(T)
    return np.asarray(pts) @ R.T + t


def bop_to_T_m2c(cam_R_m2c, cam_t_m2c) -> np.ndarray:
    """BOP record (9 row-major floats, 3 floats in mm) -> T_m2c (4, 4) in mm."""
    return make_T(np.asarray(cam_R_m2c, dtype=np.float64).reshape(3, 3), cam_t_m2c)


def T_m2c_to_bop(T_m2c: np.ndarray) -> tuple[list[float], list[float]]:
    """T_m2c (4, 4, mm) -> (cam_R_m2c row-major list of 9, cam_t_m2c list of 3 in mm)."""
    R, t = split_T(T_m2c)
    return [float(x) for x in R.reshape(-1)], [float(x) for x in t.reshape(-1)]


def T_cam_cv_to_blender_world(T_m2c: np.ndarray) -> np.ndarray:
    """Blender camera object's matrix_world when the object sits at the origin.

    The model is placed at identity in the world; the OpenCV camera is at
    ``T_c2m = inv(T_m2c)``; Blender's camera looks down its -z with y up, so its
    world matrix is ``T_c2m @ T_CV2GL``. Units are those of ``T_m2c``.
    """
    return invert_T(T_m2c) @ T_CV2GL


@dataclass(frozen=True)
class BlenderCamera:
    """Blender camera parameters that reproduce an OpenCV ``cam_K`` exactly.

    sensor_fit is HORIZONTAL, so shifts are in units of the sensor width (which
    Blender compares against the larger of width*aspect_x, height*aspect_y: see
    :func:`blender_camera_from_K`).
    """

    lens_mm: float
    sensor_width_mm: float
    shift_x: float
    shift_y: float
    pixel_aspect_x: float
    pixel_aspect_y: float
    resolution_x: int
    resolution_y: int
    sensor_fit: str = "HORIZONTAL"


def blender_camera_from_K(cam_K: np.ndarray, width: int, height: int,
                          sensor_width_mm: float = 36.0) -> BlenderCamera:
    """Derive Blender's lens, sensor shift and pixel aspect from OpenCV ``cam_K``.

    OpenCV pixel centre u sits at Blender continuous coordinate u + 0.5 (Blender
    pixel i spans [i, i + 1]); the principal point measured from the image centre
    is therefore ``cx + 0.5 - W / 2`` and Blender's y axis points up.
    fx != fy is handled by a non-square pixel aspect (Blender scales the
    y footprint of a pixel by aspect_y / aspect_x).
    """
    K = np.asarray(cam_K, dtype=np.float64).reshape(3, 3)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if abs(K[0, 1]) > 1e-9:
        raise ValueError(f"cam_K has skew {K[0, 1]}: Blender cameras cannot represent it")
    # Pixel aspect: pixel height / width in world units = fx / fy.
    if fx >= fy:
        ax, ay = 1.0, fx / fy
    else:
        ax, ay = fy / fx, 1.0
    # With HORIZONTAL fit the sensor width spans W pixels of width ax (in aspect units):
    # Blender uses the wider of W*ax and H*ay as the fitted dimension unless fit is
    # forced; HORIZONTAL forces the width. Focal length in pixels of width: fx.
    lens = fx * sensor_width_mm / width
    # Shifts are in units of the fitted (horizontal) sensor size, i.e. of W*ax "aspect px".
    shift_x = (width / 2.0 - (cx + 0.5)) / width
    shift_y = ((cy + 0.5) - height / 2.0) * (ay / ax) / width
    return BlenderCamera(lens_mm=float(lens), sensor_width_mm=float(sensor_width_mm),
                         shift_x=float(shift_x), shift_y=float(shift_y),
                         pixel_aspect_x=float(ax), pixel_aspect_y=float(ay),
                         resolution_x=int(width), resolution_y=int(height))

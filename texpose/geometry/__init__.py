"""Conventions, SE(3), cameras and crops, meshes and ray casting (units: mm)."""
from .camera import ZoomCrop, backproject, crop_from_bbox, make_K, pixel_rays, project, project_model
from .conventions import (MM_PER_M, T_CV2GL, BlenderCamera, T_cam_cv_to_blender_world, T_m2c_to_bop,
                          blender_camera_from_K, bop_to_T_m2c, invert_T, make_T, split_T, transform_points)
from .mesh import Mesh, MeshError, load_mesh, model_diameter, nocs_from_points, sample_texture
from .raycast import GBuffer, MeshRaycaster, SceneRaycast, raycast_scene
from .rotations import (allocentric_to_egocentric, egocentric_to_allocentric, is_rotation, matrix_to_rot6d,
                        perturb_pose, random_rotation_by_angle, random_rotations, rot6d_to_matrix,
                        rotation_error_deg)
from .symmetry import symmetry_transforms

"""BOP datasets, results CSV, image and JSON I/O (atomic writes, clear errors)."""
from .bop import (BopDataset, BopScene, CameraInfo, GTInfo, GTPose, ModelInfo, SceneCamera, Target,
                  read_camera, read_models_info, read_scene_camera, read_scene_gt, read_scene_gt_info,
                  read_targets, write_camera, write_models_info, write_scene_camera, write_scene_gt,
                  write_scene_gt_info, model_info_record)
from .io import (DataError, atomic_path, read_exr, read_image, read_json, read_mask, read_rgb, write_depth, write_exr,
                 write_image, write_json, write_text)
from .results import PoseEstimate, read_results, write_results

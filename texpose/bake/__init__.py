"""Baking: clean, unwrap (xatlas), texel rasterisation, field query, seam fill, export."""
from .bake import (BakeConfig, BakedTexture, BakeError, BakeResult, Coverage, RadianceQuery, bake_field,
                   bake_texture, export_baked, query_field)
from .clean import CleanMesh, MeshCleanError, clean_mesh, split_sharp_edges
from .export import (TexturedMesh, export_bop_ply, export_glb, export_obj, export_texture,
                     export_vertex_color_ply, model_info_for, write_model_info)
from .fill import fill_atlas, nearest_fill, push_pull
from .query import NormalViewQuery, ViewAveragedQuery, ViewQuery
from .raster import TexelSamples, rasterise_atlas, rasterise_uv
from .unwrap import UnwrapConfig, UnwrapError, UVAtlas, unwrap
from .views import (TrainingView, ViewCoverage, coverage_from_views, resolution_from_views,
                    texels_per_mm_from_views)

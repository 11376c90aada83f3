"""USD export of a baked mesh (usd-core's ``pxr``): ``obj_NNNNNN.usda`` beside its PNG, and a packaged
``obj_NNNNNN.usdz`` (the layer and the texture in one file) for Isaac Sim, Omniverse and Blender.

USD states units and axes instead of converting coordinates: the points stay in the BOP model frame in
mm with ``metersPerUnit = 0.001`` and ``upAxis = Z`` (BOP's objects stand on their +z), so importers
scale to their own units. One ``Mesh`` prim (triangles, right-handed, no subdivision) with per-vertex
normals and ``primvars:st``, bound to a ``UsdPreviewSurface`` (roughness 1, metallic 0) whose diffuse
colour is a ``UsdUVTexture`` of the PNG (sRGB) read through a ``UsdPrimvarReader_float2`` of ``st``.
UVs are USD's convention as ours (v = 0 at the bottom row). Writes are atomic.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..data.io import atomic_path

METERS_PER_UNIT = 0.001


def _stage(tm, prim_name: str, texture_name: str):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, METERS_PER_UNIT)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    root = UsdGeom.Xform.Define(stage, f"/{prim_name}")
    stage.SetDefaultPrim(root.GetPrim())
    V = np.ascontiguousarray(tm.vertices, dtype=np.float32)
    F = np.ascontiguousarray(tm.faces, dtype=np.int32)
    mesh = UsdGeom.Mesh.Define(stage, f"/{prim_name}/mesh")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(V))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(F), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(F.reshape(-1)))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(tm.normals, dtype=np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr([Gf.Vec3f(*map(float, V.min(0))), Gf.Vec3f(*map(float, V.max(0)))])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(tm.uv, dtype=np.float32)))

    mat = UsdShade.Material.Define(stage, f"/{prim_name}/Looks/baked")
    surf = UsdShade.Shader.Define(stage, f"/{prim_name}/Looks/baked/surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    surf.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    reader = UsdShade.Shader.Define(stage, f"/{prim_name}/Looks/baked/st_reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    tex = UsdShade.Shader.Define(stage, f"/{prim_name}/Looks/baked/texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./{texture_name}")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    return stage


def export_usd(tm, usda: str | Path, texture_name: str, usdz: str | Path | None = None) -> list[Path]:
    """``usda`` (a text layer referring to ``texture_name``, a PNG beside it that the caller writes) and,
    if given, ``usdz`` (the layer and the PNG packaged). The PNG must exist before the usdz is made."""
    from pxr import Sdf, UsdUtils

    usda = Path(usda)
    stage = _stage(tm, usda.stem, texture_name)
    with atomic_path(usda) as tmp:  # the mode of every other output (0666 less the umask), a full disk named
        if not stage.GetRootLayer().Export(str(tmp)):
            raise RuntimeError(f"{usda}: usd-core could not write the layer")
    out = [usda]
    if usdz is not None:
        usdz = Path(usdz)
        if not (usda.parent / texture_name).is_file():
            raise FileNotFoundError(f"{usda.parent / texture_name}: the texture of {usda.name} is missing")
        with atomic_path(usdz) as tmpz:
            tmpz.unlink()  # usd-core makes the package itself
            if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(usda)), str(tmpz)):
                raise RuntimeError(f"{usdz}: usd-core could not package {usda}")
        out.append(usdz)
    return out

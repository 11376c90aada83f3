"""Intel Open Image Denoise, called directly through ctypes from the library inside the bpy wheel.

Cycles' own OIDN (``render.denoise: cycles``) builds a denoiser and prefilters its guide passes for every
frame: 8 spp + denoising took 5.0 s per 640 x 480 frame here against 1.0 s without. A worker keeps one
:class:`Denoiser` (one OIDN device, one filter per image size) for all its frames and denoises the beauty
pass only, guided by Cycles' first-hit albedo and normal passes (``Denoising Albedo`` / ``Denoising
Normal``), which are taken as clean (``cleanAux``): with pixel-centre samples they carry no anti-aliasing
noise. The label passes are never touched, nor are the pixels that hit nothing where the background is
composited later (a transparent film: :func:`extend_surfaces`). Measured on 2 cores (640 x 480 / 128 x
128): quality ``fast`` 0.29 / 0.016 s, ``balanced`` 0.57 / 0.03 s, ``high`` 1.44 / 0.08 s.

OIDN's C API (oidn.h, 2.x): devices, buffers, filters; images are set from buffers so the same code runs
on a CUDA device (``--device cuda``), where host pointers would not do.
"""
from __future__ import annotations

import ctypes
import glob
from pathlib import Path

import numpy as np

QUALITY = {"fast": 4, "balanced": 5, "high": 6}  # OIDN_QUALITY_*
_DEVICE = {"cpu": 1, "cuda": 3, "optix": 3}       # OIDN_DEVICE_TYPE_CPU / _CUDA
_FLOAT3 = 3                                       # OIDN_FORMAT_FLOAT3
_vp, _cp, _sz = ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t


class DenoiserError(RuntimeError):
    pass


def library_path() -> Path:
    """OIDN's shared library shipped in the bpy wheel (``bpy/lib``)."""
    import bpy

    # the module is bpy/5.0/scripts/modules/bpy/__init__.py; the wheel's libraries sit in bpy/lib
    here = Path(bpy.__file__).resolve()
    for lib in [d / "lib" for d in here.parents[:6]]:
        for pat in ("libOpenImageDenoise.so.*", "libOpenImageDenoise*.dylib", "OpenImageDenoise.dll"):
            hits = sorted(p for p in glob.glob(str(lib / pat)) if "_core" not in p and "_device" not in p)
            if hits:
                return Path(hits[0])
    raise DenoiserError(f"no OpenImageDenoise library beside {here}: this bpy build has no OIDN; "
                        "use render.denoise: none (or cycles)")


def _load(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    sig = {"oidnNewDevice": (_vp, [ctypes.c_int]), "oidnCommitDevice": (None, [_vp]),
           "oidnSetDeviceInt": (None, [_vp, _cp, ctypes.c_int]),
           "oidnGetDeviceError": (ctypes.c_int, [_vp, ctypes.POINTER(_cp)]),
           "oidnReleaseDevice": (None, [_vp]),
           "oidnNewBuffer": (_vp, [_vp, _sz]), "oidnReleaseBuffer": (None, [_vp]),
           "oidnWriteBuffer": (None, [_vp, _sz, _sz, _vp]), "oidnReadBuffer": (None, [_vp, _sz, _sz, _vp]),
           "oidnNewFilter": (_vp, [_vp, _cp]), "oidnReleaseFilter": (None, [_vp]),
           "oidnSetFilterImage": (None, [_vp, _cp, _vp, ctypes.c_int, _sz, _sz, _sz, _sz, _sz]),
           "oidnSetFilterBool": (None, [_vp, _cp, ctypes.c_bool]),
           "oidnSetFilterInt": (None, [_vp, _cp, ctypes.c_int]),
           "oidnCommitFilter": (None, [_vp]), "oidnExecuteFilter": (None, [_vp])}
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


def fill_nearest(outside: np.ndarray, *images: np.ndarray) -> list[np.ndarray]:
    """Each (H, W, C) image with the pixels of ``outside`` (H, W) bool replaced by the nearest pixel not in it."""
    from scipy import ndimage

    iy, ix = ndimage.distance_transform_edt(outside, return_distances=False, return_indices=True)
    return [im[iy, ix] for im in images]


def extend_surfaces(outside: np.ndarray, color: np.ndarray, albedo: np.ndarray, normal: np.ndarray,
                    sigma: float = 6.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The denoiser's inputs with the surfaces continued over ``outside`` (H, W) bool (the exact background).

    The filter then sees no edge at the point-sampled silhouettes (it was trained on anti-aliased ones) and
    blends no background into the surfaces' edge pixels. The guides take their nearest surface pixel; the
    colour takes the surfaces' local mean (a Gaussian of ``sigma`` px normalised by the surfaces' share):
    copies of the edge pixels' noise would look like structure to the filter, which then keeps it (on a
    synthetic disc: edge error 0.017 against 0.052 with copies and 0.043 for the whole image filtered)."""
    import cv2

    fg = (~outside).astype(np.float32)
    num = cv2.GaussianBlur(np.ascontiguousarray(color[..., :3], np.float32) * fg[..., None], (0, 0), sigma)
    den = cv2.GaussianBlur(fg, (0, 0), sigma)
    mean = num / np.maximum(den, 1e-6)[..., None]
    mean = fill_nearest(outside & (den < 0.1), mean)[0]  # far from every surface: the nearest supported mean
    albedo, normal = fill_nearest(outside, albedo, normal)
    return np.where(outside[..., None], mean, color[..., :3]), albedo, normal


class Denoiser:
    """One OIDN device and ``RT`` filter, reused for every frame of a worker.

    ``denoise(color, albedo, normal)``: (H, W, 3) float32 linear HDR colour, first-hit albedo and normals
    -> the denoised colour (H, W, 3) float32.
    """

    def __init__(self, quality: str = "fast", threads: int = 0, device: str = "cpu"):
        if quality not in QUALITY:
            raise DenoiserError(f"denoise quality {quality!r} not in {tuple(QUALITY)}")
        self.lib = _load(library_path())
        self.quality = quality
        self.dev = self.lib.oidnNewDevice(_DEVICE.get(device, 1))
        if not self.dev and device != "cpu":  # no CUDA device in this OIDN: the CPU one
            self.dev = self.lib.oidnNewDevice(_DEVICE["cpu"])
        if not self.dev:
            raise DenoiserError("OIDN: no device")
        if threads:
            self.lib.oidnSetDeviceInt(self.dev, b"numThreads", int(threads))
        self.lib.oidnCommitDevice(self.dev)
        self._check("device")
        self._size: tuple[int, int] | None = None
        self._filter = None
        self._bufs: dict[bytes, int] = {}

    def _check(self, what: str) -> None:
        msg = _cp()
        if self.lib.oidnGetDeviceError(self.dev, ctypes.byref(msg)):
            raise DenoiserError(f"OIDN {what}: {(msg.value or b'').decode(errors='replace')}")

    def _setup(self, H: int, W: int) -> None:
        self._free()
        n = H * W * 12
        self._bufs = {k: self.lib.oidnNewBuffer(self.dev, n) for k in (b"color", b"albedo", b"normal", b"output")}
        f = self._filter = self.lib.oidnNewFilter(self.dev, b"RT")
        for k, b in self._bufs.items():
            self.lib.oidnSetFilterImage(f, k, b, _FLOAT3, W, H, 0, 0, 0)
        self.lib.oidnSetFilterBool(f, b"hdr", True)
        self.lib.oidnSetFilterBool(f, b"cleanAux", True)
        self.lib.oidnSetFilterInt(f, b"quality", QUALITY[self.quality])
        self.lib.oidnCommitFilter(f)
        self._check("filter")
        self._size = (H, W)

    def denoise(self, color: np.ndarray, albedo: np.ndarray, normal: np.ndarray,
                exact: np.ndarray | None = None) -> np.ndarray:
        """``exact`` (H, W) bool: pixels whose colour is already exact (the world seen through the pixel
        centre); they keep it, and the filter sees the surfaces continued over them (:func:`extend_surfaces`)."""
        H, W = color.shape[:2]
        if self._size != (H, W):
            self._setup(H, W)
        split = exact is not None and exact.any() and not exact.all()
        if split:
            keep = color.copy()
            color, albedo, normal = extend_surfaces(exact, color, albedo, normal)
        n = H * W * 12
        for k, a in ((b"color", color), (b"albedo", albedo), (b"normal", normal)):
            a = np.ascontiguousarray(a[..., :3], dtype=np.float32)
            self.lib.oidnWriteBuffer(self._bufs[k], 0, n, a.ctypes.data)
        self.lib.oidnExecuteFilter(self._filter)
        self._check("execute")
        out = np.empty((H, W, 3), np.float32)
        self.lib.oidnReadBuffer(self._bufs[b"output"], 0, n, out.ctypes.data)
        if split:
            out[exact] = keep[exact][..., :3]
        return out

    def _free(self) -> None:
        if self._filter:
            self.lib.oidnReleaseFilter(self._filter)
        for b in self._bufs.values():
            self.lib.oidnReleaseBuffer(b)
        self._filter, self._bufs, self._size = None, {}, None

    def close(self) -> None:
        self._free()
        if self.dev:
            self.lib.oidnReleaseDevice(self.dev)
            self.dev = None

"""Offscreen pictures of the world as PNG bytes (MuJoCo's renderer; OSMesa or EGL headless).

`MUJOCO_GL` must be chosen before MuJoCo creates a context; `ensure_headless_gl()` picks
OSMesa (Debian libosmesa6) unless the caller set something else.  PNG encoding is done
here with zlib, so no imaging library is needed.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from .world import GROUP_BOX, GROUP_MARKERS

MAX_SIZE = (1600, 1000)  # the world's offscreen buffer (paper.xml <global offwidth/offheight>)


def ensure_headless_gl() -> str:
    """Choose OSMesa unless MUJOCO_GL says otherwise.  MuJoCo binds its GL backend when it
    is first imported; if that happened before MUJOCO_GL was set (another module imported
    mujoco first), the renderer is pointed at MuJoCo's own OSMesa context class here."""
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    backend = os.environ["MUJOCO_GL"]
    if backend == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        from mujoco.rendering.classic import gl_context

        current = getattr(gl_context, "GLContext", None)
        if current is None or not current.__module__.startswith("mujoco.osmesa"):
            from mujoco.osmesa import GLContext

            gl_context.GLContext = GLContext
    return backend


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an (h, w, 3) uint8 image."""
    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (h, w, 3) image, got shape {img.shape}")
    h, w, _ = img.shape
    raw = np.zeros((h, 1 + 3 * w), dtype=np.uint8)  # filter byte 0 (None) per row
    raw[:, 1:] = img.reshape(h, 3 * w)

    def chunk(tag: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + chunk(b"IEND", b""))


def png_size(png: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's header; ValueError if it is not a PNG."""
    if len(png) < 24 or png[:8] != b"\x89PNG\r\n\x1a\n" or png[12:16] != b"IHDR":
        raise ValueError("not a PNG")
    return struct.unpack(">II", png[16:24])


class Snapshotter:
    """One offscreen renderer for a model, reused for every picture (create it in the
    thread that will render: GL contexts belong to a thread)."""

    def __init__(self, model, width: int = 1280, height: int = 800):
        ensure_headless_gl()
        import mujoco

        self._mujoco = mujoco
        self.model = model
        self.width, self.height = self._check_size(width, height)
        self.renderer = mujoco.Renderer(model, height=self.height, width=self.width)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[GROUP_BOX] = 1
        self.option.geomgroup[GROUP_MARKERS] = 1
        self.option.sitegroup[:] = 0  # sites are for software, not for pictures

    def _check_size(self, width: int, height: int) -> tuple[int, int]:
        mw = min(MAX_SIZE[0], int(self.model.vis.global_.offwidth))
        mh = min(MAX_SIZE[1], int(self.model.vis.global_.offheight))
        if not (16 <= int(width) <= mw and 16 <= int(height) <= mh):
            raise ValueError(f"snapshot size must be within 16..{mw} x 16..{mh}, got {width} x {height}")
        return int(width), int(height)

    def cameras(self) -> list[str]:
        return [self.model.camera(i).name for i in range(self.model.ncam)]

    def render(self, data, camera: str = "overview", width: int | None = None,
               height: int | None = None) -> bytes:
        mujoco = self._mujoco
        w, h = self._check_size(width or self.width, height or self.height)
        if camera not in self.cameras():
            raise ValueError(f"unknown camera {camera!r}; known: {', '.join(self.cameras())}")
        if (w, h) != (self.width, self.height):
            self.renderer.close()
            self.width, self.height = w, h
            self.renderer = mujoco.Renderer(self.model, height=h, width=w)
        self.renderer.update_scene(data, camera=camera, scene_option=self.option)
        return encode_png(self.renderer.render())

    def close(self) -> None:
        self.renderer.close()

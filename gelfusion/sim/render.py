"""Headless OpenGL for MuJoCo: pick a working backend (EGL, then OSMesa) and render several cameras.

`mujoco.Renderer` fixes its backend from `MUJOCO_GL` when `mujoco` is first imported and opens one
GL context per renderer. We create the context ourselves instead, so the choice can be made at
run time (and fall back), and one context serves the wrist camera and both gel depth cameras.
"""

from __future__ import annotations

import contextlib
import os

import mujoco
import numpy as np

from gelfusion.errors import SimError

BACKENDS = ("egl", "osmesa")
_HINTS = {
    "egl": "libegl1 + libgl1 (Mesa or NVIDIA EGL)",
    "osmesa": "libosmesa6",
    "glfw": "a display (X11) and the glfw package",
}


def _context_class(backend: str):
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        raise SimError(
            f"MUJOCO_GL={backend!r} is not a backend gelfusion supports; use egl or osmesa"
        )
    return GLContext


def _preload_torch() -> None:
    """Load torch's and torchvision's native libraries before any GL context exists: loading
    them after one is open can abort the process in the allocator ("free(): invalid pointer";
    google-deepmind/mujoco#644, Farama-Foundation/Gymnasium#480)."""
    for name in ("torch", "torchvision"):
        with contextlib.suppress(ImportError):
            __import__(name)


def open_gl_context(width: int, height: int):
    """(context, backend name): MUJOCO_GL if set, else the first of egl, osmesa that works."""
    _preload_torch()
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    candidates = (requested,) if requested else BACKENDS
    errors = []
    for backend in candidates:
        try:
            ctx = _context_class(backend)(width, height)
            ctx.make_current()
            return ctx, backend
        except SimError:
            raise
        except Exception as err:  # noqa: BLE001 - any import/driver failure means "try the next one"
            msg = str(err).splitlines()[0] if str(err) else type(err).__name__
            errors.append(f"{backend} ({_HINTS.get(backend, '?')}): {msg}")
    raise SimError(
        "no headless OpenGL backend works: "
        + "; ".join(errors)
        + ". Install the missing libraries (see .ci/run) or set MUJOCO_GL"
    )


class MultiCameraRenderer:
    """One GL context and one scene rendering RGB or depth from any camera, at any size up to max."""

    def __init__(
        self, model: mujoco.MjModel, max_width: int, max_height: int, max_geom: int = 2000
    ):
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, max_width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, max_height)
        self.model = model
        self._ctx, self.backend = open_gl_context(max_width, max_height)
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._closed = False

    def _render(
        self, data, camera_id: int, option: mujoco.MjvOption, width: int, height: int, x: int = 0
    ):
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self.model, data, option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene
        )
        self._ctx.make_current()
        rect = mujoco.MjrRect(x, 0, width, height)
        mujoco.mjr_render(rect, self.scene, self.context)
        return rect

    def rgb(self, data, camera_id: int, option: mujoco.MjvOption, width: int, height: int):
        """uint8 (height, width, 3) image from a model camera."""
        rect = self._render(data, camera_id, option, width, height)
        out = np.empty((height, width, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(out, None, rect, self.context)
        return out[::-1]  # OpenGL rows start at the bottom

    def views(
        self, data, views: list[tuple[int, mujoco.MjvOption, int, int, str]]
    ) -> list[np.ndarray]:
        """Several cameras side by side in one framebuffer, read back once (one GL sync, not n).

        views: (camera_id, option, width, height, "rgb" | "depth"); returns the images in order,
        uint8 (h, w, 3) or float32 (h, w) metric depth, as `rgb` / `depth` do one at a time.
        """
        x = 0
        for cam, option, w, h, _ in views:
            self._render(data, cam, option, w, h, x)
            x += w
        H = max(v[3] for v in views)
        rgb = np.empty((H, x, 3), np.uint8) if any(v[4] == "rgb" for v in views) else None
        depth = np.empty((H, x), np.float32) if any(v[4] == "depth" for v in views) else None
        mujoco.mjr_readPixels(rgb, depth, mujoco.MjrRect(0, 0, x, H), self.context)
        out, x = [], 0
        for cam, _, w, h, kind in views:  # a view drawn at y = 0 fills the first h rows read
            if kind == "rgb":
                out.append(rgb[:h, x : x + w][::-1].copy())
            else:
                out.append(self._metric(depth[:h, x : x + w][::-1], cam))
            x += w
        return out

    def _metric(self, z_buffer: np.ndarray, camera_id: int) -> np.ndarray:
        """Reversed-Z depth buffer values -> metres along the camera axis."""
        extent = self.model.stat.extent
        near = np.float64(self.model.vis.map.znear * extent)
        far = np.float64(self.model.vis.map.zfar * extent)
        z = z_buffer.astype(np.float64)
        if self.model.cam_projection[camera_id] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            metric = far - z * (far - near)  # linear
        else:
            c = -(far + near) / (far - near)
            d = -(2.0 * far * near) / (far - near)
            metric = (-0.5 * d) / (z + (-0.5 * c - 0.5))
        return metric.astype(np.float32)

    def depth(self, data, camera_id: int, option: mujoco.MjvOption, width: int, height: int):
        """float32 (height, width) metric distance along the camera axis (ortho or perspective)."""
        rect = self._render(data, camera_id, option, width, height)
        raw = np.empty((height, width), dtype=np.float32)
        mujoco.mjr_readPixels(None, raw, rect, self.context)
        return self._metric(raw[::-1], camera_id)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            with self._ctx.as_current():
                self.context.free()
            self._ctx.free()
        except Exception:  # noqa: BLE001 - best effort at interpreter shutdown
            pass

    def __del__(self):
        self.close()

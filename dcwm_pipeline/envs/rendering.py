"""Headless MuJoCo rendering: pick EGL or OSMesa before mujoco is imported, explain failures in one line."""

from __future__ import annotations

import atexit
import ctypes.util
import os
import weakref
from typing import Any

import numpy as np

from dcwm_pipeline.errors import DcwmError

_MISSING_GL_HINT = (
    "install Mesa's EGL (apt-get install libegl1 libgl1-mesa-dri) or OSMesa (apt-get install libosmesa6) and set "
    "MUJOCO_GL=egl or MUJOCO_GL=osmesa"
)


def _library_present(name: str) -> bool:
    return ctypes.util.find_library(name) is not None


def configure_headless_gl() -> str:
    """Choose MUJOCO_GL (and PyOpenGL's platform) unless the user already did; returns the backend.

    EGL is preferred (fast, works with Mesa's software llvmpipe); OSMesa is the fallback. With a display
    and no preference, GLFW is left to mujoco. Must run before `mujoco` creates any GL context.
    """
    backend = os.environ.get("MUJOCO_GL")
    if not backend:
        if os.environ.get("DISPLAY"):
            return "glfw"
        backend = "egl" if _library_present("EGL") or not _library_present("OSMesa") else "osmesa"
        os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def check_gl_libraries(backend: str) -> None:
    """Raise a one-line DcwmError naming the Debian package when the chosen backend's library is absent."""
    needed = {"egl": ("EGL", "libegl1"), "osmesa": ("OSMesa", "libosmesa6")}.get(backend)
    if needed and not _library_present(needed[0]):
        raise DcwmError(
            f"MUJOCO_GL={backend} but lib{needed[0]} is missing: apt-get install {needed[1]} ({_MISSING_GL_HINT})"
        )


def _close_if_alive(ref: weakref.ref) -> None:
    renderer = ref()
    if renderer is not None:
        renderer.close()


class OffscreenRenderer:
    """Renders named cameras of one MuJoCo model at fixed sizes, fast settings, upright images.

    Multisampling, shadows and reflections are switched off: on software GL they cost ~8x in frame rate
    and add nothing a world model needs. `flip_cameras` lists cameras mounted upside down.
    """

    def __init__(self, model: Any, data: Any, flip_cameras: tuple[str, ...] = ()) -> None:
        self._model = model
        self._data = data
        self._flip = set(flip_cameras)
        self._renderers: dict[tuple[int, int], Any] = {}
        self.camera_names = tuple(model.camera(i).name for i in range(model.ncam))

    def _renderer(self, height: int, width: int) -> Any:
        key = (height, width)
        if key not in self._renderers:
            import mujoco

            backend = configure_headless_gl()
            check_gl_libraries(backend)
            self._model.vis.quality.offsamples = 0
            self._model.vis.global_.offwidth = max(self._model.vis.global_.offwidth, width)
            self._model.vis.global_.offheight = max(self._model.vis.global_.offheight, height)
            try:
                renderer = mujoco.Renderer(self._model, height, width)
            except Exception as exc:  # mujoco raises several types when no GL context can be made
                raise DcwmError(
                    f"cannot create a MuJoCo GL context with MUJOCO_GL={backend}: {exc} ({_MISSING_GL_HINT})"
                ) from None
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            if not self._renderers:
                # Contexts left to garbage collection at shutdown raise noisy EGL errors: free them first.
                atexit.register(_close_if_alive, weakref.ref(self))
            self._renderers[key] = renderer
        return self._renderers[key]

    def render(self, camera: str, size: int | tuple[int, int]) -> np.ndarray:
        """An upright uint8 RGB image [H, W, 3] from the named camera."""
        if camera not in self.camera_names:
            raise DcwmError(f"unknown camera {camera!r}; this environment has: {', '.join(self.camera_names)}")
        height, width = (size, size) if isinstance(size, int) else size
        renderer = self._renderer(height, width)
        renderer.update_scene(self._data, camera=camera)
        image = renderer.render()
        if camera in self._flip:
            image = image[::-1, ::-1]
        return np.ascontiguousarray(image)

    def close(self) -> None:
        """Free the GL contexts (safe to call more than once)."""
        for renderer in self._renderers.values():
            try:
                renderer.close()
            except Exception:  # the GL display was already torn down (e.g. by dm_control's atexit hook)
                if getattr(renderer, "_gl_context", None) is not None:
                    renderer._gl_context._context = None
                renderer._gl_context = renderer._mjr_context = None
        self._renderers.clear()

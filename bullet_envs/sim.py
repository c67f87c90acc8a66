"""A thin facade over one headless PyBullet client per env.

Each :class:`BulletSim` owns its own ``DIRECT`` physics client, so several envs can live
in one process (and in subprocess vector envs) without sharing state; ``close()`` frees
the client. Rendering uses the EGL plugin when it loads and ``renderer="egl"`` (or
``"auto"``) is asked for, else PyBullet's CPU TinyRenderer.
"""
from __future__ import annotations

import os
import pkgutil
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pybullet
from pybullet_utils import bullet_client

try:
    from bullet_envs.assets import ASSET_DIR
except ImportError:  # a source checkout shadowing a non-editable install: assets/ is beside us
    ASSET_DIR = Path(__file__).resolve().parent.parent / "assets"


def asset_path(relative: str) -> str:
    """Absolute path of ``assets/<relative>``; FileNotFoundError naming it if missing."""
    path = Path(ASSET_DIR) / relative
    if not path.is_file():
        raise FileNotFoundError(f"asset {relative!r} not found in {ASSET_DIR}")
    return str(path)

RENDERERS = ("auto", "tiny", "egl")


class BulletSim:
    """One PyBullet DIRECT client with a fixed physics timestep.

    PyBullet's EGL plugin crashes (segfault) when a second client of the same process loads
    it while the first is still alive, so ``renderer="auto"`` takes EGL only while no other
    live sim of this process holds it (else TinyRenderer), and ``"egl"`` refuses with an error
    in that case. On a CPU-only machine (Mesa llvmpipe) EGL is no faster than TinyRenderer
    for small images anyway.

    Args:
        timestep: physics step in seconds.
        substeps: physics steps per env step (``step()`` runs this many).
        gravity: z gravity in m/s^2.
        renderer: "tiny" (CPU TinyRenderer), "egl" (EGL plugin, error if it fails to load)
            or "auto" (EGL when it loads, else tiny).
    """

    _egl_holders = 0  # live sims of this process that hold the EGL plugin

    def __init__(self, timestep: float, substeps: int, gravity: float = -9.81,
                 renderer: str = "tiny"):
        if renderer not in RENDERERS:
            raise ValueError(f"unknown renderer {renderer!r}; choose one of {RENDERERS}")
        self.timestep = float(timestep)
        self.substeps = int(substeps)
        self.dt = self.timestep * self.substeps
        self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self.p = self.client  # call pybullet functions through this client
        self.p.setTimeStep(self.timestep)
        self.p.setGravity(0.0, 0.0, gravity)
        self._egl_plugin = None
        self.renderer = renderer
        self._closed = False
        if renderer == "egl" and BulletSim._egl_holders > 0:
            self.close()
            raise RuntimeError("another live BulletSim of this process holds the EGL plugin; "
                               "PyBullet crashes when two clients load it (use renderer='auto')")
        if renderer == "egl" or (renderer == "auto" and BulletSim._egl_holders == 0):
            self._egl_plugin = self._load_egl(required=renderer == "egl")
            if self._egl_plugin is not None:
                BulletSim._egl_holders += 1

    # ------------------------------------------------------------------ assets
    def load_urdf(self, relative: str, base_pos: Sequence[float] = (0, 0, 0),
                  base_orn: Sequence[float] = (0, 0, 0, 1), fixed: bool = False,
                  flags: int = 0, scaling: float = 1.0) -> int:
        """Load ``assets/<relative>`` and return its body id."""
        return self.p.loadURDF(asset_path(relative), basePosition=list(base_pos),
                               baseOrientation=list(base_orn), useFixedBase=fixed,
                               flags=flags, globalScaling=scaling)

    # ----------------------------------------------------------------- physics
    def step(self, n: Optional[int] = None) -> None:
        for _ in range(self.substeps if n is None else n):
            self.p.stepSimulation()

    # --------------------------------------------------------------- rendering
    def _load_egl(self, required: bool):
        try:
            egl = pkgutil.get_loader("eglRenderer")
            if egl is None:
                raise RuntimeError("eglRenderer module not found in pybullet")
            plugin = self.p.loadPlugin(egl.get_filename(), "_eglRendererPlugin")
            if plugin < 0:
                raise RuntimeError("pybullet could not load the EGL renderer plugin")
            return plugin
        except Exception as exc:  # pragma: no cover - depends on the machine's GL stack
            if required:
                raise RuntimeError(f"EGL rendering requested but unavailable: {exc}") from exc
            return None

    @property
    def uses_egl(self) -> bool:
        return self._egl_plugin is not None

    def render(self, width: int, height: int, view_matrix, projection_matrix,
               shadow: bool = False) -> np.ndarray:
        """Render an RGB uint8 image of shape (height, width, 3)."""
        renderer = (pybullet.ER_BULLET_HARDWARE_OPENGL if self.uses_egl
                    else pybullet.ER_TINY_RENDERER)
        _, _, rgba, _, _ = self.p.getCameraImage(
            int(width), int(height), viewMatrix=view_matrix,
            projectionMatrix=projection_matrix, renderer=renderer,
            shadow=int(shadow), flags=pybullet.ER_NO_SEGMENTATION_MASK)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(int(height), int(width), 4)
        return np.ascontiguousarray(rgba[:, :, :3])

    def orbit_camera(self, target: Sequence[float], distance: float, yaw: float,
                     pitch: float, fov: float, aspect: float, near: float = 0.05,
                     far: float = 20.0):
        """View and projection matrices of a camera orbiting ``target`` (degrees)."""
        view = self.p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(target), distance=distance, yaw=yaw, pitch=pitch,
            roll=0.0, upAxisIndex=2)
        proj = self.p.computeProjectionMatrixFOV(fov=fov, aspect=aspect, nearVal=near,
                                                 farVal=far)
        return view, proj

    # ---------------------------------------------------------------- lifetime
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._egl_plugin is not None:
                BulletSim._egl_holders -= 1
                self.p.unloadPlugin(self._egl_plugin)
                self._egl_plugin = None
            self.p.disconnect()
        except pybullet.error:
            pass

    @property
    def closed(self) -> bool:
        return self._closed

    def __del__(self):  # best effort; envs call close() explicitly
        try:
            self.close()
        except Exception:
            pass

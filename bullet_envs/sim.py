"""A thin facade over one headless PyBullet client per env.

Each :class:`BulletSim` owns its own ``DIRECT`` physics client, so several envs can live
in one process (and in subprocess vector envs) without sharing state; ``close()`` frees
the client. Rendering uses the EGL plugin when it loads and ``renderer="egl"`` (or
``"auto"``) is asked for, else PyBullet's CPU TinyRenderer.

PyBullet hands a freed client id to the next client that connects, so a closed sim (or an
env holding one) must never touch PyBullet again: it would drive a newer sim's world.
:class:`BulletSim` and the envs (through :class:`SimEnvMixin`) raise instead, and refuse
to be copied or pickled, since a copy would share (and on deletion disconnect) the client.
"""
from __future__ import annotations

import pkgutil
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from bullet_envs.quiet import quiet_output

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
        with quiet_output():  # PyBullet prints connection details from C
            self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self.p = self.client  # call pybullet functions through this client
        self.p.setTimeStep(self.timestep)
        self.p.setGravity(0.0, 0.0, gravity)
        self._egl_plugin = None
        self._egl_rendered = False
        self.renderer = renderer
        self._closed = False
        if renderer == "egl" and BulletSim._egl_holders > 0:
            self.close()
            raise RuntimeError("another live BulletSim of this process holds the EGL plugin; "
                               "PyBullet crashes when two clients load it (use renderer='auto')")
        if renderer == "egl" or (renderer == "auto" and BulletSim._egl_holders == 0):
            with quiet_output():  # the EGL plugin reports its driver from C
                self._egl_plugin = self._load_egl(required=renderer == "egl")
            if self._egl_plugin is not None:
                BulletSim._egl_holders += 1

    # ------------------------------------------------------------------ assets
    def load_urdf(self, relative: str, base_pos: Sequence[float] = (0, 0, 0),
                  base_orn: Sequence[float] = (0, 0, 0, 1), fixed: bool = False,
                  flags: int = 0, scaling: float = 1.0) -> int:
        """Load ``assets/<relative>`` and return its body id."""
        self.check_open()
        return self.p.loadURDF(asset_path(relative), basePosition=list(base_pos),
                               baseOrientation=list(base_orn), useFixedBase=fixed,
                               flags=flags, globalScaling=scaling)

    # ----------------------------------------------------------------- physics
    def step(self, n: Optional[int] = None) -> None:
        self.check_open()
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
        self.check_open()
        renderer = (pybullet.ER_BULLET_HARDWARE_OPENGL if self.uses_egl
                    else pybullet.ER_TINY_RENDERER)
        kwargs = dict(viewMatrix=view_matrix, projectionMatrix=projection_matrix,
                      renderer=renderer, shadow=int(shadow),
                      flags=pybullet.ER_NO_SEGMENTATION_MASK)
        if self.uses_egl:
            # the EGL plugin reports its GL driver from C, on the second frame as well as the
            # first ("ven = Mesa/X.org"); silencing every EGL frame costs a few syscalls
            with quiet_output():
                _, _, rgba, _, _ = self.p.getCameraImage(int(width), int(height), **kwargs)
            self._egl_rendered = True
        else:
            _, _, rgba, _, _ = self.p.getCameraImage(int(width), int(height), **kwargs)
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
                with quiet_output():  # "Destroy EGL OpenGL window."
                    self.p.unloadPlugin(self._egl_plugin)
                self._egl_plugin = None
            self.p.disconnect()
        except pybullet.error:
            pass

    @property
    def closed(self) -> bool:
        return self._closed

    def check_open(self, owner: str = "this BulletSim") -> None:
        """RuntimeError if closed: the client id may belong to a newer sim by now."""
        if self._closed:
            raise RuntimeError(f"{owner} is closed (its PyBullet client is freed and its id "
                               f"may belong to a newer sim); make a new one")

    def _refuse_copy(self, *_):
        raise TypeError("a BulletSim cannot be copied or pickled: it owns a PyBullet physics "
                        "client, which a copy would share; make a new BulletSim")

    __copy__ = __deepcopy__ = __reduce_ex__ = _refuse_copy

    def __del__(self):  # best effort; envs call close() explicitly
        try:
            self.close()
        except Exception:
            pass


class SimEnvMixin:
    """For gymnasium envs that own one :class:`BulletSim` as ``self.sim``.

    ``_check_open()`` raises RuntimeError once the env is closed (call it first in
    ``reset``, ``step`` and ``render``), and copying or pickling the env raises TypeError:
    a copy would share the PyBullet client. Make a new env with ``gymnasium.make`` instead.
    """

    def _env_name(self) -> str:
        spec = getattr(self, "spec", None)
        env_id = getattr(spec, "id", None)
        return f"{type(self).__name__} ({env_id})" if env_id else type(self).__name__

    def _remake_hint(self) -> str:
        spec = getattr(self, "spec", None)
        env_id = getattr(spec, "id", None)
        return f"gymnasium.make({env_id!r})" if env_id else f"{type(self).__name__}(...)"

    def _check_open(self) -> None:
        sim = self.__dict__.get("sim")
        if sim is None or sim.closed:
            raise RuntimeError(f"{self._env_name()} is closed; make a new env with "
                               f"{self._remake_hint()}")

    def _refuse_copy(self, *_):
        raise TypeError(f"{self._env_name()} cannot be copied or pickled: it owns a PyBullet "
                        f"physics client, which a copy would share; make a new env with "
                        f"{self._remake_hint()} (and reset it with the same seed to repeat "
                        f"an episode)")

    __copy__ = __deepcopy__ = __reduce_ex__ = _refuse_copy

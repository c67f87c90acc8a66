"""The shared base of the PyBullet Fetch tasks (drop-in for Gymnasium-Robotics Fetch*-v4).

Interface (as Fetch-v4):

* ``action_space = Box(-1, 1, (4,), float32)``: ``[dx, dy, dz, gripper]``; the grip target
  is ``grip_pos + 0.05 * a[:3]`` metres, ``a[3] > 0`` opens the fingers (PickAndPlace).
  Actions are clipped to the box; a wrong shape or a NaN/inf raises ValueError.
* ``observation_space = Dict(observation, achieved_goal, desired_goal)``, float64 boxes.
  ``observation`` has 25 numbers (Reach: 10) laid out as ``self.obs_layout`` names them;
  every velocity is multiplied by ``dt = 0.04 s`` (a per-step displacement in m or rad).
* ``compute_reward(achieved_goal, desired_goal, info)`` works on any leading batch shape
  ``(..., 3)``: sparse ``-(d > 0.05)`` as float32, dense ``-d`` (float64).
* ``info["is_success"]`` is 0.0/1.0; the env never terminates (use the TimeLimit of 50).
* After ``close()``, ``reset``, ``step`` and ``render`` raise RuntimeError; copying or
  pickling an env raises TypeError (make a new one with ``gymnasium.make``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import gymnasium as gym
import numpy as np
import pybullet
from gymnasium import spaces

from bullet_envs.fetch.robot import FetchRobot
from bullet_envs.fetch.tasks import PYRAMID_CREEP_SPEED, FetchTask
from bullet_envs.layout import ObsLayout
from bullet_envs.sim import RENDERERS, BulletSim, SimEnvMixin
from bullet_envs.versions import PhysicsVersionedEnv

FINGER_TIP_BELOW_GRIP = 0.0185  # fingertips below the grip site (assets/fetch/build_urdf.py)
CUBE_HALF = 0.025
PUCK_RADIUS, PUCK_HALF_HEIGHT = 0.025, 0.02
TARGET_RADIUS = 0.02
GRAVITY = 9.81
PYRAMID_ON_TABLE = 0.005   # object height within this of its resting height: on the table

OBJECT_FIELDS = (("grip_pos", 3), ("object_pos", 3), ("object_rel_pos", 3),
                 ("gripper_state", 2), ("object_rot", 3), ("object_velp", 3),
                 ("object_velr", 3), ("grip_velp", 3), ("gripper_vel", 2))
REACH_FIELDS = (("grip_pos", 3), ("gripper_state", 2), ("grip_velp", 3), ("gripper_vel", 2))


@dataclass(frozen=True)
class FetchPhysics:
    """Simulation settings shared by the four tasks (SI units).

    ``timestep * substeps`` is the control period ``dt`` (0.04 s as in Fetch-v4).
    Why these numbers (each was measured):

    * 5 ms sub-steps with ``contact_erp`` 0.3: PyBullet corrects penetration with a
      Baumgarte term only, so a sliding object sinks by about ``g dt^2 / erp``, and a
      higher ERP makes dropped objects bounce (penetration recovery acts like restitution
      ~ ERP: a 0.4 m drop rebounds 0.4 m at ERP 0.6). At 0.2 a puck struck from above
      (restitution below) sank up to 7 mm into the table under random actions, at 0.3
      under 3 mm, and a dropped cube still lands without a bounce.
    * The gripper weld (ERP ``weld_erp``). Fetch-v4 puts its mocap target at ``grip + 0.05
      a`` at the start of a step and a soft weld pulls the arm after it: its grip follows
      ``x'' = omega^2 (target - x) - c x'`` with ``weld_omega`` = 51.5 1/s and
      ``weld_damping`` c = 106.6 1/s (damping ratio 1.04), fit per axis to Fetch-v4's grip
      at every 2 ms MuJoCo sub-step of random free-space actions (residual 7% of the
      acceleration; ``benchmarks/grip_dynamics.py``). Here the weld's pivot runs along
      that spring's path from the grip's position and velocity at the start of each
      step, so the grip starts a step slowly, is fastest a quarter of the way in and
      slows towards its end, as Fetch-v4's (at action 0.6: 0.40, 0.58, 0.38 m/s; Fetch-v4
      0.44, 0.58, 0.38), and brakes within a step after a stop. Per-step displacement
      residual against Fetch-v4 on random actions: 0.54 mm median. With ``weld_omega``
      None the older lead is used instead: ``weld_follow`` of the way to the target in
      each step plus ``weld_carry`` times the last displacement, at constant speed
      through the step (residual 2.0 mm on the same actions); that lead also makes the
      first step from a set-up that pressed the fingers into the table.
    * Over the table the pivot stops ``tip_clearance`` above where the fingertips touch
      it: Fetch-v4's geom margin (0.001) holds unloaded fingers that far up. Push and Slide
      start with the fingertips 5 mm in the table, where Fetch-v4's set-up pressed them;
      the first step pops them out (half the depth on top of the commanded motion) and
      holds back up to ``press_hold`` of the sideways motion (less when it lifts), as the
      pressed fingers' friction does in Fetch-v4 (first full-action step 0.023 m there).
    * ``weld_force`` (N) caps the weld; above about 400 N the start of a lift jerks a
      held 2 kg cube out of the fingers.
    * Fingers of 1 kg (``assets/fetch``) keep the finger/cube mass ratio small enough for
      20 solver iterations to hold the cube. Friction as Fetch-v4's finger geoms: sliding
      1, torsional 0.05 (PyBullet's ``spinningFriction``, a length as MuJoCo's torsional
      coefficient; the objects have none, so the pair gets 0.05 * 1).
    * Restitution (PyBullet multiplies the two bodies' values): fingers 1.0 times object
      0.4 makes a finger-object impact give back 0.4 of the approach speed, and the
      table and floor (0) keep every object-table contact plastic. Fetch-v4 sets no
      restitution, but its soft contacts act so: over 80 strikes of benchmarks/
      fidelity.py a strike launches the puck at a median peak speed of 1.094 m/s per
      unit of strike action; rigid fingers on the spring weld give 1.077 at 0.4 (1.14 at
      0.5, 1.01 at 0.3). FetchSlide itself now uses spring-damper fingers instead
      (``tasks.SLIDE_FINGER_CONTACT``, puck restitution 0), which also get the launch's
      dependence on the strike right; the cube keeps the rigid fingers, which hold a
      grasped cube. PyBullet ignores restitution below ``restitution_threshold`` (m/s).
    """

    timestep: float = 0.005
    substeps: int = 8
    solver_iterations: int = 20
    contact_erp: float = 0.3
    weld_erp: float = 0.8
    weld_follow: float = 0.63
    weld_carry: float = 0.075
    press_hold: float = 0.008
    tip_clearance: float = 0.001
    weld_force: float = 300.0
    finger_force: float = 200.0
    finger_open_speed: float = 1.0
    finger_close_speed: float = 0.45
    finger_friction: float = 1.0
    finger_spinning_friction: float = 0.05
    finger_restitution: float = 1.0
    object_restitution: float = 0.4
    restitution_threshold: float = 0.01
    weld_omega: Optional[float] = 51.5
    weld_damping: float = 106.6


def quat_to_euler_xyz(x: float, y: float, z: float, w: float):
    """Euler angles (rad) of a unit quaternion in the intrinsic "XYZ" convention
    (``R = Rx(a) Ry(b) Rz(c)``; scipy ``as_euler("XYZ")`` and Gymnasium-Robotics'
    ``mat2euler``), as a tuple ``(a, b, c)``. At gimbal lock (``|b| = pi/2``) ``a`` is 0,
    as in ``mat2euler`` (scipy puts the angle in ``a`` there instead)."""
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r01 = 2.0 * (x * y - w * z)
    r02 = 2.0 * (x * z + w * y)
    r12 = 2.0 * (y * z - w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    cy = math.sqrt(r22 * r22 + r12 * r12)
    b = math.atan2(r02, cy)
    if cy > 1e-9:
        return math.atan2(-r12, r22), b, math.atan2(-r01, r00)
    r10 = 2.0 * (x * y + w * z)
    r11 = 1.0 - 2.0 * (x * x + z * z)
    return 0.0, b, math.atan2(r10, r11)


#: the frame sizes render() accepts (as PlayGround's): a huge one aborts in the renderer
MIN_FRAME_SIDE, MAX_FRAME_SIDE = 8, 4096


class FetchEnv(SimEnvMixin, PhysicsVersionedEnv, gym.Env):
    """One Fetch task (``task``) on PyBullet. See the module docstring for the interface.

    Args:
        task: the task constants (:mod:`bullet_envs.fetch.tasks`).
        reward_type: "sparse" or "dense".
        render_mode: None or "rgb_array" (headless; the Fetch default camera).
        width, height: rendered image size in pixels.
        renderer: "auto" (EGL when it loads, else TinyRenderer), "egl" or "tiny".
        physics: simulation settings (:class:`FetchPhysics`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, task: FetchTask, reward_type: str = "sparse",
                 render_mode: Optional[str] = None, width: int = 480, height: int = 480,
                 renderer: str = "auto", physics: Optional[FetchPhysics] = None):
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if renderer not in RENDERERS:
            raise ValueError(f"unknown renderer {renderer!r}; choose one of {RENDERERS}")
        for name, v in (("width", width), ("height", height)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) \
                    or not MIN_FRAME_SIDE <= v <= MAX_FRAME_SIDE:
                raise ValueError(f"{name} must be an int in [{MIN_FRAME_SIDE}, "
                                 f"{MAX_FRAME_SIDE}] pixels, got {v!r}")
        self.task = task
        self.reward_type = reward_type
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.physics = physics or FetchPhysics()
        self.distance_threshold = float(task.distance_threshold)
        self._sparse = reward_type == "sparse"

        ph = self.physics
        self.sim = BulletSim(ph.timestep, ph.substeps, renderer=self._pick_renderer(renderer))
        self.dt = self.sim.dt
        self._cid = self.sim.client._client
        self._build_scene()

        fields = OBJECT_FIELDS if task.has_object else REACH_FIELDS
        self.obs_layout = ObsLayout(fields)
        self.obs_key = "observation"
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.observation_space = spaces.Dict(dict(
            observation=spaces.Box(-np.inf, np.inf, shape=(self.obs_layout.size,),
                                   dtype=np.float64),
            achieved_goal=spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64),
            desired_goal=spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64),
        ))
        self.goal = np.array(task.initial_gripper_xpos, dtype=np.float64)
        self._goal_t = tuple(self.goal)
        self._view = self._proj = None
        self._get_obs()  # defines the grip position the first action is relative to

    def _physics_name(self) -> str:
        """The current id's name (``physics_version`` without a spec)."""
        return f"bullet_envs/Fetch{self.task.name}{'' if self._sparse else 'Dense'}"

    def _pick_renderer(self, renderer: str) -> str:
        """The renderer passed to BulletSim. Without rendering no plugin is loaded; with it,
        BulletSim's "auto" takes EGL only while no other sim of this process holds it."""
        if self.render_mode != "rgb_array":
            return "tiny"
        return renderer

    # ------------------------------------------------------------------- scene
    def _build_scene(self) -> None:
        p, task, ph = self.sim.p, self.task, self.physics
        # ``erp`` applies to joint limits and user constraints (the gripper weld); contacts
        # keep their own ERP.
        p.setPhysicsEngineParameter(numSolverIterations=ph.solver_iterations,
                                    deterministicOverlappingPairs=1, erp=ph.weld_erp,
                                    contactERP=ph.contact_erp,
                                    restitutionVelocityThreshold=ph.restitution_threshold)
        floor = p.createMultiBody(0.0, p.createCollisionShape(pybullet.GEOM_PLANE),
                                  p.createVisualShape(pybullet.GEOM_BOX,
                                                      halfExtents=[4, 4, 0.001],
                                                      rgbaColor=[0.62, 0.6, 0.56, 1],
                                                      visualFramePosition=[0, 0, -0.001]))
        p.changeDynamics(floor, -1, lateralFriction=1.0, restitution=0.0)
        half = list(task.table_half)
        self.table = p.createMultiBody(
            0.0, p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half),
            p.createVisualShape(pybullet.GEOM_BOX, halfExtents=half,
                                rgbaColor=[0.55, 0.42, 0.30, 1]),
            basePosition=list(task.table_center))
        p.changeDynamics(self.table, -1, lateralFriction=task.table_friction, restitution=0.0)
        self.table_top = task.table_center[2] + task.table_half[2]
        self._friction_law = None
        if task.table_friction_law is not None:
            speeds, mus = zip(*task.table_friction_law)
            self._friction_law = (np.array(speeds), np.array(mus) / task.object_friction)
        self._table_mu = None
        self._pyramid = task.table_friction_pyramid
        if self._pyramid is not None:
            self._pyramid_k = task.table_friction * GRAVITY / math.sqrt(2.0)
        self._pyramid_gain = None   # a float when the gain is one value at every speed
        if task.table_friction_gain is not None:
            speeds, gains = zip(*task.table_friction_gain)
            self._pyramid_gain = (float(gains[0]) if len(set(gains)) == 1
                                  else (np.array(speeds), np.array(gains)))

        self.object = None
        if task.has_object:
            self.object = self._make_object()

        # The gripper starts at Fetch-v4's set-up position. In Push and Slide that leaves the
        # fingertips 5 mm inside the table, where Fetch-v4's set-up pressed them (MuJoCo's
        # contacts are soft); the first step lifts them out as there (FetchPhysics).
        self.robot = FetchRobot(self.sim, task.robot_base, task.initial_gripper_xpos,
                                task.block_gripper,
                                follow=ph.weld_follow, carry=ph.weld_carry,
                                press_hold=ph.press_hold, weld_force=ph.weld_force,
                                finger_force=ph.finger_force,
                                finger_open_speed=ph.finger_open_speed,
                                finger_close_speed=ph.finger_close_speed,
                                finger_friction=ph.finger_friction,
                                finger_spinning_friction=ph.finger_spinning_friction,
                                finger_restitution=ph.finger_restitution,
                                weld_omega=ph.weld_omega, weld_damping=ph.weld_damping)
        if task.finger_contact is not None:
            k, c = task.finger_contact
            for link in (-1, 0, 1):
                p.changeDynamics(self.robot.body, link, contactStiffness=float(k),
                                 contactDamping=float(c))
        self.robot.set_table(task.table_center, task.table_half, self.table_top,
                             FINGER_TIP_BELOW_GRIP + ph.tip_clearance)
        self.target = p.createMultiBody(
            0.0, -1, p.createVisualShape(pybullet.GEOM_SPHERE, radius=TARGET_RADIUS,
                                         rgbaColor=[1, 0, 0, 1]),
            basePosition=list(task.initial_gripper_xpos))
        if self.render_mode == "rgb_array":
            self.robot._load_arm()  # before the snapshot: restoreState needs the same bodies
        self._state = p.saveState()

        self._restore = pybullet.restoreState
        self._reset_base = pybullet.resetBasePositionAndOrientation
        self._substeps = self.sim.substeps
        self._collide = pybullet.performCollisionDetection
        self._moving = (self.robot.body,) + ((self.object,) if self.object is not None else ())
        self._base_state = pybullet.getBasePositionAndOrientation
        self._base_vel = pybullet.getBaseVelocity
        self._change_dynamics = pybullet.changeDynamics
        self._reset_vel = pybullet.resetBaseVelocity
        self._obj_speed = 0.0

    def _make_object(self) -> int:
        """The cube (Push, PickAndPlace) or the puck (Slide), resting on the table at
        ``height_offset``. Its reported position (base frame, also its centre of mass) is
        where Fetch-v4 reports the object. MuJoCo's soft contact lets both sink into the
        table (0.3 mm the cube, 6.5 mm the puck, whose single cylinder-box contact point
        carries its weight). The cube's shape is shifted up by its 0.3 mm. The puck keeps
        Fetch-v4's top (``height_offset + 0.02``) and rests on the table with its bottom:
        a cylinder 4 cm - 6.5 mm tall, which is all of Fetch-v4's puck that a finger can
        reach; its mass and inertia are those of the full 4 cm puck."""
        p, task = self.sim.p, self.task
        inertia = None
        if task.object_shape == "box":
            lift = CUBE_HALF - (task.height_offset - self.table_top)
            col = p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[CUBE_HALF] * 3,
                                         collisionFramePosition=[0, 0, lift])
            vis = p.createVisualShape(pybullet.GEOM_BOX, halfExtents=[CUBE_HALF] * 3,
                                      rgbaColor=[0.15, 0.35, 0.85, 1],
                                      visualFramePosition=[0, 0, lift])
        elif task.object_shape == "cylinder":
            top = task.height_offset + PUCK_HALF_HEIGHT
            height = top - self.table_top
            centre = 0.5 * (top + self.table_top) - task.height_offset
            col = p.createCollisionShape(pybullet.GEOM_CYLINDER, radius=PUCK_RADIUS,
                                         height=height, collisionFramePosition=[0, 0, centre])
            vis = p.createVisualShape(pybullet.GEOM_CYLINDER, radius=PUCK_RADIUS,
                                      length=height, rgbaColor=[0.15, 0.35, 0.85, 1],
                                      visualFramePosition=[0, 0, centre])
            m, r, h = task.object_mass, PUCK_RADIUS, 2 * PUCK_HALF_HEIGHT
            side = m * (3 * r * r + h * h) / 12.0
            inertia = [side, side, 0.5 * m * r * r]
        else:
            raise ValueError(f"unknown object shape {task.object_shape!r}")
        x, y = task.initial_gripper_xpos[:2]
        body = p.createMultiBody(task.object_mass, col, vis,
                                 basePosition=[x, y, task.height_offset])
        p.changeDynamics(body, -1, lateralFriction=task.object_friction, spinningFriction=0.0,
                         rollingFriction=0.0,
                         restitution=(0.0 if task.finger_contact is not None
                                      else self.physics.object_restitution),
                         linearDamping=0.0, angularDamping=0.0)
        if inertia is not None:
            p.changeDynamics(body, -1, localInertiaDiagonal=inertia)
        return body

    # ------------------------------------------------------------------- reset
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Restore the set-up state, place the object and sample the goal (Fetch-v4's
        order of random draws). Returns ``(obs, {})``."""
        self._check_open()
        super().reset(seed=seed)
        if options:  # None and {} are accepted (Gymnasium's defaults), as in PlayGround
            raise ValueError(f"reset options are not supported, got "
                             f"{sorted(options) if isinstance(options, dict) else options!r}; "
                             "pass None or {}")
        cid = self._cid
        self._forget_contacts()
        self._restore(stateId=self._state, physicsClientId=cid)
        task, rng = self.task, self.np_random
        if task.has_object:
            home = np.asarray(task.initial_gripper_xpos[:2])
            xy = home
            while np.linalg.norm(xy - home) < 0.1:
                xy = home + rng.uniform(-task.obj_range, task.obj_range, size=2)
            self._reset_base(self.object, (float(xy[0]), float(xy[1]), task.height_offset),
                             (0.0, 0.0, 0.0, 1.0), physicsClientId=cid)
        self.goal = self._sample_goal()
        self._goal_t = tuple(float(v) for v in self.goal)
        self.robot.reset()
        obs, _ = self._get_obs()
        return obs, {}

    def _forget_contacts(self) -> None:
        """Drop every cached contact manifold, so that no warm-start impulse of the last
        episode leaks into the next (``restoreState`` does not remove manifolds the saved
        state lacks): park the moving bodies far apart and run collision detection, which
        frees the manifolds of pairs that no longer overlap."""
        cid = self._cid
        for k, body in enumerate(self._moving):
            self._reset_base(body, (0.0, 50.0 * (k + 1), 50.0), (0.0, 0.0, 0.0, 1.0),
                             physicsClientId=cid)
        self._collide(physicsClientId=cid)

    def _sample_goal(self) -> np.ndarray:
        task, rng = self.task, self.np_random
        home = np.asarray(task.initial_gripper_xpos, dtype=np.float64)
        if task.has_object:
            g = home + rng.uniform(-task.target_range, task.target_range, size=3)
            g += np.asarray(task.target_offset)
            g[2] = task.height_offset
            if task.target_in_the_air and rng.uniform() < 0.5:
                g[2] += rng.uniform(0, 0.45)
            return g
        return home + rng.uniform(-task.target_range, task.target_range, size=3)

    # -------------------------------------------------------------------- step
    def step(self, action):
        """Apply ``action`` (4,), advance ``dt`` = 0.04 s, return Gymnasium's 5-tuple."""
        self._check_open()
        if getattr(action, "dtype", None) is not None and action.dtype.kind == "c" or (
                isinstance(action, (list, tuple)) and any(isinstance(v, complex) for v in action)):
            raise ValueError(f"action must be real numbers, got complex values {list(action)}")
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be a numeric array of shape (4,): {exc}") from None
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        ax, ay, az, ag = a.tolist()
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)
                and math.isfinite(ag)):
            raise ValueError(f"action contains NaN or inf: {a.tolist()}")
        ax = -1.0 if ax < -1.0 else (1.0 if ax > 1.0 else ax)
        ay = -1.0 if ay < -1.0 else (1.0 if ay > 1.0 else ay)
        az = -1.0 if az < -1.0 else (1.0 if az > 1.0 else az)
        ag = -1.0 if ag < -1.0 else (1.0 if ag > 1.0 else ag)
        if self._pyramid is not None:
            self._pyramid_friction()
        elif self._friction_law is not None:
            self._set_table_friction(self._obj_speed)
        self.robot.step(self._grip, ax, ay, az, ag, self._substeps)
        obs, d = self._get_obs()
        success = d < self.distance_threshold
        if self._sparse:
            reward = -1.0 if d > self.distance_threshold else 0.0
        else:
            reward = -d
        return obs, reward, False, False, {"is_success": 1.0 if success else 0.0}

    def _set_table_friction(self, speed: float) -> None:
        """The table's friction for an object moving at ``speed`` (m/s), from the task's
        ``table_friction_law``."""
        speeds, mus = self._friction_law
        mu = float(np.interp(speed, speeds, mus))
        if mu != self._table_mu:
            self._table_mu = mu
            self._change_dynamics(self.table, -1, lateralFriction=mu, physicsClientId=self._cid)

    def _pyramid_friction(self) -> None:
        """MuJoCo's pyramidal friction cone between the table and the object, for the next
        step (``FetchTask.table_friction_pyramid``; ``tasks.SLIDE_PYRAMID_U0`` has the
        measurements). The friction per unit mass: in the diagonal frame ``p = (v_x +
        v_y) / sqrt 2``, ``q = (v_x - v_y) / sqrt 2`` each component is ``-(mu g / sqrt 2)
        clip(. / u0, -1, 1)``, so a fast object is braked towards the nearest world axis;
        below ``PYRAMID_CREEP_SPEED`` its magnitude is the ``table_friction_law``'s.
        PyBullet's friction is isotropic: the table's friction is set to the part against
        the object's velocity, and the part across it is given to the object as a
        velocity change (friction times ``dt``; the object resting on the table only)."""
        cid, obj = self._cid, self.object
        (vx, vy, vz), _ = self._base_vel(obj, physicsClientId=cid)
        speed = math.sqrt(vx * vx + vy * vy)
        if speed < 1e-6:
            if self._friction_law is not None:
                self._set_table_friction(0.0)
            elif self._table_mu != self.task.table_friction:
                self._table_mu = self.task.table_friction
                self._change_dynamics(self.table, -1, lateralFriction=self._table_mu,
                                      physicsClientId=cid)
            return
        k, u0, r2 = self._pyramid_k, self._pyramid, math.sqrt(0.5)
        cp = min(max((vx + vy) * r2 / u0, -1.0), 1.0)
        cq = min(max((vx - vy) * r2 / u0, -1.0), 1.0)
        fx, fy = -k * (cp + cq) * r2, -k * (cp - cq) * r2
        if speed < PYRAMID_CREEP_SPEED and self._friction_law is not None:
            speeds, mus = self._friction_law
            mag = float(np.interp(speed, speeds, mus)) * self.task.object_friction * GRAVITY
            f = math.sqrt(fx * fx + fy * fy)
            fx, fy = fx * mag / f, fy * mag / f
        elif self._pyramid_gain is not None:
            g = self._pyramid_gain
            if not isinstance(g, float):
                g = float(np.interp(speed, *g))
            fx, fy = fx * g, fy * g
        ex, ey = vx / speed, vy / speed
        along, across = -(fx * ex + fy * ey), fy * ex - fx * ey
        mu = max(along, 0.0) / (GRAVITY * self.task.object_friction)
        if mu != self._table_mu:
            self._table_mu = mu
            self._change_dynamics(self.table, -1, lateralFriction=mu, physicsClientId=cid)
        z = self._base_state(obj, physicsClientId=cid)[0][2]
        if abs(z - self.task.height_offset) < PYRAMID_ON_TABLE and across != 0.0:
            dv = across * self.dt
            self._reset_vel(obj, (vx - ey * dv, vy + ex * dv, vz), physicsClientId=cid)

    def _get_obs(self):
        """The observation dict and the goal distance (m)."""
        dt, cid = self.dt, self._cid
        gp, gv, fq, fv = self.robot.read()
        self._grip = gp
        gvx, gvy, gvz = gv[0] * dt, gv[1] * dt, gv[2] * dt
        if self.object is None:
            vec = (gp[0], gp[1], gp[2], fq[0], fq[1], gvx, gvy, gvz, fv[0] * dt, fv[1] * dt)
            ach = gp
        else:
            op, oq = self._base_state(self.object, physicsClientId=cid)
            ov, ow = self._base_vel(self.object, physicsClientId=cid)
            self._obj_speed = math.sqrt(ov[0] * ov[0] + ov[1] * ov[1])
            rx, ry, rz = quat_to_euler_xyz(*oq)
            vec = (gp[0], gp[1], gp[2], op[0], op[1], op[2],
                   op[0] - gp[0], op[1] - gp[1], op[2] - gp[2], fq[0], fq[1], rx, ry, rz,
                   ov[0] * dt - gvx, ov[1] * dt - gvy, ov[2] * dt - gvz,
                   ow[0] * dt, ow[1] * dt, ow[2] * dt, gvx, gvy, gvz, fv[0] * dt, fv[1] * dt)
            ach = op
        g = self._goal_t
        dx, dy, dz = ach[0] - g[0], ach[1] - g[1], ach[2] - g[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        obs = {"observation": np.array(vec), "achieved_goal": np.array(ach),
               "desired_goal": np.array(g)}
        return obs, d

    # ------------------------------------------------------------------ reward
    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Reward for goal pairs of shape ``(..., 3)`` (metres); ``info`` is ignored.
        Sparse: ``-(d > threshold)`` as float32 (-1 or 0); dense: ``-d`` (float64)."""
        a = np.asarray(achieved_goal, dtype=np.float64)
        b = np.asarray(desired_goal, dtype=np.float64)
        if a.shape[-1:] != (3,) or b.shape[-1:] != (3,):
            raise ValueError(f"goals must have a last dimension of 3, got {a.shape} and "
                             f"{b.shape}")
        diff = a - b
        d = np.sqrt(np.sum(diff * diff, axis=-1))
        if self._sparse:
            return -(d > self.distance_threshold).astype(np.float32)
        return -d

    def compute_terminated(self, achieved_goal, desired_goal, info=None):
        """Fetch never terminates an episode."""
        return False

    def compute_truncated(self, achieved_goal, desired_goal, info=None):
        """Truncation comes from the TimeLimit wrapper only."""
        return False

    # ------------------------------------------------------------------ render
    def _camera(self):
        """Fetch-v4's default camera: distance 2.5, azimuth 132 deg, elevation -14 deg,
        look-at (1.3, 0.75, 0.55), vertical field of view 45 deg."""
        dist, az, el = 2.5, math.radians(132.0), math.radians(-14.0)
        look = (1.3, 0.75, 0.55)
        fwd = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
        eye = [look[i] - dist * fwd[i] for i in range(3)]
        p = self.sim.p
        view = p.computeViewMatrix(eye, list(look), [0, 0, 1])
        proj = p.computeProjectionMatrixFOV(45.0, self.width / self.height, 0.05, 10.0)
        return view, proj

    def render(self):
        """An RGB uint8 image (height, width, 3) in "rgb_array" mode, else None."""
        self._check_open()
        if self.render_mode != "rgb_array":
            return None
        if self._view is None:
            self._view, self._proj = self._camera()
        self.robot.sync_arm()
        self.sim.p.resetBasePositionAndOrientation(self.target, self._goal_t, (0, 0, 0, 1))
        return self.sim.render(self.width, self.height, self._view, self._proj)

    def close(self):
        """Free the PyBullet client (idempotent)."""
        sim = self.__dict__.get("sim")
        if sim is not None:
            sim.close()

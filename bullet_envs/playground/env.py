"""PlayGroundEnv: SocialBot's PlayGround navigation task re-created in headless PyBullet.

A Pioneer 2DX-like robot in a walled arena has to reach a red ball. Registered ids
(all with ``max_episode_steps=200``, truncation by gymnasium's TimeLimit):

* ``bullet_envs/PlayGround-v1``: 21 float32 numbers, see :data:`STATE_FIELDS`.
* ``bullet_envs/PlayGroundTwoBalls-v1``: a blue ball as well, 24 numbers.
* ``bullet_envs/PlayGroundImage-v1``: ``Dict(image=uint8 (64, 64, 3) robot camera,
  states=float32 (6,) wheel states)``.

Units: metres, radians, seconds; velocities in the world frame. One env step is 0.1 s.

An episode also ends (``terminated=True``, ``info["fell_off"] = True``) when the robot, a
ball or a distraction leaves the floor: its centre beyond the floor's edge (+-15 m) or more
than 0.5 m below the floor's top. Only the open arena lets anything get there.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import gymnasium as gym
import numpy as np
import pybullet
from gymnasium import spaces

from bullet_envs.layout import ObsLayout
from bullet_envs.playground.camera import RobotCamera
from bullet_envs.playground.quiet import quiet_stdout
from bullet_envs.playground.robot import CONTROLS, ROBOT, Pioneer, load_pd_plugin
from bullet_envs.playground.scene import (BALL, DISTRACTIONS, FELL_OFF_DEPTH, FLOOR_HALF,
                                          PLACEMENTS, load_arena, load_ball,
                                          load_distraction, sample_position)
from bullet_envs.playground.task import ON_SUCCESS, REWARD_TYPES, TASK, facing_error
from bullet_envs.sim import BulletSim, SimEnvMixin
from bullet_envs.versions import PhysicsVersionedEnv

ENV_STEP = 0.1            # seconds per env step
SPEC_SUBSTEPS = 40        # the original: 40 physics steps of 2.5 ms
DEFAULT_SUBSTEPS = 20     # default here: 20 steps of 5 ms (same behaviour, see tests)
OBSERVATIONS = ("state", "image")
OVERVIEWS = ("arena", "follow")
FOLLOW_MIN_DISTANCE = 3.0  # metres from the "follow" overview camera to its target

ROBOT_FIELDS = (("robot_pos", 3), ("robot_rpy", 3), ("robot_vel", 3), ("robot_angvel", 3),
                ("left_wheel", 3), ("right_wheel", 3))
WHEEL_FIELDS = (("left_wheel", 3), ("right_wheel", 3))
#: the 21-number layout of PlayGround-v1 (blue_ball_pos follows ball_pos when enabled)
STATE_FIELDS = (("ball_pos", 3),) + ROBOT_FIELDS


class PlayGroundEnv(SimEnvMixin, PhysicsVersionedEnv, gym.Env):
    """Reach the red ball with a two-wheeled robot.

    Action: ``Box(-1, 1, (2,), float32)`` = [left wheel, right wheel]. Finite values
    outside [-1, 1] are clipped; a wrong shape or NaN/inf raises ValueError.

    Observation (``observation="state"``): float32 vector laid out as
    ``ball_pos(3) [blue_ball_pos(3)] robot_pos(3) robot_rpy(3) robot_vel(3) robot_angvel(3)
    left_wheel(3) right_wheel(3)``; a wheel's 3 numbers are ``sin q, cos q, qdot``.
    ``robot_pos`` is the chassis centre (z = 0.16 on flat ground). Named slices:
    ``self.obs_layout`` (``self.obs_key`` is None). With ``observation="image"``: a Dict
    with ``image`` (uint8, (image_size, image_size, 3), robot camera, 120 deg FOV, drawn by
    :class:`~bullet_envs.playground.camera.RobotCamera`) and ``states`` (float32 (6,), the
    two wheels; ``obs_key == "states"``).

    Args:
        observation: "state" or "image".
        blue_ball: add the blue ball (no role in the task; it is pushable).
        control: "velocity" (30 a rad/s through the original's torque-limited P controller,
            clip(1.0 (target - omega), +-1 N m) every physics step) or "torque" (a * 1 N m,
            falling to 0 as the wheel reaches the motors' top speed of 30 rad/s).
        arena: "closed" (default) or "open" (the original U, open towards +x). In the open
            arena the robot and the balls can leave the 30 x 30 m floor: a step on which the
            robot, a ball or a distraction has its centre beyond the floor's edge (|x| or
            |y| > 15 m) or more than 0.5 m below the floor's top returns ``terminated=True``
            and ``info["fell_off"] = True`` (the reward is computed as usual; the key is in
            every info, normally False).
        distractions: names from ``DISTRACTIONS`` (can, beer_can, cup, car_wheel, table).
        placement: "uniform" (MISC era: uniform in [-2.5, 2.5]^2) or "polar" (radius uniform
            in [0, 5) around the robot, inside +-5). Both keep >= 0.5 m from the robot and
            other objects.
        reward_type: "sparse" (success_reward on success, else 0) or "dense" (plus progress
            shaping (previous distance - distance) / initial distance on other steps).
        require_facing: success also needs the robot to face the ball within 45 deg.
        on_success: "continue" (robot velocities zeroed, ball left in place; reward again on
            every step the robot is within reach), "respawn" (ball placed anew) or
            "terminate" (terminated=True).
        failure_distance: None (no failure) or metres; when the distance to the ball exceeds
            the initial distance by more than this, reward = failure_reward and the episode
            terminates (the original: 2.0).
        failure_reward: reward of a failure step (the original: -1).
        timeout_reward: None, or the reward of the last step of an episode that neither
            succeeded nor failed on it (the original: -1); the last step is
            ``timeout_steps`` (default: the registered max_episode_steps, else 200).
        success_reward: reward of a success step (1).
        image_size: side of the square camera image in pixels.
        substeps: physics steps per 0.1 s env step (default 20 = 5 ms; the spec's 40 gives
            2.5 ms at half the speed).
        render_mode: None or "rgb_array" (an overview camera of the arena, for videos).
        width, height: size in pixels of ``render()`` frames (as for the Fetch envs).
        overview: what ``render()`` shows: "arena" (default; the whole arena steeply from
            above, the robot about 10 px long in a 480 px frame) or "follow" (centred
            between the robot and the red ball, 65 deg from above, +x up as well, as close
            as holds both with 0.6 m to spare but at least 3 m away: the robot 25-70 px).
        timeout_steps: the episode length that ``timeout_reward`` refers to.
        use_pd_plugin: evaluate the wheel controller in PyBullet's pdControlPlugin (fast);
            False runs the same controller in a Python loop over sub-steps (reference).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / ENV_STEP))}

    def __init__(self, observation: str = "state", blue_ball: bool = False,
                 control: str = "velocity", arena: str = "closed",
                 distractions: Sequence[str] = (), placement: str = "uniform",
                 reward_type: str = "sparse", require_facing: bool = False,
                 on_success: str = "continue", failure_distance: Optional[float] = None,
                 failure_reward: float = -1.0, timeout_reward: Optional[float] = None,
                 success_reward: float = 1.0, image_size: int = 64,
                 substeps: int = DEFAULT_SUBSTEPS, render_mode: Optional[str] = None,
                 width: int = 480, height: int = 480,
                 timeout_steps: Optional[int] = None, use_pd_plugin: bool = True,
                 overview: str = "arena"):
        _choice("observation", observation, OBSERVATIONS)
        _choice("overview", overview, OVERVIEWS)
        _choice("control", control, CONTROLS)
        _choice("placement", placement, PLACEMENTS)
        _choice("reward_type", reward_type, REWARD_TYPES)
        _choice("on_success", on_success, ON_SUCCESS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; choose None or "
                             f"{self.metadata['render_modes']}")
        if isinstance(distractions, str):
            distractions = (distractions,)
        distractions = tuple(distractions)
        for name in distractions:
            if name not in DISTRACTIONS:
                raise ValueError(f"unknown distraction {name!r}; choose from "
                                 f"{tuple(DISTRACTIONS)}")
        if not (isinstance(image_size, (int, np.integer)) and 8 <= image_size <= 1024):
            raise ValueError(f"image_size must be an int in [8, 1024], got {image_size!r}")
        if not (isinstance(substeps, (int, np.integer)) and 1 <= substeps <= 1000):
            raise ValueError(f"substeps must be an int in [1, 1000], got {substeps!r}")
        for name, v in (("blue_ball", blue_ball), ("require_facing", require_facing),
                        ("use_pd_plugin", use_pd_plugin)):
            if not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {v!r}")
        for name, v in (("failure_reward", failure_reward), ("success_reward", success_reward),
                        ("timeout_reward", timeout_reward),
                        ("failure_distance", failure_distance)):
            if v is None and name in ("timeout_reward", "failure_distance"):
                continue
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                                      np.floating)) \
                    or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if failure_distance is not None and not failure_distance > 0:
            raise ValueError(f"failure_distance must be None or > 0, got {failure_distance!r}")
        if timeout_steps is not None and not (isinstance(timeout_steps, (int, np.integer))
                                              and timeout_steps > 0):
            raise ValueError(f"timeout_steps must be None or a positive int, got "
                             f"{timeout_steps!r}")
        for name, v in (("width", width), ("height", height)):
            if not (isinstance(v, (int, np.integer)) and 8 <= v <= 4096):
                raise ValueError(f"{name} must be an int in [8, 4096], got {v!r}")

        self.observation_type = observation
        self.blue_ball = bool(blue_ball)
        self.control = control
        self.arena = arena
        self.distractions = distractions
        self.placement = placement
        self.reward_type = reward_type
        self.require_facing = bool(require_facing)
        self.on_success = on_success
        self.failure_distance = None if failure_distance is None else float(failure_distance)
        self.failure_reward = float(failure_reward)
        self.timeout_reward = None if timeout_reward is None else float(timeout_reward)
        self.success_reward = float(success_reward)
        self.image_size = int(image_size)
        self.substeps = int(substeps)
        self.render_mode = render_mode
        self.render_size = (int(width), int(height))
        self.overview = overview
        self._timeout_steps = timeout_steps

        # ------------------------------------------------------------ spaces
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        if observation == "state":
            fields = STATE_FIELDS[:1] + ((("blue_ball_pos", 3),) if self.blue_ball else ()) \
                + STATE_FIELDS[1:]
            self.obs_layout = ObsLayout(fields)
            self.obs_key = None
            self.observation_space = spaces.Box(-np.inf, np.inf, (self.obs_layout.size,),
                                                np.float32)
        else:
            self.obs_layout = ObsLayout(WHEEL_FIELDS)
            self.obs_key = "states"
            side = self.image_size
            self.observation_space = spaces.Dict({
                "image": spaces.Box(0, 255, (side, side, 3), np.uint8),
                "states": spaces.Box(-np.inf, np.inf, (6,), np.float32),
            })

        # ------------------------------------------------------------- world
        with quiet_stdout():  # PyBullet prints its connect options from C
            self.sim = BulletSim(timestep=ENV_STEP / self.substeps, substeps=self.substeps,
                                 renderer="tiny")
        cid = self._cid = self.sim.client._client
        self._pd_plugin = load_pd_plugin(cid) if use_pd_plugin else -1
        self.camera = RobotCamera(cid, self.image_size, ROBOT.camera_fov_deg,
                                  ROBOT.camera_near, ROBOT.camera_far, FLOOR_HALF)
        self._build_world()
        self._facing_limit = math.radians(TASK.facing_angle_deg)
        self._steps = 0
        self._initial_distance = 1.0
        self._prev_distance = 1.0
        self._ball_pos = (0.0, 0.0, BALL.radius)

    # ================================================================ gym API
    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        self._check_open()
        super().reset(seed=seed)
        if options:  # None and {} are accepted (Gymnasium's defaults)
            raise ValueError(f"reset options are not supported, got "
                             f"{sorted(options) if isinstance(options, dict) else options!r}; "
                             "pass None or {}")
        # Rebuild the world: PyBullet keeps contact caches whose order depends on history,
        # so only a fresh world makes seeded rollouts bit-identical (costs ~5 ms).
        self._build_world()
        self.robot.reset()
        self._place_objects(robot_xy=(ROBOT.spawn_pos[0], ROBOT.spawn_pos[1]))
        self._steps = 0
        obs, dist = self._observe()
        self._initial_distance = self._prev_distance = dist
        return obs, self._info(dist, False, False)

    def step(self, action):
        self._check_open()
        left, right = self._check_action(action)
        self.robot.apply_action(left, right)
        self.robot.step_physics(self.substeps)
        self._steps += 1
        obs, dist = self._observe()

        success = dist < TASK.success_distance
        if success and self.require_facing:
            pos, orn = self._robot_pose
            yaw = self._robot_rpy[2]
            success = facing_error(pos[0], pos[1], yaw, self._ball_pos[0],
                                   self._ball_pos[1]) <= self._facing_limit
        failure = (not success and self.failure_distance is not None
                   and dist > self._initial_distance + self.failure_distance)
        terminated = False
        if success:
            reward = self.success_reward
            if self.on_success == "terminate":
                terminated = True
            elif self.on_success == "respawn":
                pos = self._robot_pose[0]
                self._place_objects(robot_xy=(pos[0], pos[1]), only_goal=True)
                obs, dist = self._observe()
                self._initial_distance = dist
            else:  # "continue": stop the robot where it is, leave the ball in place
                self.robot.stop()
                obs, dist = self._observe(image=obs["image"] if self.obs_key else None)
            self._prev_distance = dist
        elif failure:
            reward = self.failure_reward
            terminated = True
        else:
            reward = 0.0
            if self.reward_type == "dense":
                reward = (self._prev_distance - dist) / self._initial_distance
            self._prev_distance = dist
            if self.timeout_reward is not None and self._steps == self.timeout_steps:
                reward = self.timeout_reward
        fell_off = self._fell_off()
        terminated = terminated or fell_off
        return (obs, float(reward), terminated, False,
                self._info(dist, success, failure, fell_off))

    def render(self):
        """Overview camera frame: uint8 (height, width, 3), or None without render_mode."""
        self._check_open()
        if self.render_mode != "rgb_array":
            return None
        return self.render_overview()

    def close(self):
        if getattr(self, "sim", None) is not None:
            self.sim.close()

    # ============================================================== helpers
    def _physics_name(self) -> str:
        """The current id's name that the observation and balls match (``physics_version``
        without a spec)."""
        return "bullet_envs/" + ("PlayGroundImage" if self.observation_type == "image"
                                 else "PlayGroundTwoBalls" if self.blue_ball
                                 else "PlayGround")

    @property
    def timeout_steps(self) -> int:
        if self._timeout_steps is not None:
            return self._timeout_steps
        spec = getattr(self, "spec", None)
        if spec is not None and spec.max_episode_steps:
            return int(spec.max_episode_steps)
        return 200

    def render_overview(self, width: Optional[int] = None, height: Optional[int] = None,
                        shadow: bool = False) -> np.ndarray:
        """The overview camera (see ``overview``), +x (the robot's start heading) up in the
        image: uint8 (height, width, 3). TinyRenderer (or EGL if the sim loaded it)."""
        self._check_open()
        w, h = width or self.render_size[0], height or self.render_size[1]
        if self.overview == "arena":
            target, distance, pitch = (0.0, 0.0, 0.0), 14.0, -72.0
        else:  # "follow": hold the robot and the red ball, at least 0.6 m inside the frame
            rx, ry, _ = self.robot.pose()[0]
            bx, by, _ = pybullet.getBasePositionAndOrientation(self.ball,
                                                               physicsClientId=self._cid)[0]
            target, pitch = (0.5 * (rx + bx), 0.5 * (ry + by), 0.0), -65.0
            half = 0.5 * math.hypot(rx - bx, ry - by) + 0.6
            distance = max(FOLLOW_MIN_DISTANCE,
                           half / (math.tan(math.radians(27.5)) * min(1.0, w / h)))
        view, proj = self.sim.orbit_camera(target=target, distance=distance, yaw=-90.0,
                                           pitch=pitch, fov=55.0, aspect=w / h, far=40.0)
        with self.camera.visuals_shown():  # the robot camera hides the floor and the robot
            return self.sim.render(w, h, view, proj, shadow=shadow)

    def camera_image(self) -> np.ndarray:
        """The robot camera now: uint8 (image_size, image_size, 3), TinyRenderer without
        shadows, the floor filled in exactly (see :mod:`bullet_envs.playground.camera`)."""
        self._check_open()
        return self._camera(*self.robot.pose())

    def _camera(self, pos, orn) -> np.ndarray:
        return self.camera.render(*self.robot.camera_frame(pos, orn))

    def _check_action(self, action) -> Tuple[float, float]:
        """(left, right) as floats clipped to [-1, 1]; ValueError for a wrong shape or
        non-finite values. Plain float arithmetic: numpy calls would cost more here."""
        if type(action) is not np.ndarray or action.shape != (2,) or action.dtype.kind == "c":
            if getattr(action, "dtype", None) is not None and action.dtype.kind == "c" or (
                    isinstance(action, (list, tuple)) and any(isinstance(v, complex) for v in action)):
                raise ValueError(f"action must be real numbers, got complex values {list(action)}")
            try:
                action = np.asarray(action, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"action must be a numeric array of shape (2,): {exc}") \
                    from None
            if action.shape != (2,):
                raise ValueError(f"action must have shape (2,) [left, right], got shape "
                                 f"{action.shape}")
        try:
            left, right = float(action[0]), float(action[1])
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be numeric: {exc}") from None
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ValueError(f"action must be finite, got {[left, right]}")
        return (-1.0 if left < -1.0 else 1.0 if left > 1.0 else left,
                -1.0 if right < -1.0 else 1.0 if right > 1.0 else right)

    def _observe(self, image: Optional[np.ndarray] = None):
        """Observation and the planar robot-ball distance; caches poses for the task.
        ``image``: reuse this camera image instead of rendering (image observations)."""
        cid, robot = self._cid, self.robot
        # PyBullet getters take the client id by position here: the keyword costs ~0.2 us
        ball = self._ball_pos = pybullet.getBasePositionAndOrientation(self.ball, cid)[0]
        if self.observation_type == "image":
            pos, orn = self._robot_pose = robot.pose()
        else:  # the velocity too, from the same read of the base state
            pose, (vel, angvel) = robot.pose_velocity()
            pos, orn = self._robot_pose = pose
        (ql, vl), (qr, vr) = robot.wheel_states()
        wheels = (math.sin(ql), math.cos(ql), vl, math.sin(qr), math.cos(qr), vr)
        dist = math.hypot(pos[0] - ball[0], pos[1] - ball[1])
        rpy = self._robot_rpy = pybullet.getEulerFromQuaternion(orn, cid)
        if self.observation_type == "image":
            obs = {"image": self._camera(pos, orn) if image is None else image,
                   "states": np.array(wheels, dtype=np.float32)}
            return obs, dist
        if self.blue is not None:
            blue = pybullet.getBasePositionAndOrientation(self.blue, cid)[0]
            values = ball + blue + pos + rpy + vel + angvel + wheels
        else:
            values = ball + pos + rpy + vel + angvel + wheels
        return np.array(values, dtype=np.float32), dist

    def _info(self, dist: float, success: bool, failure: bool, fell_off: bool = False) -> dict:
        return {"is_success": bool(success), "is_failure": bool(failure),
                "distance": dist, "initial_distance": self._initial_distance,
                "fell_off": bool(fell_off)}

    def _fell_off(self) -> bool:
        """Whether the robot or any object has left the floor (see the class docstring)."""
        cid, lim, low = self._cid, FLOOR_HALF, -FELL_OFF_DEPTH
        # the robot's and the red ball's positions as the observation just read them
        for p in (self._robot_pose[0], self._ball_pos):
            if not (abs(p[0]) <= lim and abs(p[1]) <= lim and p[2] >= low):
                return True
        for body, _, _ in self._objects[1:]:  # _objects[0] is the red ball
            p = pybullet.getBasePositionAndOrientation(body, cid)[0]
            if not (abs(p[0]) <= lim and abs(p[1]) <= lim and p[2] >= low):
                return True
        return False

    def _build_world(self) -> None:
        """(Re)create the whole scene in a reset PyBullet world."""
        cid = self._cid
        pybullet.resetSimulation(physicsClientId=cid)
        pybullet.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        pybullet.setTimeStep(ENV_STEP / self.substeps, physicsClientId=cid)
        pybullet.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=cid)
        self.arena_body = load_arena(cid, self.arena)
        self.robot = Pioneer(cid, self.control, self._pd_plugin)
        self.ball = load_ball(cid, BALL.red)
        self.blue = load_ball(cid, BALL.blue) if self.blue_ball else None
        self.distraction_bodies = [load_distraction(cid, n) for n in self.distractions]
        # (body, footprint radius, height of its frame when resting on the floor)
        self._objects = ([(self.ball, BALL.radius, BALL.radius)]
                         + ([(self.blue, BALL.radius, BALL.radius)] if self.blue_ball else [])
                         + [(b, DISTRACTIONS[n].footprint, DISTRACTIONS[n].rest_z)
                            for b, n in zip(self.distraction_bodies, self.distractions)])
        for x, (body, _, _) in enumerate(self._objects):  # parked apart until placed
            pybullet.resetBasePositionAndOrientation(body, (100.0 + 10.0 * x, 100.0, 10.0),
                                                     (0, 0, 0, 1), physicsClientId=cid)
        self.camera.attach(self.arena_body, self.robot.body)

    def _place_objects(self, robot_xy: Tuple[float, float], only_goal: bool = False) -> None:
        """Place the ball(s) and distractions (at rest, random yaw for distractions).
        ``only_goal``: re-place the red ball only, keeping clear of everything else."""
        cid, rng = self._cid, self.np_random
        occupied = [(robot_xy[0], robot_xy[1], ROBOT.footprint)]
        todo = self._objects
        if only_goal:
            todo = self._objects[:1]
            for body, radius, _ in self._objects[1:]:
                p = pybullet.getBasePositionAndOrientation(body, physicsClientId=cid)[0]
                occupied.append((p[0], p[1], radius))
        for body, radius, rest_z in todo:
            x, y = sample_position(rng, self.placement, robot_xy, radius, occupied,
                                   TASK.uniform_half, TASK.polar_range, TASK.min_gap)
            occupied.append((x, y, radius))
            if body in (self.ball, self.blue):
                orn = (0.0, 0.0, 0.0, 1.0)
            else:
                orn = pybullet.getQuaternionFromEuler((0.0, 0.0, rng.uniform(-math.pi, math.pi)),
                                                      physicsClientId=cid)
            pybullet.resetBasePositionAndOrientation(body, (x, y, rest_z), orn,
                                                     physicsClientId=cid)
            pybullet.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=cid)


def _choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {tuple(choices)}")

"""The Pioneer 2DX-like differential-drive robot of the PlayGround.

The robot is ``assets/playground/pioneer2dx.urdf``: a chassis box, two driven wheels and a
frictionless caster (numbers in ``shared/spec/playground.md``). Wheel control is
applied *every physics sub-step* without a Python loop: PyBullet's built-in
``pdControlPlugin`` evaluates ``torque = clip(kp (q* - q) + kd (qdot* - qdot), +-F)`` inside
each ``stepSimulation``. With ``kp = 0, kd = 1, F = 1 N m`` that is exactly the original's
P controller ``clip(1.0 (target - omega), +-1)``; torque control ``a * 1 N m`` uses the
same formula aimed at the motors' top speed (``qdot* = +-30 rad/s, F = |a|``): exactly
``a`` N m while the wheel turns slower than ``30 - |a|`` rad/s in the commanded direction,
falling to 0 at 30 rad/s, as a DC motor's back-EMF caps its speed. (Without that cap,
``a * 1 N m`` spun airborne or slipping wheels up to PyBullet's 100 rad/s limit and drove
the robot past 4 m/s.) The plugin takes float32 arguments, so commands are rounded to
float32 (a relative 6e-8) on both paths. Both match a per-sub-step Python loop bit for bit (tested);
the Python loop is kept as a fallback when the plugin does not load. Measured on the shared
2-core machine, the plugin is only ~5% faster than the Python loop: physics dominates.

Collision model: chassis box, caster sphere and two frictionless "wheel guard" boxes on
the chassis link meet walls and objects; the wheels' sphere colliders touch the floor only.

Roll-over: a robot on two wheels and a frictionless caster tips over sideways when its
lateral acceleration exceeds about ``g d / (h cos b)``: ``d`` the distance of the centre of
mass from the line through a wheel's and the caster's ground contacts, ``h`` its height,
``b`` the angle between that line and the robot's x axis (30 deg). The acceleration is
capped by the wheels' grip, ``mu`` times the share of the weight on the wheels (78%; the
caster carries the rest and has no friction). With a uniform chassis box (``h = 0.143 m``,
``d = 0.116 m``) and wheel friction 2.0 the robot tipped at 0.93 g while its wheels could
hold 1.56 g, so hard turns at speed rolled it over (e.g. full speed ahead, then a spin).
Now the heavy parts sit low (``h = 0.111 m``, tipping at 1.20 g) and the wheel friction is
1.2 (grip 0.94 g): in a turn that is too hard the robot skids before it can tip.
"""
from __future__ import annotations

import functools
import math
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Tuple

import pybullet

from bullet_envs.sim import asset_path
from bullet_envs.playground.quiet import quiet_stdout
from bullet_envs.playground.scene import FLOOR_GROUP, WHEEL_GROUP


@dataclass(frozen=True)
class RobotConstants:
    """Pioneer 2DX numbers (metres, kilograms, seconds, radians)."""

    urdf: str = "playground/pioneer2dx.urdf"
    spawn_pos: Tuple[float, float, float] = (0.0, 0.0, 0.16)  # chassis centre, yaw 0
    wheel_radius: float = 0.11
    track: float = 0.34              # distance between the wheels
    torque_limit: float = 1.0        # N m per wheel
    max_wheel_speed: float = 30.0    # rad/s per unit action (velocity); top speed (torque)
    p_gain: float = 1.0              # N m per (rad/s), the original's P controller
    camera_fov_deg: float = 120.0    # horizontal field of view of the robot camera
    camera_near: float = 0.02
    camera_far: float = 16.0
    footprint: float = 0.3           # radius of a circle that holds chassis and wheels


ROBOT = RobotConstants()
CONTROLS = ("velocity", "torque")
_F32 = struct.Struct("2f")  # rounds two floats to float32 (the plugin's argument type)


@functools.lru_cache(maxsize=None)
def _camera_mount(urdf_file: str) -> Tuple[float, float, float]:
    """The ``camera_joint`` origin (x, y, z in the chassis frame) read from the URDF."""
    root = ET.parse(urdf_file).getroot()
    for joint in root.iter("joint"):
        if joint.get("name") == "camera_joint":
            origin = joint.find("origin")
            x, y, z = (float(v) for v in origin.get("xyz").split())
            return x, y, z
    raise ValueError(f"{urdf_file} has no camera_joint")


PD_SET = 1  # pdControlPlugin command: set (or replace) the controller of one joint


def load_pd_plugin(client: int) -> int:
    """Load PyBullet's pdControlPlugin into ``client``; its id, or -1 when unavailable."""
    try:
        return pybullet.loadPlugin("pdControlPlugin", physicsClientId=client)
    except pybullet.error:  # pragma: no cover - every pip build has it statically
        return -1


class Pioneer:
    """Loads the robot into a PyBullet client and drives its wheels.

    Args:
        client: PyBullet physics client id.
        control: "velocity" (target ``30 a`` rad/s through the torque-limited P controller)
            or "torque" (``a * 1`` N m, tapering to 0 as the wheel reaches 30 rad/s).
        plugin: id of the client's pdControlPlugin (:func:`load_pd_plugin`) to evaluate the
            controller inside PyBullet's sub-steps (fast); -1 uses a Python loop over
            sub-steps (the reference implementation, slower).
    """

    def __init__(self, client: int, control: str = "velocity", plugin: int = -1):
        if control not in CONTROLS:
            raise ValueError(f"unknown control {control!r}; choose one of {CONTROLS}")
        self.client = cid = client
        self.control = control
        urdf = asset_path(ROBOT.urdf)
        with quiet_stdout():
            self.body = pybullet.loadURDF(
                urdf, list(ROBOT.spawn_pos), [0, 0, 0, 1],
                flags=pybullet.URDF_MERGE_FIXED_LINKS | pybullet.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=cid)
        # PyBullet moves a body by its centre-of-mass frame, which the merged
        # drive_and_batteries link puts below the chassis centre: keep the offset to report
        # and set the chassis centre (the URDF base frame) instead.
        info = pybullet.getDynamicsInfo(self.body, -1, physicsClientId=cid)
        self._inertial = (tuple(info[3]), tuple(info[4]))  # COM frame in the chassis frame
        self._com_to_chassis = pybullet.invertTransform(*self._inertial)
        names = {pybullet.getJointInfo(self.body, j, physicsClientId=cid)[1].decode(): j
                 for j in range(pybullet.getNumJoints(self.body, physicsClientId=cid))}
        self.wheels = [names["left_wheel_joint"], names["right_wheel_joint"]]
        self.camera_mount = _camera_mount(urdf)
        for j in self.wheels:  # wheel spheres touch the floor only (see scene.py)
            pybullet.setCollisionFilterGroupMask(self.body, j, WHEEL_GROUP, FLOOR_GROUP,
                                                 physicsClientId=cid)
        for link in [-1] + self.wheels:  # no artificial damping: the controller does it all
            pybullet.changeDynamics(self.body, link, linearDamping=0.0, angularDamping=0.0,
                                    physicsClientId=cid)
        # Disable PyBullet's default velocity motors (they would brake the wheels).
        pybullet.setJointMotorControlArray(self.body, self.wheels, pybullet.VELOCITY_CONTROL,
                                           forces=[0.0, 0.0], physicsClientId=cid)
        self.plugin = plugin
        self.use_plugin = plugin >= 0
        if self.use_plugin:  # let the plugin see the bodies of this (re)built world
            pybullet.executePluginCommand(plugin, "", physicsClientId=cid)
        # hoisted call arguments of the hot path: [set, body, joint] per wheel
        self._plugin_ints = [[PD_SET, self.body, j] for j in self.wheels]
        self._target = [0.0, 0.0]
        self._force = [0.0, 0.0]
        self._py_torque = [0.0, 0.0]
        self.apply_action(0.0, 0.0)

    # --------------------------------------------------------------- control
    def apply_action(self, left: float, right: float) -> None:
        """Set the wheel command for the next env step: ``left``, ``right`` in [-1, 1]
        (already validated and clipped)."""
        lim, s = ROBOT.torque_limit, ROBOT.max_wheel_speed
        if self.control == "velocity":
            self._target[0], self._target[1] = s * left, s * right
            self._force[0] = self._force[1] = lim
        else:  # full speed in the commanded direction, torque limit |a| N m
            self._target[0] = math.copysign(s, left)
            self._target[1] = math.copysign(s, right)
            self._force[0], self._force[1] = abs(left) * lim, abs(right) * lim
        # The plugin takes float32 arguments: round the command the same way on both paths.
        self._target[:] = _F32.unpack(_F32.pack(*self._target))
        self._force[:] = _F32.unpack(_F32.pack(*self._force))
        if self.use_plugin:
            cmd, plugin, cid, kd = pybullet.executePluginCommand, self.plugin, self.client, ROBOT.p_gain
            # floats: desired q, desired qdot, kd, kp, max force (arguments by position: the
            # hot path, where PyBullet's keyword parsing costs ~0.2 us a call)
            cmd(plugin, "", self._plugin_ints[0], [0.0, self._target[0], kd, 0.0, self._force[0]],
                cid)
            cmd(plugin, "", self._plugin_ints[1], [0.0, self._target[1], kd, 0.0, self._force[1]],
                cid)

    def step_physics(self, substeps: int) -> None:
        """Run ``substeps`` physics steps with the current wheel command."""
        cid, step = self.client, pybullet.stepSimulation
        if self.use_plugin:
            for _ in range(substeps):
                step(cid)  # by position: ~0.2 us a call less than physicsClientId=cid
            return
        tau = self._py_torque
        for _ in range(substeps):  # reference path: the controller in Python
            states = pybullet.getJointStates(self.body, self.wheels, physicsClientId=cid)
            for i in range(2):
                err = self._target[i] - states[i][1]
                tau[i] = min(max(ROBOT.p_gain * err, -self._force[i]), self._force[i])
            pybullet.setJointMotorControlArray(self.body, self.wheels, pybullet.TORQUE_CONTROL,
                                               forces=tau, physicsClientId=cid)
            step(physicsClientId=cid)

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Back to the origin, yaw 0, at rest; wheel angles 0; zero command."""
        cid = self.client
        pos, orn = pybullet.multiplyTransforms(ROBOT.spawn_pos, (0, 0, 0, 1), *self._inertial)
        pybullet.resetBasePositionAndOrientation(self.body, pos, orn, physicsClientId=cid)
        pybullet.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for j in self.wheels:
            pybullet.resetJointState(self.body, j, 0.0, 0.0, physicsClientId=cid)
        self.apply_action(0.0, 0.0)

    def stop(self) -> None:
        """Zero the chassis and wheel velocities (pose and wheel angles unchanged)."""
        cid = self.client
        pybullet.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for j, (q, _, _, _) in zip(self.wheels, pybullet.getJointStates(
                self.body, self.wheels, physicsClientId=cid)):
            pybullet.resetJointState(self.body, j, q, 0.0, physicsClientId=cid)

    def com_pose(self):
        """((x, y, z), (qx, qy, qz, qw)) of the robot body's centre-of-mass frame (chassis
        and merged links, not counting the wheels)."""
        return pybullet.getBasePositionAndOrientation(self.body, physicsClientId=self.client)

    def pose(self):
        """((x, y, z), (qx, qy, qz, qw)) of the chassis centre (the box centre)."""
        pos, orn = pybullet.getBasePositionAndOrientation(self.body, self.client)
        return pybullet.multiplyTransforms(pos, orn, *self._com_to_chassis)

    def velocity(self):
        """((vx, vy, vz), (wx, wy, wz)) of the chassis centre in the world frame (m/s,
        rad/s)."""
        return self.pose_velocity()[1]

    def pose_velocity(self):
        """``(pose(), velocity())`` from one read of the base state (what the env observes
        every step; the same numbers as the two calls)."""
        cid = self.client
        com, orn = pybullet.getBasePositionAndOrientation(self.body, cid)
        pose = pybullet.multiplyTransforms(com, orn, *self._com_to_chassis)
        v, w = pybullet.getBaseVelocity(self.body, cid)
        pos = pose[0]
        rx, ry, rz = pos[0] - com[0], pos[1] - com[1], pos[2] - com[2]
        return pose, ((v[0] + w[1] * rz - w[2] * ry, v[1] + w[2] * rx - w[0] * rz,
                       v[2] + w[0] * ry - w[1] * rx), tuple(w))

    def wheel_states(self):
        """((q_left, qdot_left), (q_right, qdot_right)) in rad and rad/s."""
        (ql, vl, _, _), (qr, vr, _, _) = pybullet.getJointStates(self.body, self.wheels,
                                                                 self.client)
        return (ql, vl), (qr, vr)

    def camera_frame(self, pos, orn):
        """``(eye, forward, up)`` of the robot camera for the chassis pose ``(pos, orn)``:
        the camera position and the chassis x (forward) and z (up) axes, world frame."""
        rot = pybullet.getMatrixFromQuaternion(orn)
        mx, my, mz = self.camera_mount
        # columns of rot: chassis x (forward), y (left), z (up) axes in the world frame
        eye = (pos[0] + rot[0] * mx + rot[1] * my + rot[2] * mz,
               pos[1] + rot[3] * mx + rot[4] * my + rot[5] * mz,
               pos[2] + rot[6] * mx + rot[7] * my + rot[8] * mz)
        return eye, (rot[0], rot[3], rot[6]), (rot[2], rot[5], rot[8])

    def camera_matrices(self, pos, orn):
        """View matrix of the robot camera for the chassis pose ``(pos, orn)``."""
        (ex, ey, ez), (fx, fy, fz), up = self.camera_frame(pos, orn)
        return pybullet.computeViewMatrix([ex, ey, ez], [ex + fx, ey + fy, ez + fz],
                                          list(up), physicsClientId=self.client)

"""The Fetch robot of the PyBullet Fetch tasks: gripper control and the visible arm.

Physics: the gripper (``assets/fetch/fetch_gripper.urdf``: a palm whose base frame is the
grip site, and two prismatic fingers) is a free body held pointing down by a fixed
constraint (the "weld") to the world. Fetch's target is ``grip_pos + 0.05 * a[:3]``
(clipped to the arm's reach); like MuJoCo's soft mocap weld on Fetch's arm, the grip
follows a damped spring towards it from its position and velocity at the start of the
step (``weld_omega``, ``weld_damping``: 0.029 m in a first full-action step in free
space, 0.032 m per step after, fastest early in each step): the weld's pivot runs along
the spring's path over the physics sub-steps, and its force is capped, so contacts
(table, object) stop the gripper. The fingers are position motors (0..0.05 m each), kept
symmetric by a gear.

Visuals: when an env renders, the full Fetch (``assets/fetch/fetch.urdf``: base, torso
lift, 7-DOF arm, gripper, fingers) is loaded without collisions and its joints are set
by inverse kinematics so that its ``grip`` link sits on the simulated gripper, with the
fingers copied from the simulation. The arm costs nothing while an env does not render.
"""
from __future__ import annotations

import cmath
import math
from typing import Optional, Sequence, Tuple

import pybullet

from bullet_envs.sim import BulletSim

# Fetch arm geometry used for the reach limit (metres; see assets/fetch/build_urdf.py).
ARM_SCALE = 1.3   # upper arm and forearm length / the real Fetch's (see build_urdf.py)
PAN_AXIS = (-0.086875 + 0.119525, 0.0)          # shoulder pan axis, from the base (x, y)
SHOULDER_HEIGHT = 0.37743 + 0.34858 + 0.06       # shoulder lift joint height, torso down
SHOULDER_RADIUS = 0.117                          # shoulder lift joint off the pan axis
TORSO_TRAVEL = 0.386
ARM_REACH = ARM_SCALE * (0.219 + 0.133 + 0.197 + 0.1245)  # shoulder lift -> wrist flex
REACH = ARM_REACH - 0.01                         # the wrist is kept between these two
INNER_REACH = 0.30                               # distances from the shoulder lift joint
WRIST_TO_GRIP = 0.1385 + 0.16645 + 0.0635        # wrist flex -> grip site (pointing down)
MIN_FORWARD = 0.45                               # grip at least this far in front of the base
MAX_HEIGHT = 0.90                                # grip at most this high above the floor
MIN_HEIGHT = 0.06                                # and at least this high (a fallen object
                                                 # fits under the fingers)

# Gripper pointing down: the arm's gripper_link x axis (approach) along world -z, its y
# axis (finger slide) along world y. The simulated gripper's frame is world-aligned.
ARM_GRIPPER_DOWN = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))
IDENTITY = (0.0, 0.0, 0.0, 1.0)

# A Fetch-like rest posture for the null-space IK: torso down, elbow up, wrist down.
_REST_ARM = (0.0, 0.0, -0.6, 0.0, 1.6, 0.0, 0.6, 0.0)
_ROLL_LIMITS = {"upperarm_roll_joint": (-1.2, 1.2), "forearm_roll_joint": (-1.2, 1.2),
                "wrist_roll_joint": (-math.pi, math.pi)}


def spring_transition(omega: float, damping: float, h: float):
    """The exact transition over ``h`` seconds of ``x'' = -omega^2 x - damping x'``:
    ``((a, b), (c, d))`` with ``(x, x')(t + h) = ((a, b), (c, d)) (x, x')(t)``."""
    if not (omega > 0 and damping >= 0 and h > 0):
        raise ValueError(f"spring needs omega > 0, damping >= 0, h > 0; got {omega}, "
                         f"{damping}, {h}")
    w2 = omega * omega
    disc = cmath.sqrt(damping * damping - 4.0 * w2)
    r1, r2 = (-damping + disc) / 2.0, (-damping - disc) / 2.0
    if abs(r1 - r2) < 1e-9 * omega:   # critically damped: e^{rh} (I + (A - r I) h)
        r = r1.real
        e = math.exp(r * h)
        return ((e * (1.0 - r * h), e * h), (-w2 * e * h, e * (1.0 + (-damping - r) * h)))
    e1, e2 = cmath.exp(r1 * h), cmath.exp(r2 * h)
    # Sylvester: e^{Ah} = (e1 (A - r2 I) - e2 (A - r1 I)) / (r1 - r2), A = ((0, 1), (-w2, -c))
    k = 1.0 / (r1 - r2)
    a = (e1 * (-r2) - e2 * (-r1)) * k
    b = (e1 - e2) * k
    c = (e1 - e2) * (-w2) * k
    d = (e1 * (-damping - r2) - e2 * (-damping - r1)) * k
    return ((a.real, b.real), (c.real, d.real))


class FetchRobot:
    """Fetch gripper control on one :class:`BulletSim`.

    Args:
        sim: the simulation.
        base_pos: world position of the Fetch base (x, y, z), metres.
        grip_pos: grip-site position after set-up, metres.
        block_gripper: hold the fingers closed (Reach, Push, Slide).
        move_scale: metres of target offset per unit action (0.05 in Fetch).
        follow: fraction of the way to the target the grip is led in one step (the
            constant-speed lead: without ``weld_omega``, and for the first step from a
            set-up that pressed the fingers into the table).
        carry: fraction of the last step's grip displacement added to that lead.
        press_hold: sideways travel (m) held back in the first step when the set-up leaves
            the fingertips below the table top (:meth:`set_table`).
        weld_force: force limit of the gripper constraint, N.
        finger_force: force limit of each finger motor, N.
        finger_open_speed, finger_close_speed: finger speed limits, m/s.
        finger_friction, finger_spinning_friction: PyBullet friction coefficients.
        finger_restitution: PyBullet restitution of the palm and fingers.
        weld_omega, weld_damping: when ``weld_omega`` is given, the grip follows a
            second-order spring instead of ``follow`` / ``carry``: within each step the
            weld's pivot runs along ``x'' = weld_omega^2 (target - x) - weld_damping x'``
            from the grip's position and velocity at the start of the step, as MuJoCo's
            soft mocap weld moves Fetch-v4's grip (1/s^2 and 1/s).
    """

    FINGER_MAX = 0.05
    PRESS_HOLD_FRACTION = 0.6   # of the first step's sideways lead, at most press_hold
    PRESS_LIFT = 0.5            # a first step lifting at this action (or more) is not held
    FINGER_GEAR_FORCE = 1000.0   # N
    IK_ROUNDS = 20
    FINGER_GAIN = 0.5

    def __init__(self, sim: BulletSim, base_pos: Sequence[float], grip_pos: Sequence[float],
                 block_gripper: bool, move_scale: float = 0.05, follow: float = 0.63,
                 carry: float = 0.075, press_hold: float = 0.008,
                 weld_force: float = 300.0, finger_force: float = 200.0,
                 finger_open_speed: float = 1.0, finger_close_speed: float = 0.5,
                 finger_friction: float = 1.0, finger_spinning_friction: float = 0.0,
                 finger_restitution: float = 0.0, weld_omega: Optional[float] = None,
                 weld_damping: float = 0.0):
        self.sim = sim
        self.cid = sim.client._client
        self.base_pos = tuple(float(v) for v in base_pos)
        self.initial_grip_pos = tuple(float(v) for v in grip_pos)
        self.block_gripper = bool(block_gripper)
        self.move_scale = float(move_scale)
        self.follow = float(follow)
        self.carry = float(carry)
        self.press_hold = float(press_hold)
        self.start_pressed = False
        self.weld_force = float(weld_force)
        self.finger_force = float(finger_force)
        self.finger_open_speed = float(finger_open_speed)
        self.finger_close_speed = float(finger_close_speed)
        self.weld_omega = None if weld_omega is None else float(weld_omega)
        self.weld_damping = float(weld_damping)
        self._spring = (None if weld_omega is None else
                        spring_transition(self.weld_omega, self.weld_damping, sim.timestep))

        p = sim.p
        self.body = sim.load_urdf("fetch/fetch_gripper.urdf", base_pos=self.initial_grip_pos,
                                  base_orn=IDENTITY)
        self.fingers = (0, 1)  # right, left
        for link in (-1, 0, 1):
            p.changeDynamics(self.body, link, lateralFriction=finger_friction,
                             spinningFriction=finger_spinning_friction if link >= 0 else 0.0,
                             rollingFriction=0.0, restitution=finger_restitution,
                             linearDamping=0.0, angularDamping=0.0)
        for j in self.fingers:
            p.changeDynamics(self.body, j, jointLowerLimit=0.0, jointUpperLimit=self.FINGER_MAX)
        # Fetch-v4's fingers are two stiff position actuators (kp 30,000 N/m each) with the
        # same target, so a held cube pushed sideways hardly moves them off centre. Two
        # force-capped PyBullet motors squeezing a cube both saturate and let the pair
        # slide sideways; a gear (q_right = q_left) keeps them centred instead.
        self.finger_gear = p.createConstraint(self.body, 0, self.body, 1, pybullet.JOINT_GEAR,
                                              (0, 1, 0), (0, 0, 0), (0, 0, 0))
        p.changeConstraint(self.finger_gear, gearRatio=-1, erp=0.2,
                           maxForce=self.FINGER_GEAR_FORCE)
        self.weld = p.createConstraint(self.body, -1, -1, -1, pybullet.JOINT_FIXED, (0, 0, 0),
                                       (0, 0, 0), self.initial_grip_pos,
                                       childFrameOrientation=IDENTITY)

        # Shoulder segment (over the torso travel) for the reach limit.
        bx, by, bz = self.base_pos
        self._shoulder = (bx + PAN_AXIS[0], by + PAN_AXIS[1], bz + SHOULDER_HEIGHT)
        self._min_x = bx + MIN_FORWARD
        self._max_z = bz + MAX_HEIGHT
        self._min_z = bz + MIN_HEIGHT

        # Bound calls (the step is the hot path).
        self._change_constraint = pybullet.changeConstraint
        self._step_sim = pybullet.stepSimulation
        self._motor = pybullet.setJointMotorControl2
        self._base_state = pybullet.getBasePositionAndOrientation
        self._base_vel = pybullet.getBaseVelocity
        self._joint_states = pybullet.getJointStates
        self._finger_target = None
        self._last_fingers = (0.0, 0.0)
        self.arm: Optional[int] = None
        self.table: Optional[Tuple[float, float, float, float, float]] = None
        self.reset()

    def set_table(self, center: Sequence[float], half: Sequence[float], top: float,
                  tip_below_grip: float, margin: float = 0.02) -> None:
        """Keep the weld's pivot above a table top (metres): while it is within
        ``half + margin`` of ``center`` (xy), its z is at least ``top + tip_below_grip``
        (the fingertips on the table). Pushing harder would only press the fingers into
        the table (PyBullet's contacts give way by several mm against the weld)."""
        self.table = (float(center[0]), float(center[1]), float(half[0]) + margin,
                      float(half[1]) + margin, float(top) + float(tip_below_grip))
        gx, gy, gz = self.initial_grip_pos
        self.start_pressed = (abs(gx - center[0]) < self.table[2]
                              and abs(gy - center[1]) < self.table[3] and gz < self.table[4])
        self._pressed = self.start_pressed

    # ------------------------------------------------------------------ control
    def reset(self) -> None:
        """Put the weld target and finger motors back to the set-up (the body state itself
        is restored by the env's saved state)."""
        self._change_constraint(self.weld, self.initial_grip_pos, IDENTITY,
                                maxForce=self.weld_force, physicsClientId=self.cid)
        self._finger_target = None
        self._last_grip = None
        self._pressed = self.start_pressed
        self._set_fingers(0.0, 0.0, self.finger_close_speed)

    def _set_fingers(self, right: float, left: float, speed: float) -> None:
        target = (right, left, speed)
        if target == self._finger_target:
            return
        self._finger_target = target
        motor, body, cid = self._motor, self.body, self.cid
        force = self.finger_force * (4.0 if self.block_gripper else 1.0)
        motor(body, 0, pybullet.POSITION_CONTROL, targetPosition=right, force=force,
              maxVelocity=speed, positionGain=self.FINGER_GAIN, physicsClientId=cid)
        motor(body, 1, pybullet.POSITION_CONTROL, targetPosition=left, force=force,
              maxVelocity=speed, positionGain=self.FINGER_GAIN, physicsClientId=cid)

    def clip_to_reach(self, x: float, y: float, z: float) -> Tuple[float, float, float]:
        """Clip a grip-site target (metres) to what the Fetch arm can reach with the gripper
        pointing down: the wrist (``WRIST_TO_GRIP`` above the grip) between ``INNER_REACH``
        and ``REACH`` from the shoulder-lift joint (``SHOULDER_RADIUS`` from the pan axis
        towards the wrist, raised by the torso by up to ``TORSO_TRAVEL``), the grip at
        least ``MIN_FORWARD`` in front of the base and between ``MIN_HEIGHT`` and
        ``MAX_HEIGHT`` above the floor."""
        if x < self._min_x:
            x = self._min_x
        if z > self._max_z:
            z = self._max_z
        elif z < self._min_z:
            z = self._min_z
        px, py, sz = self._shoulder
        wz = z + WRIST_TO_GRIP
        cz = min(max(wz, sz), sz + TORSO_TRAVEL)   # nearest shoulder height
        hx, hy = x - px, y - py
        h = math.sqrt(hx * hx + hy * hy)
        r, dz = h - SHOULDER_RADIUS, wz - cz
        d2 = r * r + dz * dz
        if d2 > REACH * REACH or d2 < INNER_REACH * INNER_REACH:
            s = (REACH if d2 > REACH * REACH else INNER_REACH) / math.sqrt(d2)
            hs = (SHOULDER_RADIUS + r * s) / h
            x, y, z = px + hx * hs, py + hy * hs, cz + dz * s - WRIST_TO_GRIP
        return x, y, z

    def step(self, grip_pos: Sequence[float], ax: float, ay: float, az: float, ag: float,
             substeps: int) -> None:
        """Apply an already clipped action (floats in [-1, 1]) and run ``substeps`` physics
        steps.

        The target is ``grip_pos + move_scale * a[:3]`` (clipped to the arm's reach), as
        in Fetch. Like MuJoCo's soft weld on Fetch's arm, the grip covers ``follow`` of the
        way to it in one step, plus ``carry`` times its displacement in the last step (the
        arm's momentum): the weld's pivot slides there at constant speed over the
        sub-steps, so the gripper moves smoothly and stops against what it touches (the
        weld force is capped). Over the table the pivot stops at the height where the
        fingertips touch its top (:meth:`set_table`), so the fingers land on it at speed
        but are not pressed into it."""
        s = self.move_scale
        gx, gy, gz = grip_pos
        tx, ty, tz = self.clip_to_reach(gx + ax * s, gy + ay * s, gz + az * s)
        f = self.follow
        px, py, pz = gx + (tx - gx) * f, gy + (ty - gy) * f, gz + (tz - gz) * f
        last = self._last_grip
        if last is not None:
            c = self.carry
            px += (gx - last[0]) * c
            py += (gy - last[1]) * c
            pz += (gz - last[2]) * c
        self._last_grip = (gx, gy, gz)
        tb = self.table
        lift_at_once = False
        if self._pressed:
            # The first step from a set-up that left the fingertips pressed into the table.
            # In Fetch-v4 the compressed contact pushes the grip up by half the depth on
            # top of the commanded motion (up to a full action's step), and its pressure
            # holds the first millimetres of sideways motion (less when the step lifts).
            # Here the pivot lifts the fingers out of the table at once, and the hold
            # shortens its sideways path.
            self._pressed = False
            lead_z = pz - gz
            pop = max(min(lead_z + 0.5 * (tb[4] - gz), self.follow * s), lead_z)
            pz = max(gz + pop, tb[4])
            lift_at_once = True
            lx, ly = px - gx, py - gy
            lead = math.sqrt(lx * lx + ly * ly)
            if lead > 0.0:
                lost = min(self.press_hold, self.PRESS_HOLD_FRACTION * lead) * max(
                    0.0, 1.0 - az / self.PRESS_LIFT)
                px, py = gx + lx * (1.0 - lost / lead), gy + ly * (1.0 - lost / lead)
        elif (tb is not None and pz < tb[4] and abs(px - tb[0]) < tb[2]
              and abs(py - tb[1]) < tb[3]):
            pz = tb[4]
        inv = 1.0 / substeps
        dx, dy, dz = (px - gx) * inv, (py - gy) * inv, (pz - gz) * inv
        if not self.block_gripper:
            # As Fetch's position actuators: target = current opening + a[3], clipped.
            q = self._last_fingers
            fmax = self.FINGER_MAX
            r = min(max(q[0] + ag, 0.0), fmax)
            l = min(max(q[1] + ag, 0.0), fmax)
            speed = self.finger_open_speed if ag > 0.0 else self.finger_close_speed
            self._set_fingers(r, l, speed)
        if self._spring is not None and not lift_at_once:
            self._spring_path(gx, gy, gz, tx, ty, tz, substeps)
            return
        change, step, weld, cid = self._change_constraint, self._step_sim, self.weld, self.cid
        force = self.weld_force
        if lift_at_once:   # out of the table in the first sub-step, then along the path
            gz = max(gz, tb[4])
            dz = (pz - gz) * inv
        for k in range(1, substeps + 1):
            change(weld, (gx + dx * k, gy + dy * k, gz + dz * k), IDENTITY, maxForce=force,
                   physicsClientId=cid)
            step(physicsClientId=cid)

    def _spring_path(self, gx, gy, gz, tx, ty, tz, substeps: int) -> None:
        """Lead the weld's pivot along the spring's free path from the grip's position and
        velocity towards the step's target (kept above the table top), one point per
        sub-step."""
        (a, b), (c, d) = self._spring
        vx, vy, vz = self._base_vel(self.body, physicsClientId=self.cid)[0]
        ex, ey, ez = gx - tx, gy - ty, gz - tz
        change, step, weld, cid = self._change_constraint, self._step_sim, self.weld, self.cid
        force = self.weld_force
        tb = self.table
        for _ in range(substeps):
            ex, vx = a * ex + b * vx, c * ex + d * vx
            ey, vy = a * ey + b * vy, c * ey + d * vy
            ez, vz = a * ez + b * vz, c * ez + d * vz
            px, py, pz = tx + ex, ty + ey, tz + ez
            if (tb is not None and pz < tb[4] and abs(px - tb[0]) < tb[2]
                    and abs(py - tb[1]) < tb[3]):
                pz = tb[4]
            change(weld, (px, py, pz), IDENTITY, maxForce=force, physicsClientId=cid)
            step(physicsClientId=cid)

    # ------------------------------------------------------------------- state
    def read(self):
        """Grip pos (3,), grip linear velocity (3,) in m/s, finger positions (2,) in m and
        finger velocities (2,) in m/s, as tuples."""
        cid = self.cid
        pos = self._base_state(self.body, physicsClientId=cid)[0]
        vel = self._base_vel(self.body, physicsClientId=cid)[0]
        (qr, vr, _, _), (ql, vl, _, _) = self._joint_states(self.body, self.fingers,
                                                            physicsClientId=cid)
        self._last_fingers = (qr, ql)
        return pos, vel, (qr, ql), (vr, vl)

    # ----------------------------------------------------------------- visuals
    def _load_arm(self) -> None:
        p = self.sim.p
        self.arm = self.sim.load_urdf("fetch/fetch.urdf", base_pos=self.base_pos, fixed=True)
        n = p.getNumJoints(self.arm)
        self._arm_movable = []
        lower, upper, ranges = [], [], []
        for j in range(n):
            info = p.getJointInfo(self.arm, j)
            name = info[1].decode()
            if name == "grip_site":
                self._arm_grip_link = j
            if name == "r_gripper_finger_joint":
                self._arm_r = j
            if name == "l_gripper_finger_joint":
                self._arm_l = j
            if info[2] != pybullet.JOINT_FIXED:
                self._arm_movable.append(j)
                lo, hi = info[8], info[9]
                if hi < lo:  # continuous roll joints: keep the IK near an elbow-up posture
                    lo, hi = _ROLL_LIMITS.get(name, (-math.pi, math.pi))
                lower.append(lo)
                upper.append(hi)
                ranges.append(hi - lo)
        for j in range(-1, n):
            p.setCollisionFilterGroupMask(self.arm, j, 0, 0)
        rest = list(_REST_ARM) + [0.0, 0.0]
        self._ik_limits = (lower, upper, ranges, rest)
        # Hold every arm joint where it is put (no swinging between renders).
        p.setJointMotorControlArray(self.arm, self._arm_movable, pybullet.VELOCITY_CONTROL,
                                    targetVelocities=[0.0] * len(self._arm_movable),
                                    forces=[1000.0] * len(self._arm_movable))
        for j, q in zip(self._arm_movable, rest):
            p.resetJointState(self.arm, j, q)

    def sync_arm(self) -> float:
        """Pose the visible arm on the simulated gripper (for rendering). Returns the
        remaining distance (m) between the arm's grip link and the simulated grip site."""
        p = self.sim.p
        if self.arm is None:
            self._load_arm()
        pos, _, fingers, _ = self.read()
        lower, upper, ranges, rest = self._ik_limits
        # Start from the rest posture each time, so that the drawn arm is a function of
        # the gripper position alone (renders do not depend on the render history).
        for j, v in zip(self._arm_movable, rest):
            p.resetJointState(self.arm, j, v)
        err = float("inf")
        for k in range(self.IK_ROUNDS):
            if k < 3:  # posture-keeping (null-space) rounds, then plain damped least squares
                q = p.calculateInverseKinematics(
                    self.arm, self._arm_grip_link, pos, ARM_GRIPPER_DOWN, lowerLimits=lower,
                    upperLimits=upper, jointRanges=ranges, restPoses=rest,
                    maxNumIterations=100, residualThreshold=1e-6)
            else:
                q = p.calculateInverseKinematics(
                    self.arm, self._arm_grip_link, pos, ARM_GRIPPER_DOWN,
                    maxNumIterations=100, residualThreshold=1e-6)
            for j, v, lo, hi in zip(self._arm_movable, q, lower, upper):
                p.resetJointState(self.arm, j, min(max(v, lo), hi))
            got = p.getLinkState(self.arm, self._arm_grip_link, computeForwardKinematics=True)
            err = math.dist(got[4], pos)
            if err < 2e-4:
                break
        p.resetJointState(self.arm, self._arm_r, fingers[0])
        p.resetJointState(self.arm, self._arm_l, fingers[1])
        return err

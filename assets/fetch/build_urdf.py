"""Generate the Fetch URDFs in this folder (run: ``python assets/fetch/build_urdf.py``).

Two files share one set of gripper numbers so that they stay consistent:

``fetch.urdf``
    The Fetch robot: fixed mobile base, torso lift, the 7-DOF arm (shoulder pan, shoulder
    lift, upperarm roll, elbow flex, forearm roll, wrist flex, wrist roll), the gripper
    link and two prismatic fingers, plus a fixed ``grip`` link at the grip site (between
    the fingertips). Joint origins follow the real Fetch (fetch_description) kinematics,
    except that the upper arm and forearm are ``ARM_SCALE`` = 1.3 times longer: Fetch-v4's
    soft weld lets the real-size arm tilt its gripper to reach about 0.9 m in front of the
    shoulder, while here the gripper stays pointing down, so the arm needs the extra
    length to cover the same workspace (and the elbow folds to +-2.6 rad instead of
    +-2.251 so that the longer arm still reaches close to the body). Shapes are simple
    boxes and cylinders in Fetch grey/white. The envs use it to show the arm (its joints
    are set by IK so that its ``grip`` link sits on the simulated gripper).

``fetch_gripper.urdf``
    The physical gripper the envs simulate: a floating palm whose link frame *is* the grip
    site (world-aligned when the gripper points down: +z up, fingers sliding along +-y)
    and two prismatic fingers 0..0.05 m. It carries collision shapes only (plus a
    hidden speck as visual) because the arm model above draws the gripper.

Gripper numbers (metres), from Fetch-v4's MJCF (gymnasium-robotics
``envs/assets/fetch/robot.xml``, read with the gripper pointing down):

* fingers: boxes of half-size 0.0385 (along the approach axis, i.e. vertical) x 0.007
  (along the slide axis) x 0.0135; each finger body sits 0.0159 off the axis with its box
  0.008 back towards it, so the box centres are 0.0079 off the axis at q = 0 (inner faces
  0.0018 apart); the box centres are 0.02 above the grip site (``robot0:grip`` is 0.02
  in front of the finger bodies), so the fingertips are 0.0185 below it;
* palm: ``robot0:gripper_link`` is a mesh whose convex hull (what MuJoCo collides) spans
  x -0.040..0.039, y -0.063..0.063 and 0.052..0.174 above the grip site; a box of that
  extent stands in for it;
* masses: the gripper link is 1.5175 kg in Fetch-v4; its fingers are 4 kg each there,
  but they ride on a slide joint with armature 100 and damping 1000 inside an arm held by
  a stiff weld, which a free-floating PyBullet gripper cannot copy, so their mass here is
  chosen for the solver (see ``FINGER_MASS``).
"""
from __future__ import annotations

import os

HERE = os.path.dirname(os.path.abspath(__file__))

WHITE = "0.92 0.92 0.90 1"
GREY = "0.45 0.47 0.50 1"
DARK = "0.22 0.23 0.25 1"

# ---------------------------------------------------------------- gripper numbers
FINGER_HALF = (0.0385, 0.007, 0.0135)   # (approach, slide, width) half extents
FINGER_Y0 = round(0.0159 - 0.008, 6)    # finger box centre offset from the axis at q = 0
FINGER_TRAVEL = 0.05                    # joint range 0 .. 0.05 m per finger
TIP_TO_SITE = round(0.0385 - 0.02, 6)  # grip site height above the fingertips (0.0185)
PALM_HALF = (0.061, 0.063, 0.0395)      # (approach, slide, width) half extents of the palm
PALM_BOTTOM = 0.052                     # palm bottom above the grip site
PALM_X = -0.0005                        # palm centre along the width axis (world x)
FINGER_MASS = 1.0                       # heavy enough that 20 solver iterations hold a
                                        # 2 kg cube (finger/cube mass ratio)
PALM_MASS = 1.5175
ARM_SCALE = 1.3                        # upper arm and forearm length / the real Fetch's
ELBOW_LIMIT = 2.6                       # elbow flex range +-, rad (real Fetch: 2.251)


def _box(size, xyz="0 0 0", rpy="0 0 0"):
    return (f'<origin xyz="{xyz}" rpy="{rpy}"/>'
            f'<geometry><box size="{size[0]} {size[1]} {size[2]}"/></geometry>')


def _cyl(radius, length, xyz="0 0 0", rpy="0 0 0"):
    return (f'<origin xyz="{xyz}" rpy="{rpy}"/>'
            f'<geometry><cylinder radius="{radius}" length="{length}"/></geometry>')


def _inertial(mass, xyz="0 0 0", i=1e-3):
    return (f'<inertial><origin xyz="{xyz}"/><mass value="{mass}"/>'
            f'<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>')


def _link(name, visuals=(), collisions=(), mass=0.5, inertia=1e-3):
    vis = "".join(f'<visual>{g}<material name="{name}_m{k}"><color rgba="{c}"/></material>'
                  f'</visual>' for k, (g, c) in enumerate(visuals))
    col = "".join(f"<collision>{g}</collision>" for g in collisions)
    return f'  <link name="{name}">{_inertial(mass, i=inertia)}{vis}{col}</link>\n'


def _joint(name, kind, parent, child, xyz, axis="0 0 1", lower=None, upper=None,
           effort=100.0, velocity=2.0):
    limit = ""
    if kind in ("revolute", "prismatic"):
        limit = (f'<limit lower="{lower}" upper="{upper}" effort="{effort}" '
                 f'velocity="{velocity}"/>')
    elif kind == "continuous":
        limit = f'<limit effort="{effort}" velocity="{velocity}"/>'
    ax = f'<axis xyz="{axis}"/>' if kind != "fixed" else ""
    return (f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="0 0 0"/>{ax}{limit}'
            f'<dynamics damping="1.0"/></joint>\n')


def fetch_urdf() -> str:
    """The full Fetch (visual model; collisions are disabled by the env)."""
    fx, fy, fz = FINGER_HALF
    px, py, pz = PALM_HALF
    out = ['<?xml version="1.0"?>\n<robot name="fetch">\n']
    # Mobile base (fixed in these tasks), torso and head, in the base frame.
    out.append(_link("base_link", [
        (_cyl(0.28, 0.34, "0 0 0.19"), WHITE),
        (_cyl(0.29, 0.04, "0 0 0.02"), DARK),
        (_box((0.16, 0.32, 0.38), "-0.10 0 0.55"), GREY),     # torso fixed column
    ], mass=50.0, inertia=1.0))
    out.append(_link("torso_lift_link", [
        (_box((0.26, 0.30, 0.50), "-0.05 0 0.17"), WHITE),
        (_box((0.22, 0.26, 0.14), "0.0 0 0.72"), WHITE),      # head
        (_box((0.06, 0.14, 0.04), "0.11 0 0.74"), DARK),      # head "eyes"
        (_cyl(0.06, 0.12, "0.03 0 0.60"), GREY),              # neck
    ], mass=10.0, inertia=0.1))
    out.append(_joint("torso_lift_joint", "prismatic", "base_link", "torso_lift_link",
                      "-0.086875 0 0.37743", "0 0 1", 0.0, 0.386, 450.0, 0.1))
    # Arm links: each drawn as a cylinder along its x axis (or a joint housing).
    rz = "0 0 0"
    ry = "0 1.5708 0"
    out.append(_link("shoulder_pan_link", [
        (_cyl(0.065, 0.12, "0.0 0 0.0", rz), GREY),
        (_box((0.14, 0.11, 0.10), "0.06 0 0.06"), WHITE)], mass=2.5))
    out.append(_joint("shoulder_pan_joint", "revolute", "torso_lift_link", "shoulder_pan_link",
                      "0.119525 0 0.34858", "0 0 1", -1.6056, 1.6056, 33.82, 1.256))
    out.append(_link("shoulder_lift_link", [
        (_cyl(0.06, 0.12, "0 0 0", "1.5708 0 0"), GREY),
        (_cyl(0.055, 0.219 * ARM_SCALE - 0.05, f"{0.219 * ARM_SCALE / 2 + 0.02} 0 0", ry),
         WHITE)], mass=2.6))
    out.append(_joint("shoulder_lift_joint", "revolute", "shoulder_pan_link",
                      "shoulder_lift_link", "0.117 0 0.06", "0 1 0", -1.221, 1.518,
                      131.76, 1.454))
    k = ARM_SCALE
    up1, up2, fo1, fo2 = 0.219 * k, 0.133 * k, 0.197 * k, 0.1245 * k
    out.append(_link("upperarm_roll_link", [
        (_cyl(0.055, up2 + 0.01, f"{up2 / 2} 0 0", ry), WHITE),
        (_cyl(0.05, 0.06, f"{up2} 0 0", "1.5708 0 0"), GREY)], mass=2.3))
    out.append(_joint("upperarm_roll_joint", "continuous", "shoulder_lift_link",
                      "upperarm_roll_link", f"{up1} 0 0", "1 0 0", effort=76.94,
                      velocity=1.571))
    out.append(_link("elbow_flex_link", [
        (_cyl(0.05, 0.06, "0 0 0", "1.5708 0 0"), GREY),
        (_cyl(0.05, fo1 - 0.03, f"{fo1 / 2 + 0.015} 0 0", ry), WHITE)], mass=2.1))
    out.append(_joint("elbow_flex_joint", "revolute", "upperarm_roll_link", "elbow_flex_link",
                      f"{up2} 0 0", "0 1 0", -ELBOW_LIMIT, ELBOW_LIMIT, 66.18, 1.521))
    out.append(_link("forearm_roll_link", [
        (_cyl(0.045, fo2, f"{fo2 / 2} 0 0", ry), WHITE),
        (_cyl(0.045, 0.05, f"{fo2} 0 0", "1.5708 0 0"), GREY)], mass=1.6))
    out.append(_joint("forearm_roll_joint", "continuous", "elbow_flex_link",
                      "forearm_roll_link", f"{fo1} 0 0", "1 0 0", effort=29.35, velocity=1.571))
    out.append(_link("wrist_flex_link", [
        (_cyl(0.045, 0.05, "0 0 0", "1.5708 0 0"), GREY),
        (_cyl(0.042, 0.10, "0.075 0 0", ry), WHITE)], mass=1.6))
    out.append(_joint("wrist_flex_joint", "revolute", "forearm_roll_link", "wrist_flex_link",
                      f"{fo2} 0 0", "0 1 0", -2.16, 2.16, 25.7, 2.268))
    out.append(_link("wrist_roll_link", [
        (_cyl(0.04, 0.06, "0.03 0 0", ry), GREY)], mass=0.8))
    out.append(_joint("wrist_roll_joint", "continuous", "wrist_flex_link", "wrist_roll_link",
                      "0.1385 0 0", "1 0 0", effort=7.36, velocity=2.268))
    # Gripper: palm housing behind the link origin, fingers in front of it; the palm ends
    # PALM_BOTTOM short of the grip site, as the simulated one does.
    palm_x = round(2 * fx - TIP_TO_SITE - PALM_BOTTOM - px, 6)
    out.append(_link("gripper_link", [
        (_box((2 * px, 2 * py, 2 * pz), f"{palm_x} 0 0"), GREY),
        (_cyl(0.04, 0.03, f"{palm_x - px - 0.015} 0 0", ry), DARK)], mass=PALM_MASS))
    out.append(_joint("gripper_axis", "fixed", "wrist_roll_link", "gripper_link",
                      "0.16645 0 0"))
    for side, sign in (("r", 1), ("l", -1)):
        out.append(_link(f"{side}_gripper_finger_link", [
            (_box((2 * fx, 2 * fy, 2 * fz), f"{fx} 0 0"), DARK)], mass=FINGER_MASS,
            inertia=1e-5))
        out.append(_joint(f"{side}_gripper_finger_joint", "prismatic", "gripper_link",
                          f"{side}_gripper_finger_link", f"0 {sign * FINGER_Y0} 0",
                          f"0 {sign} 0", 0.0, FINGER_TRAVEL, 60.0, 0.05))
    out.append('  <link name="grip"><inertial><mass value="0.001"/><inertia ixx="1e-7" '
               'iyy="1e-7" izz="1e-7" ixy="0" ixz="0" iyz="0"/></inertial></link>\n')
    out.append(_joint("grip_site", "fixed", "gripper_link", "grip",
                      f"{round(2 * fx - TIP_TO_SITE, 6)} 0 0"))
    out.append("</robot>\n")
    return "".join(out)


def gripper_urdf() -> str:
    """The simulated gripper; its base frame is the grip site, pointing down."""
    fx, fy, fz = FINGER_HALF
    px, py, pz = PALM_HALF
    finger_cz = round(fx - TIP_TO_SITE, 6)  # finger centre above the grip site
    palm_cz = round(PALM_BOTTOM + px, 6)   # palm centre above the grip site
    speck = ('<visual><origin xyz="0 0 0.05"/><geometry><sphere radius="0.0001"/>'
             '</geometry></visual>')
    out = ['<?xml version="1.0"?>\n<robot name="fetch_gripper">\n']
    # Base inertial frame at the link origin, so the base pose PyBullet reports is the
    # grip site itself.
    out.append(f'  <link name="gripper_link">{_inertial(PALM_MASS, i=2e-3)}{speck}'
               f'<collision>{_box((2 * pz, 2 * py, 2 * px), f"{PALM_X} 0 {palm_cz}")}</collision>'
               f'</link>\n')
    for side, sign in (("r", 1), ("l", -1)):
        out.append(f'  <link name="{side}_gripper_finger_link">'
                   f'{_inertial(FINGER_MASS, i=5e-4)}{speck}'
                   f'<collision>{_box((2 * fz, 2 * fy, 2 * fx), f"0 0 {finger_cz}")}'
                   f'</collision></link>\n')
        out.append(f'  <joint name="{side}_gripper_finger_joint" type="prismatic">'
                   f'<parent link="gripper_link"/><child link="{side}_gripper_finger_link"/>'
                   f'<origin xyz="0 {sign * FINGER_Y0} 0" rpy="0 0 0"/>'
                   f'<axis xyz="0 {sign} 0"/>'
                   f'<limit lower="0" upper="{FINGER_TRAVEL}" effort="60" velocity="1.0"/>'
                   f'<dynamics damping="0.0"/></joint>\n')
    out.append("</robot>\n")
    return "".join(out)


def main() -> None:
    for name, text in (("fetch.urdf", fetch_urdf()), ("fetch_gripper.urdf", gripper_urdf())):
        with open(os.path.join(HERE, name), "w") as fh:
            fh.write(text)
        print("wrote", os.path.join(HERE, name))


if __name__ == "__main__":
    main()

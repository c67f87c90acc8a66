"""The four Fetch tasks as tables of constants (numbers from Gymnasium-Robotics Fetch-v4;
see shared/spec/fetch.md). Each env class only passes its table to the shared
:class:`bullet_envs.fetch.base.FetchEnv`."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

Vec3 = Tuple[float, float, float]

ROBOT_BASE = (0.6919, 0.7441, 0.0)
SLIDE_ROBOT_BASE = (0.3369, 0.7441, 0.0)
TABLE_CENTER = (1.3, 0.75, 0.2)
TABLE_HALF = (0.25, 0.35, 0.2)
SLIDE_TABLE_CENTER = (1.32442, 0.75018, 0.2)
SLIDE_TABLE_HALF = (0.625, 0.45, 0.2)


@dataclass(frozen=True)
class FetchTask:
    """Constants of one Fetch task.

    Distances in metres. ``object_shape`` is ``None`` (Reach), ``"box"`` (5 cm cube) or
    ``"cylinder"`` (puck, radius 0.025, height 0.04). Frictions are PyBullet per-body
    coefficients; PyBullet multiplies the two bodies' values, so ``table_friction *
    object_friction`` is the object-table friction (1.0; 0.1 on the Slide table) and
    ``object_friction`` (times the fingers' 1.0) the finger-object friction.
    ``table_friction_law``, when given, replaces ``table_friction`` by a function of the
    object's horizontal speed: ``(speed m/s, friction)`` points, interpolated linearly and
    applied before every step.
    ``table_friction_pyramid``, when given (a speed ``u0`` in m/s), makes the object-table
    friction that of MuJoCo's pyramidal friction cone (see ``SLIDE_PYRAMID_U0``), with
    ``table_friction`` its coefficient; ``table_friction_law`` then sets the friction's
    magnitude below ``PYRAMID_CREEP_SPEED`` only, and ``table_friction_gain``, when given
    (``(speed m/s, factor)`` points, interpolated linearly), scales the cone's magnitude
    above it.
    ``finger_contact``, when given (stiffness N/m, damping N s/m), makes every contact of
    the palm and fingers a spring-damper (PyBullet's ``contactStiffness`` /
    ``contactDamping``) and the object's restitution 0, like MuJoCo's soft contacts (see
    ``SLIDE_FINGER_CONTACT``).
    """

    name: str
    has_object: bool
    block_gripper: bool
    gripper_extra_height: float
    target_in_the_air: bool
    target_offset: Vec3
    obj_range: float
    target_range: float
    distance_threshold: float
    initial_gripper_xpos: Vec3
    height_offset: Optional[float]
    robot_base: Vec3 = ROBOT_BASE
    table_center: Vec3 = TABLE_CENTER
    table_half: Vec3 = TABLE_HALF
    table_friction: float = 1.0
    object_shape: Optional[str] = None
    object_friction: float = 1.0
    object_mass: float = 2.0
    table_friction_law: Optional[Tuple[Tuple[float, float], ...]] = None
    table_friction_pyramid: Optional[float] = None
    table_friction_gain: Optional[Tuple[Tuple[float, float], ...]] = None
    finger_contact: Optional[Tuple[float, float]] = None


REACH = FetchTask(
    name="Reach", has_object=False, block_gripper=True, gripper_extra_height=0.2,
    target_in_the_air=True, target_offset=(0.0, 0.0, 0.0), obj_range=0.15,
    target_range=0.15, distance_threshold=0.05,
    initial_gripper_xpos=(1.34184, 0.74910, 0.53472), height_offset=None)

# Fetch-v4's puck-table friction is MuJoCo's default pyramidal cone (condim 3): the
# friction force lies in a diamond |f_x| + |f_y| <= mu N whose corners point along the
# world x and y axes (the contact frame's tangents for a vertical normal). A puck sliding
# faster than about 0.2 m/s is braked towards the nearest corner, mu g = 0.98 m/s^2 along
# -x (or -y) whatever its heading: at an angle theta to the x axis it is slowed by
# 0.98 cos(theta) and pulled sideways, towards the nearest diagonal, by 0.98 sin(theta);
# near a diagonal it slides along it at 0.98 / sqrt(2) = 0.69 m/s^2. (With MuJoCo's
# elliptic cone instead, freely launched pucks go straight and travel equally far in
# every direction.) Model: in the diagonal frame p = (v_x + v_y) / sqrt(2),
# q = (v_x - v_y) / sqrt(2), each friction component is -(mu g / sqrt(2)) clip(p / u0,
# -1, 1) (the same for q), u0 = 0.18 m/s, fit to the per-step accelerations of 80 struck
# pucks (benchmarks/fidelity.py's strike set) binned by speed (0.2-1.0 m/s) and direction
# (5 degrees): rms error 0.06 m/s^2 over 40 bins, where an isotropic friction by speed
# (this table's old law) is off by 0.21. The puck then curves away from the x axis as
# Fetch-v4's does, instead of going where it was struck.
SLIDE_PYRAMID_U0 = 0.18
# Fetch-v4's cube sits on the same kind of contact (push.xml / pick_and_place.xml: the
# default pyramidal cone, condim 3, friction 1): launched freely at 1 m/s it travels
# 4.46 cm along x and 7.17 cm along a diagonal, and a cube pushed at 7.5-30 degrees to
# the x axis ends 0.13-0.18 rad further towards the diagonal. The puck's u0 gives 4.89 /
# 6.97 cm and 0.20-0.26 rad on ours (an isotropic friction: 4.85 cm in every direction,
# straight on), so the cube uses it too.
CUBE_PYRAMID_U0 = SLIDE_PYRAMID_U0
# Below ``PYRAMID_CREEP_SPEED`` the friction's magnitude follows the puck's measured
# deceleration by speed instead (its direction still as above): MuJoCo's soft,
# single-point cylinder contact brakes a slow puck less than Coulomb friction would,
# steeply less below 0.1 m/s and hardly at all below 0.05 (the puck creeps on for
# seconds). Points: (speed m/s, deceleration m/s^2). Above the creep speed the cone's
# magnitude is scaled by ``SLIDE_FRICTION_GAIN``. Both are fit on Fetch-v4's struck pucks
# (benchmarks/slide_strikes.py --fit-glide: two launch sets of 200 strikes, 45 steps
# each): the shape to Fetch-v4's mean deceleration by speed, then one factor on all of it
# so that the travel per strike matches (geometric mean 1.000 over the 400). Matching the
# deceleration by speed alone leaves the travel 4% short; the law fit before (80 struck
# pucks with the old fingers) left it 4% long once the launch was right.
PYRAMID_CREEP_SPEED = 0.2
SLIDE_DECELERATION = ((0.0, 0.0), (0.01, 0.005), (0.03, 0.051), (0.05, 0.065), (0.07, 0.124),
                      (0.09, 0.356), (0.115, 0.455), (0.145, 0.712), (0.18, 0.776), (0.2, 0.776))
SLIDE_FRICTION_GAIN = 1.033

PUSH = FetchTask(
    name="Push", has_object=True, block_gripper=True, gripper_extra_height=0.0,
    target_in_the_air=False, target_offset=(0.0, 0.0, 0.0), obj_range=0.15,
    target_range=0.15, distance_threshold=0.05,
    initial_gripper_xpos=(1.34554, 0.74902, 0.41362), height_offset=0.42470,
    object_shape="box", table_friction_pyramid=CUBE_PYRAMID_U0)

PICK_AND_PLACE = FetchTask(
    name="PickAndPlace", has_object=True, block_gripper=False, gripper_extra_height=0.2,
    target_in_the_air=True, target_offset=(0.0, 0.0, 0.0), obj_range=0.15,
    target_range=0.15, distance_threshold=0.05,
    initial_gripper_xpos=(1.34194, 0.74910, 0.53472), height_offset=0.42470,
    object_shape="box", table_friction_pyramid=CUBE_PYRAMID_U0)

# How a strike launches Fetch-v4's puck. MuJoCo's contacts are soft (default solref
# 0.02 s, damping ratio 1): against the 2 kg puck a finger acts as a spring of about
# 2 kg / (0.95 * 0.02 s)^2 = 5,500 N/m. Rigid fingers with restitution cannot follow it
# (soft strikes leave too fast, hard ones too slow, however the restitution is set);
# spring-damper fingers can. The stiffness and damping are fit on Fetch-v4's launch set
# (benchmarks/slide_strikes.py --fit-fingers: 200 strikes of a puck at rest, action
# 0.3-1.0, direction -0.6..0.6 rad, gap 12-28 mm, grip 6-12 mm above the puck's centre):
# the launch speed per strike over Fetch-v4's has a geometric mean of 1.001 and an rms
# log of 0.061 at 8,000 / 65 (0.996 and 0.062 on a second draw of 200). The contacts
# along 6,000 / 55 - 9,000 / 70 do as well; 6,000 / 80, used before, launched 4.6% slow
# (0.954, rms 0.078). On the fingers, not the puck: a soft puck is soft against the
# table too and hops and slides too far.
SLIDE_FINGER_CONTACT = (8000.0, 65.0)

SLIDE = FetchTask(
    name="Slide", has_object=True, block_gripper=True, gripper_extra_height=-0.02,
    target_in_the_air=False, target_offset=(0.4, 0.0, 0.0), obj_range=0.1,
    target_range=0.3, distance_threshold=0.05,
    initial_gripper_xpos=(0.99273, 0.74904, 0.41266), height_offset=0.41354,
    robot_base=SLIDE_ROBOT_BASE, table_center=SLIDE_TABLE_CENTER, table_half=SLIDE_TABLE_HALF,
    table_friction=0.1, object_shape="cylinder", object_friction=1.0,
    table_friction_law=tuple((v, a / 9.81) for v, a in SLIDE_DECELERATION),
    table_friction_pyramid=SLIDE_PYRAMID_U0, table_friction_gain=((0.0, SLIDE_FRICTION_GAIN),),
    finger_contact=SLIDE_FINGER_CONTACT)

TASKS = {t.name: t for t in (REACH, PUSH, PICK_AND_PLACE, SLIDE)}

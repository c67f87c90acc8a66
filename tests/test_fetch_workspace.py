"""The pure functions of benchmarks/fetch_workspace.py and benchmarks/slide_lateral.py
(issue 23). No mujoco needed; the reach-model check builds our FetchReach env (pybullet)."""
import importlib.util
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    path = ROOT / "benchmarks" / f"{name}.py"
    if not path.exists():
        pytest.skip(f"benchmarks/{name}.py is not in this checkout")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def ws():
    return _load("fetch_workspace")


def test_settle_step(ws):
    traj = [[0, 0, 0], [0.01, 0, 0], [0.0195, 0, 0], [0.02, 0, 0], [0.02, 0, 0]]
    assert ws.settle_step(traj, tol=0.002) == 2
    assert ws.settle_step([[1, 1, 1]] * 3) == 0


def test_envelope(ws):
    t = [(1.0, 0.5, 0.4), (1.5, 0.5, 0.4), (1.0, 0.9, 0.5)]
    s = [(1.1, 0.5, 0.42), (1.5, 0.6, 0.42), (1.2, 0.8, 0.5)]
    e = ws.envelope(t, s)
    assert e["x_by_z"][0.4] == (1.1, 1.5)
    assert e["y_by_x"][1.0] == (0.5, 0.8)
    assert e["z_by_xy"][(1.0, 0.9)] == (0.5, 0.5)


def test_grid_covers_the_tasks(ws):
    g = ws.grid()
    assert g[:, 0].min() <= 1.0 and g[:, 0].max() >= 1.6   # table x 1.05..1.55
    assert g[:, 1].min() <= 0.3 and g[:, 1].max() >= 1.2   # table y 0.40..1.10
    assert len(g) == len(ws.XS) * len(ws.YS) * len(ws.ZS)


def test_kinematic_settle_stops_at_min_forward(ws):
    p = ws.current_params()
    start = (1.3418, 0.7491, 0.5347)
    g = ws.kinematic_settle(start, (1.0, 0.75, 0.5), p)
    assert g[0] == pytest.approx(ws.BASE[0] + p["min_forward"], abs=1e-6)
    q = dict(p, **ws.PROPOSED_CHANGES)
    g2 = ws.kinematic_settle(start, (1.0, 0.75, 0.5), q)
    assert g2[0] < g[0]
    # over the table the pivot stays at the fingertips-on-the-table height
    g3 = ws.kinematic_settle(start, (1.3, 0.75, 0.2), p)
    assert g3[2] == pytest.approx(ws.TABLE[4])


def test_clip_matches_the_robot(ws):
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("pybullet")
    import bullet_envs  # noqa: F401

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("bullet_envs/FetchReach-v1")
    try:
        robot = env.unwrapped.robot
        assert tuple(robot.base_pos) == pytest.approx(ws.BASE)
        assert tuple(robot.table) == pytest.approx(ws.TABLE)
        p = ws.current_params()
        rng = np.random.default_rng(0)
        for x, y, z in rng.uniform((0.7, 0.0, 0.0), (2.2, 1.5, 1.2), size=(300, 3)):
            assert ws.clip_to_reach(x, y, z, p) == pytest.approx(
                robot.clip_to_reach(x, y, z), abs=1e-12)
    finally:
        env.close()


def test_slide_lateral_geometry():
    pytest.importorskip("gymnasium")
    pytest.importorskip("pybullet")
    sl = _load("slide_lateral")
    u = np.array([1.0, 0.0])
    assert sl.signed_offset([[1.0, 0.02], [2.0, -0.01]], [0, 0], u) == pytest.approx([0.02, -0.01])
    assert sl.angle_to([1.0, 0.1], u) == pytest.approx(math.atan(0.1))
    assert sl.tilt((0.0, 0.0, 0.0, 1.0)) == 0.0
    a = 0.1
    assert sl.tilt((math.sin(a / 2), 0.0, 0.0, math.cos(a / 2))) == pytest.approx(a)
    strikes = sl.strike_list(type("C", (), {"S": (0.2, 1.0)}), 50)
    s, phi = np.array(strikes).T
    assert s.min() >= 0.2 and s.max() <= 1.0 and abs(phi).max() <= sl.PHI


def test_vectorised_model_matches(ws):
    p = ws.current_params()
    rng = np.random.default_rng(1)
    pts = rng.uniform((0.3, -0.3, -0.1), (2.3, 1.8, 1.5), size=(200, 3))
    vec = ws.clip_to_reach_np(pts, p)
    for row, v in zip(pts, vec):
        assert tuple(v) == pytest.approx(ws.clip_to_reach(*row, p), abs=1e-12)
    start = (1.3418, 0.7491, 0.5347)
    got = ws.kinematic_settle_np(start, pts[:20], p)
    for row, v in zip(pts[:20], got):
        assert v == pytest.approx(ws.kinematic_settle(start, row, p), abs=1e-9)


def test_rounded_finger_outline():
    """The diagnostic rounded fingers of slide_lateral.py keep the finger's outline."""
    pytest.importorskip("gymnasium")
    pytest.importorskip("pybullet")
    import re
    sl = _load("slide_lateral")
    xml = sl.rounded_finger_collisions(0.0025, 1)
    boxes = [(float(x), float(y), float(sx), float(sy)) for x, y, sx, sy in re.findall(
        r'origin xyz="(\S+) (\S+) 0.02".*?box size="(\S+) (\S+) 0.077"', xml)]
    cyl = [(float(x), float(y)) for x, y in re.findall(
        r'origin xyz="(\S+) (\S+) 0.02" rpy="0 0 0"/><geometry><cylinder', xml)]
    xs = [b[0] + s * b[2] / 2 for b in boxes for s in (1, -1)] + [c[0] + s * 0.0025
                                                                  for c in cyl for s in (1, -1)]
    ys = [b[1] + s * b[3] / 2 for b in boxes for s in (1, -1)] + [c[1] + s * 0.0025
                                                                  for c in cyl for s in (1, -1)]
    assert max(xs) == pytest.approx(0.0135) and min(xs) == pytest.approx(-0.0135)
    assert max(ys) == pytest.approx(0.007) and min(ys) == pytest.approx(-0.007)
    assert len(cyl) == 2 and all(c[1] > 0 for c in cyl)


def _boxes(xml):
    import re
    return [tuple(float(v) for v in m) for m in re.findall(
        r'origin xyz="(\S+) (\S+) 0.02" rpy="0 0 0"/><geometry><box size="(\S+) (\S+) 0.077"',
        xml)]


def test_grown_and_split_finger_outlines():
    pytest.importorskip("gymnasium")
    pytest.importorskip("pybullet")
    sl = _load("slide_lateral")
    (x, y, sx, sy), = _boxes(sl.grown_finger_collisions(0.001, 1))
    assert (x + sx / 2, y + sy / 2, y - sy / 2) == pytest.approx((0.0145, 0.008, -0.007))
    (x, y, sx, sy), = _boxes(sl.grown_finger_collisions(0.001, -1))
    assert (y + sy / 2, y - sy / 2) == pytest.approx((0.007, -0.008))
    pd = _load("push_drift")
    halves = _boxes(pd.split_finger_collisions(1))
    assert len(halves) == 2
    xs = [b[0] + s * b[2] / 2 for b in halves for s in (1, -1)]
    assert (min(xs), max(xs)) == pytest.approx((-0.0135, 0.0135))
    assert all(b[3] == pytest.approx(0.014) for b in halves)

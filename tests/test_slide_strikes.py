"""benchmarks/slide_strikes.py runs on small data on ours alone (no bench extra needed),
and its --finger-contact override reaches the env and is undone afterwards."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from bullet_envs.fetch import tasks

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def slide_strikes():
    spec = importlib.util.spec_from_file_location(
        "slide_strikes", ROOT / "benchmarks" / "slide_strikes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_runs_on_ours_alone(slide_strikes, capsys):
    before = tasks.SLIDE
    args = ["--episodes", "2", "--strikes", "1", "--ours-only", "--finger-contact", "3000", "40"]
    assert slide_strikes.main(args) == 0
    out = capsys.readouterr().out
    assert "python benchmarks/slide_strikes.py --episodes 2" in out
    assert "finger contact on ours: (3000.0, 40.0)" in out
    for row in ("| SlideV4, as it strikes | ours |", "| SlideV4, held 3 steps first | ours |",
                "| strike set (puck put at rest) | ours |", "points:"):
        assert row in out
    assert tasks.SLIDE is before and tasks.TASKS["Slide"] is before


def test_overridden_contact_is_what_the_env_uses(slide_strikes):
    import dataclasses

    import gymnasium as gym
    import pybullet
    old = slide_strikes.set_slide_task(dataclasses.replace(tasks.SLIDE, finger_contact=(1234.0, 5.0)))
    try:
        env = gym.make("bullet_envs/FetchSlide-v1")
        u = env.unwrapped
        info = pybullet.getDynamicsInfo(u.robot.body, 0, physicsClientId=u._cid)
        env.close()
    finally:
        slide_strikes.set_slide_task(old)
    assert info[9] == pytest.approx(1234.0) and info[8] == pytest.approx(5.0)


@pytest.mark.parametrize("args", [["--episodes", "0"], ["--finger-contact", "0", "10"],
                                  ["--hold", "0"]])
def test_bad_input_is_refused(slide_strikes, args):
    with pytest.raises(SystemExit):
        slide_strikes.main(args)


def test_gap_scan_on_ours(slide_strikes, capsys):
    assert slide_strikes.main(["--gap-scan", "0.6", "--ours-only"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and " mm |" in line]
    assert len(rows) == 23 and rows[0].startswith("| 8 mm |") and rows[-1].startswith("| 30 mm |")
    assert "ours: change from one mm to the next" in out
    with pytest.raises(SystemExit):
        slide_strikes.main(["--gap-scan", "1.5", "--ours-only"])


def test_reset_state_on_ours(slide_strikes, capsys):
    assert slide_strikes.main(["--reset-state", "--episodes", "2", "--ours-only"]) == 0
    out = capsys.readouterr().out
    assert "| ours | as reset leaves it |" in out and "| ours | nudged +1e-12 m |" in out
    assert "| ours | as reset leaves it | " in out and " | 0 | 0.00 cm |" in out


def test_launch_set_is_fixed_and_spread(slide_strikes):
    a, b = slide_strikes.launch_set(50), slide_strikes.launch_set(50)
    assert a == b and slide_strikes.launch_set(50, seed=8) != a
    s, phi, gap, dz = np.array(a).T
    assert 0.3 <= s.min() and s.max() <= 1.0 and np.ptp(s) > 0.5
    assert -0.6 <= phi.min() and phi.max() <= 0.6 and np.ptp(phi) > 0.9
    assert 0.012 <= gap.min() and gap.max() <= 0.028
    assert 0.006 <= dz.min() and dz.max() <= 0.012


def test_fit_fingers_on_ours(slide_strikes, capsys):
    before = tasks.SLIDE
    args = ["--fit-fingers", "3000/40", "12000/100", "--launch-strikes", "3", "--ours-only"]
    assert slide_strikes.main(args) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| 3,000 / 40 |")
            or line.startswith("| 12,000 / 100 |")]
    assert len(rows) == 2 and "launch set: 3 strikes (seed 7)" in out
    # A launch-set strike does launch the puck (m/s, cm as printed).
    for row in rows:
        launch = float(row.split("|")[2].split()[0])
        assert 0.2 < launch < 2.0
    assert tasks.SLIDE is before
    with pytest.raises(SystemExit):
        slide_strikes.main(["--fit-fingers", "8000", "--ours-only"])
    with pytest.raises(SystemExit):
        slide_strikes.main(["--fit-fingers", "8000/-1", "--ours-only"])


def test_glide_samples_skip_the_strike(slide_strikes):
    # One puck along x: per-step speeds 0.2, 1.0 (the strike's fastest), 0.9, 0.8, 0.7, 0.6.
    dt = 0.04
    speeds = np.array([0.2, 1.0, 0.9, 0.8, 0.7, 0.6])
    x = np.concatenate([[0.0], np.cumsum(speeds * dt)])
    paths = np.stack([x, np.zeros_like(x)], axis=1)[None]
    v, a = slide_strikes.glide_samples(paths, dt)
    # From two steps after the fastest on: the pairs (0.8, 0.7) and (0.7, 0.6).
    np.testing.assert_allclose(v, [0.75, 0.65])
    np.testing.assert_allclose(a, [2.5, 2.5])
    with pytest.raises(SystemExit):
        slide_strikes.main(["--fit-glide", "--ours-only"])


def test_glide_task_sets_the_law_and_gain(slide_strikes):
    law = [0.01 * (k + 1) for k in range(len(slide_strikes.LAW_KNOTS))]
    t = slide_strikes.glide_task(tasks.SLIDE, law, 1.2)
    assert t.table_friction_gain == ((0.0, 1.2),)
    speeds, mus = zip(*t.table_friction_law)
    assert speeds[0] == 0.0 and speeds[-1] == 0.2 and speeds[1:-1] == slide_strikes.LAW_KNOTS
    assert mus[-1] == pytest.approx(law[-1] / 9.81) and t.finger_contact == tasks.SLIDE.finger_contact

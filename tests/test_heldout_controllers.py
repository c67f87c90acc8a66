"""The held-out controllers of benchmarks/heldout_controllers.py (issue 23) run on our Fetch
envs: valid actions from every one of them, and one easy seeded episode done. Needs neither
mujoco nor gymnasium-robotics (the controllers read only the observation dict)."""
import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("pybullet")

ROOT = Path(__file__).resolve().parents[1]
PATH = ROOT / "benchmarks" / "heldout_controllers.py"


@pytest.fixture(scope="module")
def hc():
    if not PATH.exists():
        pytest.skip("benchmarks/heldout_controllers.py is not in this checkout")
    spec = importlib.util.spec_from_file_location("heldout_controllers", PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _make(task):
    import bullet_envs  # noqa: F401  (registers the ids)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(f"bullet_envs/Fetch{task}-v1")


def test_three_or_more_per_task(hc):
    assert set(hc.HELDOUT) == {"Push", "PickAndPlace", "Slide"}
    for task, ctrls in hc.HELDOUT.items():
        assert len(ctrls) >= 3, task
        assert all(c.style for c in ctrls.values())
    assert min(hc.TUNING_SEEDS) >= 100_000   # disjoint from the measured seeds


@pytest.mark.parametrize("task", ["Push", "PickAndPlace", "Slide"])
def test_valid_actions_on_ours(hc, task):
    env = _make(task)
    try:
        for name, cls in hc.HELDOUT[task].items():
            policy = cls()
            obs, _ = env.reset(seed=3)
            policy.reset()
            for _ in range(12):
                a = policy(obs)
                assert a.shape == (4,) and a.dtype == np.float32, name
                assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0), name
                assert env.action_space.contains(a), name
                obs = env.step(a)[0]
    finally:
        env.close()


def test_pick_high_fast_places_the_cube_on_ours(hc):
    """PickHighFast on PickAndPlace seed 0: our env is deterministic, and this controller
    won every one of the 200 measured seeds on both sims."""
    env = _make("PickAndPlace")
    try:
        policy = hc.HELDOUT["PickAndPlace"]["PickHighFast"]()
        obs, _ = env.reset(seed=0)
        policy.reset()
        info = {}
        for _ in range(50):
            obs, _, _, _, info = env.step(policy(obs))
        assert info["is_success"] == 1.0
    finally:
        env.close()

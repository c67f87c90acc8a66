import subprocess
import sys

import gymnasium as gym

import bullet_envs


def test_all_ids_registered_on_import():
    for env_id in bullet_envs.ALL_IDS:
        assert env_id in gym.registry, env_id
    assert len(bullet_envs.FETCH_IDS) == 8
    assert gym.spec("bullet_envs/FetchPush-v1").max_episode_steps == 50
    assert gym.spec("bullet_envs/PlayGround-v1").max_episode_steps == 200


def test_module_prefixed_id_imports_package():
    # A fresh interpreter that never imported bullet_envs: gym.make("bullet_envs:...")
    # must import the package and find the id.
    code = ("import gymnasium as gym; e = gym.make('bullet_envs:bullet_envs/FetchReach-v1'); "
            "print(e.observation_space['observation'].shape); e.close()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "(10,)" in out.stdout

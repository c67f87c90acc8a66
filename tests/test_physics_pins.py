"""Physics versions: every current id reproduces its pinned seeded rollout
(tests/data/physics_pins.json, bullet_envs.pins), the -v0 aliases warn and build the -v1
envs, and bullet_envs.physics_version / env.unwrapped.physics_version name the versions.

A failing pin means that the physics of an id changed: bump the id's version
(bullet_envs/versions.py) and re-pin with ``python -m bullet_envs.pins --write``."""
import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import bullet_envs
from bullet_envs import pins
from bullet_envs.versions import EnvIdDeprecationWarning

PINS = pins.load_pins()
OBJECT_IDS = [i for i in bullet_envs.FETCH_IDS if "Reach" not in i]


def _rollout(env_id):
    return pins.rollout(env_id, steps=PINS["steps"], pin_at=PINS["pin_at"],
                        reset_seed=PINS["reset_seed"], action_seed=PINS["action_seed"])


# ------------------------------------------------------------------ the pins
def test_every_current_id_is_pinned_under_its_version():
    assert list(PINS["envs"]) == list(bullet_envs.ALL_IDS)
    for env_id, pin in PINS["envs"].items():
        assert pin["physics_version"] == bullet_envs.physics_version(env_id)
        assert env_id.endswith(f"-v{pin['physics_version']}")
        assert len(pin["rewards"]) == PINS["steps"] and pin["ended_at"] is None


@pytest.mark.parametrize("env_id", bullet_envs.ALL_IDS)
def test_seeded_rollout_matches_its_pin(env_id):
    got = _rollout(env_id)
    diffs = pins.compare(env_id, got, PINS["envs"][env_id], atol=PINS["atol"])
    assert not diffs, pins.mismatch_message(env_id, diffs, PINS)
    assert got["physics_version"] == PINS["envs"][env_id]["physics_version"]


def test_pins_exercise_contacts_and_driving():
    """The seeds make Push, PickAndPlace and Slide move their object, so that a change of
    the contacts fails a pin (the history scan of bullet_envs/versions.py relies on it)."""
    last = str(PINS["steps"])
    for env_id in OBJECT_IDS:
        obs = PINS["envs"][env_id]["obs"]
        moved = np.linalg.norm(np.subtract(obs[last]["achieved_goal"], obs["0"]["achieved_goal"]))
        assert moved > 0.05, (env_id, moved)
    for env_id in bullet_envs.PLAYGROUND_IDS[:2]:
        env = gym.make(env_id)
        robot_pos = env.unwrapped.obs_layout.slice("robot_pos")
        env.close()
        obs = PINS["envs"][env_id]["obs"]
        start = np.asarray(obs["0"]["observation"][robot_pos])
        end = np.asarray(obs[last]["observation"][robot_pos])
        assert np.linalg.norm(end - start) > 0.2, env_id
    image = PINS["envs"][bullet_envs.PLAYGROUND_IDS[2]]["obs"]
    assert image[last]["image_channel_mean"] != image["0"]["image_channel_mean"]


def test_a_changed_rollout_fails_with_the_bump_and_repin_message():
    doc = json.loads(json.dumps(PINS))
    env_id = bullet_envs.FETCH_IDS[0]
    doc["envs"][env_id]["obs"]["10"]["observation"][0] += 1e-3
    diffs = pins.compare(env_id, _rollout(env_id), doc["envs"][env_id])
    assert diffs and "grip_pos[0]" in diffs[0] and "step 10" in diffs[0]
    msg = pins.mismatch_message(env_id, diffs, doc)
    assert "physics" in msg and "bump" in msg and pins.REPIN_COMMAND in msg
    assert "bullet_envs/FetchReach-v<N+1>" in msg


def test_repin_command_refuses_a_changed_rollout_without_a_bump(tmp_path, capsys):
    path = tmp_path / "pins.json"
    doc = json.loads(json.dumps(PINS))
    env_id = bullet_envs.FETCH_IDS[0]
    doc["envs"][env_id]["rewards"][3] += 1.0
    path.write_text(json.dumps(doc))
    assert pins.main(["--file", str(path), "--ids", env_id]) == 1          # check mode
    assert "bump" in capsys.readouterr().err
    assert pins.main(["--write", "--file", str(path), "--ids", env_id]) == 1
    assert "refusing to re-pin" in capsys.readouterr().err
    assert pins.main(["--write", "--force", "--file", str(path), "--ids", env_id]) == 0
    assert json.loads(path.read_text())["envs"] == PINS["envs"]          # others kept
    assert pins.main(["--file", str(path), "--ids", env_id]) == 0


# ---------------------------------------------------------- deprecated -v0 ids
def test_deprecated_ids_are_the_v0_of_every_current_id():
    assert bullet_envs.DEPRECATED_IDS == tuple(i.replace("-v1", "-v0")
                                               for i in bullet_envs.ALL_IDS)
    assert not set(bullet_envs.DEPRECATED_IDS) & set(bullet_envs.ALL_IDS)
    ours = {i for i in gym.registry if i.startswith("bullet_envs/")}
    assert ours == set(bullet_envs.ALL_IDS) | set(bullet_envs.DEPRECATED_IDS)


@pytest.mark.parametrize("alias", bullet_envs.DEPRECATED_IDS)
def test_v0_warns_and_builds_the_v1_env(alias):
    target = alias.replace("-v0", "-v1")
    with pytest.warns(EnvIdDeprecationWarning) as caught:
        got = _rollout(alias)
    ours = [w for w in caught if w.category is EnvIdDeprecationWarning]
    assert len(ours) == 1                 # gymnasium adds its own "out of date" note
    text = str(ours[0].message)
    assert "several physics versions" in text and f"use {target}" in text
    assert f"builds the physics of {target}" in text
    assert got == _rollout(target)        # bit for bit

    spec, v1 = gym.spec(alias), gym.spec(target)
    # the same registration but the id: code that reads spec.entry_point sees the target
    assert (spec.entry_point, spec.kwargs, spec.max_episode_steps) == \
        (v1.entry_point, v1.kwargs, v1.max_episode_steps)
    with pytest.warns(FutureWarning):     # a FutureWarning: shown to command-line users
        env = gym.make(alias)
    v1_env = gym.make(target)
    assert env.spec.id == alias and env.unwrapped.physics_version == 1
    assert type(env.unwrapped) is type(v1_env.unwrapped)
    env.close()
    v1_env.close()


def test_v0_warning_is_shown_once_per_process_by_default():
    """No warning filters set (a command-line user): the alias warns once, however often
    it is made, and names -v1."""
    code = ("import gymnasium as gym, bullet_envs\n"
            "for _ in range(3): gym.make('bullet_envs/FetchReach-v0').close()\n"
            "gym.make('bullet_envs:bullet_envs/FetchReach-v0').close()\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stderr.count(": EnvIdDeprecationWarning: ") == 1, out.stderr
    assert "use bullet_envs/FetchReach-v1" in out.stderr


def test_current_ids_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for env_id in (bullet_envs.FETCH_IDS[0], bullet_envs.PLAYGROUND_IDS[0]):
            gym.make(env_id).close()


# ---------------------------------------------------------- version look-ups
def test_physics_version_of_every_id_form():
    for env_id in bullet_envs.ALL_IDS:
        alias = env_id.replace("-v1", "-v0")
        name = env_id.rsplit("-v", 1)[0]
        for form in (env_id, "bullet_envs:" + env_id, alias, "bullet_envs:" + alias, name,
                     gym.spec(env_id), gym.spec(alias)):
            assert bullet_envs.physics_version(form) == 1, form
            assert bullet_envs.canonical_id(form) == env_id, form
        info = bullet_envs.physics_info(alias)
        assert info is bullet_envs.PHYSICS_VERSIONS[env_id]
        assert (info.id, info.version, info.name) == (env_id, 1, name)
        assert len(info.since) == 7 and info.summary
        assert bullet_envs.DEPRECATED_ALIASES[alias].target == env_id
    for bad in ("bullet_envs/FetchPush-v7", "CartPole-v1", "bullet_envs/Nope"):
        with pytest.raises(ValueError, match="unknown bullet_envs env id"):
            bullet_envs.physics_version(bad)


def test_env_physics_version_attribute():
    from bullet_envs.fetch import FetchSlideEnv
    from bullet_envs.playground import PlayGroundEnv

    for env_id in (bullet_envs.FETCH_IDS[3], bullet_envs.PLAYGROUND_IDS[2]):
        env = gym.make(env_id)
        assert env.unwrapped.physics_version == bullet_envs.physics_version(env_id) == 1
        env.close()
    for env in (FetchSlideEnv(reward_type="dense"), PlayGroundEnv(blue_ball=True)):
        assert env.spec is None and env.physics_version == 1   # made directly
        env.close()


@pytest.mark.parametrize("env_id", bullet_envs.PLAYGROUND_IDS)
def test_playground_v1_ids_pass_the_env_checkers(env_id):
    """The checkers on PLAYGROUND_IDS as registered (tests/test_fetch_checks.py runs them
    on every FETCH_IDS id, tests/test_playground.py on its own set-ups of these ids)."""
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make(env_id)
    gym_check(env.unwrapped, skip_render_check=True)
    sb3_check(env.unwrapped, warn=True)
    env.close()

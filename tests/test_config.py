"""TrainConfig: defaults per variant, presets, YAML round trip, clear errors."""
import pytest

import tiny_goal_env  # noqa: F401
from misc.configuration.config import PRESETS, TrainConfig


def test_defaults_per_variant():
    cfg = TrainConfig().resolve()
    assert (cfg.env_id, cfg.algo, cfg.reward) == ("bullet_envs/FetchPush-v1", "ddpg", "misc")
    assert cfg.objective == "grip_pos:object_pos"
    assert cfg.w_task == 0.0 and cfg.w_intrinsic == 1.0 and cfg.zero_goals is True
    task = TrainConfig(reward="task").resolve()
    assert task.w_task == 1.0 and task.w_intrinsic == 0.0 and task.zero_goals is False
    r = TrainConfig(reward="misc-r", estimator_from="x").resolve()
    assert r.w_task == 1.0 and r.w_intrinsic == 1.0 and r.zero_goals is False
    slide = TrainConfig(env_id="bullet_envs/FetchSlide-v1", reward="misc-r", w_intrinsic=0.5,
                        estimator_from="x").resolve()
    assert slide.w_intrinsic == 0.5
    p = TrainConfig(reward="misc-p", estimator_from="x").resolve()
    assert p.w_task == 1.0 and p.w_intrinsic == 0.0
    nav = TrainConfig(env_id="bullet_envs/PlayGround-v1", algo="ppo").resolve()
    assert nav.objective == "robot_pos:ball_pos"
    two = TrainConfig(env_id="bullet_envs/PlayGroundTwoBalls-v1", algo="ppo").resolve()
    assert two.objective == "robot_pos:ball_pos+blue_ball_pos"
    assert TrainConfig(seed=3).resolve().run_dir.endswith("FetchPush-v1-ddpg-misc-s3")


def test_presets_fill_only_what_the_user_left_open():
    demo = TrainConfig(preset="demo").resolve()
    assert demo.total_steps == PRESETS["demo"]["fields"]["total_steps"]
    assert demo.algo_kwargs["buffer_size"] == 300_000  # the demo's override
    assert demo.algo_kwargs["action_l2"] == 1.0  # from the paper dict under the overrides
    mine = TrainConfig(preset="demo", total_steps=123, algo_kwargs={"batch_size": 7},
                       intrinsic={"alpha": 10.0}).resolve()
    assert mine.total_steps == 123 and mine.algo_kwargs["batch_size"] == 7
    assert mine.algo_kwargs["buffer_size"] == 300_000
    assert mine.intrinsic["alpha"] == 10.0  # the user's, the rest of the estimator's settings recorded
    from misc.core.presets import PAPER_MISC

    assert {k: v for k, v in mine.intrinsic.items() if k not in ("alpha", "seed")} == \
        {k: v for k, v in PAPER_MISC.items() if k != "alpha"}
    assert mine.n_envs == demo.n_envs


def test_paper_presets_match_the_spec():
    ddpg = TrainConfig(preset="paper").resolve().algo_kwargs
    assert ddpg["gamma"] == 0.98 and ddpg["batch_size"] == 256 and ddpg["tau"] == 0.05
    assert ddpg["net_arch"] == [256, 256, 256] and ddpg["gradient_steps"] == 40
    assert ddpg["random_eps"] == 0.3 and ddpg["action_l2"] == 1.0
    sac = TrainConfig(preset="paper", algo="sac").resolve().algo_kwargs
    assert "random_eps" not in sac and sac["gamma"] == 0.98
    ppo = TrainConfig(preset="paper", algo="ppo", env_id="bullet_envs/PlayGround-v1").resolve()
    kw = ppo.algo_kwargs
    assert ppo.n_envs == 3 and ppo.total_steps == 500 * 1024 * 3
    assert (kw["learning_rate"], kw["ent_coef"], kw["gamma"], kw["gae_lambda"]) == \
        (3e-4, 5e-3, 0.99, 0.95)
    assert kw["n_steps"] == 1024 and kw["n_epochs"] == 20 and kw["max_grad_norm"] == 0.5
    assert kw["policy_kwargs"]["net_arch"] == {"pi": [128, 64], "vf": [128, 64]}


def test_yaml_round_trip(tmp_path):
    cfg = TrainConfig(preset="demo", seed=2, intrinsic={"clip": (0, 1)}).resolve()
    path = cfg.to_yaml(tmp_path / "c.yaml")
    back = TrainConfig.from_yaml(path)
    assert back == TrainConfig.from_dict(cfg.to_dict())
    assert back.algo_kwargs["net_arch"] == [256, 256, 256]   # lists survive YAML
    sb3 = TrainConfig(preset="demo", engine="sb3").resolve()
    back = TrainConfig.from_yaml(sb3.to_yaml(tmp_path / "s.yaml"))
    assert back.algo_kwargs["train_freq"] == [2, "episode"] and back.resolve() == back
    assert back.resolve() == back  # a resolved config resolves to itself
    raw = TrainConfig(algo="sac", total_steps=10)
    assert TrainConfig.from_yaml(raw.to_yaml(tmp_path / "r.yaml")) == raw


@pytest.mark.parametrize("field, value, needle", [
    ("env_id", "bullet_envs/FetchPushh-v1", "bullet_envs/FetchPush-v1"),
    ("algo", "dqn", "ddpg, td3, sac, ppo"),
    ("reward", "curiosity", "misc-r"),
    ("preset", "fast", "paper, demo"),
    ("vec_env", "ray", "dummy, subproc"),
    ("n_envs", 0, "positive"),
])
def test_unknown_choices_list_the_valid_ones(field, value, needle):
    with pytest.raises(ValueError, match=needle):
        TrainConfig(**{field: value}).resolve()


def test_unknown_keys_and_bad_files(tmp_path):
    with pytest.raises(ValueError, match="unknown config key.*'lr'.*valid keys: env_id"):
        TrainConfig.from_dict({"lr": 1e-3})
    with pytest.raises(FileNotFoundError):
        TrainConfig.from_yaml(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("algo: [unclosed\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        TrainConfig.from_yaml(bad)
    bad.write_text("mi: 3\n")
    with pytest.raises(ValueError, match="mi"):
        TrainConfig.from_yaml(bad)


def test_inconsistent_variants_are_errors():
    with pytest.raises(ValueError, match="estimator_from"):
        TrainConfig(reward="misc-r").resolve()
    with pytest.raises(ValueError, match="policy_from"):
        TrainConfig(reward="misc-f").resolve()
    with pytest.raises(ValueError, match="her=True needs an off-policy"):
        TrainConfig(algo="ppo", her=True, env_id="TinyGoal-v0").resolve()
    with pytest.raises(ValueError, match="misc-p"):
        TrainConfig(algo="ppo", reward="misc-p", estimator_from="x").resolve()
    with pytest.raises(ValueError, match="no reward"):
        TrainConfig(reward="misc", w_intrinsic=0).resolve()


def test_validate_checks_objective_names_against_the_layout():
    ok = TrainConfig(env_id="TinyGoal-v0", objective="grip_pos:object_pos").validate()
    assert ok.objective == "grip_pos:object_pos"
    with pytest.raises(ValueError, match="ball_pos"):
        TrainConfig(env_id="TinyGoal-v0", objective="grip_pos:ball_pos").validate()
    with pytest.raises(ValueError, match="needs an objective"):
        TrainConfig(env_id="TinyGoal-v0").validate()
    # a custom intrinsic class needs no objective; task runs need none either
    TrainConfig(env_id="TinyGoal-v0", intrinsic={"cls": "constant"}).validate()
    TrainConfig(env_id="TinyGoal-v0", reward="task").validate()

"""``misc export`` (misc.run.export): for a tiny run of each engine and algorithm family
(lean DDPG and SB3 DDPG on FetchReach-v1 with MISC, SB3 PPO and lean PPO on PlayGround-v1
with MISC), the export evaluates exactly as the run (the ``misc eval`` lines, and the
actions on the same observations), holds no replay buffer or optimiser state and is small
(a 3x256 actor under 1 MB), records where it came from, the code and the physics version,
and is refused for training; and the command's refusals."""
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from misc.commands.cli import main
from misc.configuration.config import TrainConfig
from misc.run import checkpoint as ck
from misc.run.export import export_run
from misc.run.runs import load_run
from misc.run.train import train

FETCH = "bullet_envs/FetchReach-v1"
PLAYGROUND = "bullet_envs/PlayGround-v1"
PAPER_NET = [256, 256, 256]
#: the tiny settings of tests/tiny_goal_env.py, on the real envs
LEAN = {"net_arch": PAPER_NET, "batch_size": 32, "gradient_steps": 4, "mi_batch_episodes": 8,
        "buffer_size": 2000}
SB3_DDPG = {"net_arch": PAPER_NET, "learning_starts": 100, "batch_size": 32,
            "gradient_steps": 2, "train_freq": [1, "episode"], "mi_batch_episodes": 8,
            "buffer_size": 2000}
PPO = {"n_steps": 200, "batch_size": 100, "n_epochs": 1, "net_arch": [32, 32]}

RUNS = {
    "lean-ddpg": dict(env_id=FETCH, algo="ddpg", engine="lean", total_steps=200,
                      objective="gripper_state:grip_pos", algo_kwargs=LEAN),
    "sb3-ddpg": dict(env_id=FETCH, algo="ddpg", engine="sb3", total_steps=200,
                     objective="gripper_state:grip_pos", algo_kwargs=SB3_DDPG),
    "sb3-ppo": dict(env_id=PLAYGROUND, algo="ppo", engine="sb3", total_steps=400,
                    algo_kwargs=PPO),
    "lean-ppo": dict(env_id=PLAYGROUND, algo="ppo", engine="lean-ppo", total_steps=400,
                     algo_kwargs=PPO),
}
POLICY_FILE = {"lean-ddpg": "agent.pt", "sb3-ddpg": "model.zip", "sb3-ppo": "model.zip",
               "lean-ppo": "agent.pt"}


def config(name, run_dir, **over):
    kw = dict(RUNS[name], reward="misc", n_envs=2, eval_every=0, eval_episodes=1,
              checkpoint_every=0, run_dir=str(run_dir), device="cpu",
              intrinsic={"hidden": [16]})
    kw["algo_kwargs"] = dict(kw["algo_kwargs"])
    kw.update(over)
    return TrainConfig(**kw)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    out = {}
    for name in RUNS:
        src = Path(train(config(name, root / "runs" / name), progress=False))
        out[name] = (src, export_run(src, root / "kept" / name))
    return out


def eval_lines(capsys, run_dir, episodes):
    assert main(["eval", str(run_dir), "--episodes", str(episodes), "--seed", "7"]) == 0
    out = capsys.readouterr().out
    return [line.split(": ", 1)[1] if line.startswith(str(run_dir)) else line
            for line in out.splitlines()]


def observations(loaded, n=40):
    env = loaded.make_env()
    try:
        obs, _ = env.reset(seed=3)
        seen = []
        rng = np.random.default_rng(0)
        for _ in range(n):
            seen.append(obs)
            obs, _, term, trunc, _ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            if term or trunc:
                obs, _ = env.reset()
    finally:
        env.close()
    return seen


@pytest.mark.parametrize("name", list(RUNS))
def test_the_export_evaluates_as_the_run(runs, name, capsys):
    src, res = runs[name]
    episodes = 2 if name.endswith("ppo") else 3
    assert eval_lines(capsys, res.out_dir, episodes) == eval_lines(capsys, src, episodes)
    full, kept = load_run(src), load_run(res.out_dir)
    assert kept.step == full.step
    for obs in observations(full):
        assert np.array_equal(kept.predict(obs), full.predict(obs))
    if full.intrinsic is not None:  # the estimator: the same weights, its Adam state emptied
        a, b = full.intrinsic.state_dict(), kept.intrinsic.state_dict()
        for net_a, net_b in zip(a["nets"], b["nets"]):
            assert all(torch.equal(net_a[k], net_b[k]) for k in net_a)
        assert b["optimizer"]["state"] == {}


@pytest.mark.parametrize("name", list(RUNS))
def test_the_export_is_small_and_records_where_it_came_from(runs, name):
    src, res = runs[name]
    out = res.out_dir
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    ckpt = f"{ck.CKPT_DIR}/{ck.checkpoint_name(RUNS[name]['total_steps'])}"
    want = {"config.yaml", "eval.csv", f"{ckpt}/state.json", f"{ckpt}/estimator.pt",
            f"{ckpt}/{POLICY_FILE[name]}"}
    if name.startswith("sb3"):
        want.add(f"{ckpt}/normalizer.json")
    assert set(files) == want
    assert not (ck.latest_checkpoint(src) / "replay_buffer.npz").exists() \
        or name.endswith("ddpg")                       # (the off-policy runs saved one)
    policy = out / ckpt / POLICY_FILE[name]
    assert policy.stat().st_size < 2 ** 20             # a 3x256 actor: under 1 MB
    assert res.total_bytes < 2 ** 20 and res.total_bytes == sum(res.sizes.values())
    assert res.total_bytes < res.source_bytes / 2 or name.endswith("ppo")
    state = json.loads((out / ckpt / "state.json").read_text())
    rec = state["export"]
    assert state["step"] == rec["step"] == RUNS[name]["total_steps"]
    assert rec["exported_from"] and not os.path.isabs(rec["exported_from"])
    assert rec["final"] is True and rec["source_checkpoint"] == Path(ckpt).name
    recorded = ck.load_config(src).to_dict().get("physics_version")  # when runs record it
    assert rec["physics"] == {"env_id": RUNS[name]["env_id"],
                              "canonical_id": RUNS[name]["env_id"], "physics_version": 1,
                              "assumed": recorded is None, "source": rec["physics"]["source"]}
    # the run's checkpoints record the code that wrote them (None outside a git checkout)
    assert rec["trained_by"]["commit"] == state.get("code_commit")
    assert "code_commit" in state and "exported_by" in rec and set(state["files"]) >= {"model", "estimator"}
    assert any("optimiser" in x or "Adam" in x for x in rec["left_out"])
    cfg_text = (out / "config.yaml").read_text()
    assert str(src) not in cfg_text and "run_dir: " in cfg_text
    assert not os.path.isabs(ck.load_config(out).run_dir)
    if name.startswith("sb3"):  # no optimiser states, no pickled data in the zip
        import zipfile

        assert "data" not in zipfile.ZipFile(policy).namelist()
        assert not any(n.endswith("optimizer.pth") for n in zipfile.ZipFile(policy).namelist())
    if name.endswith("ddpg"):   # the actor only
        assert rec["policy"]["whole"] is False


@pytest.mark.parametrize("name", ["lean-ddpg", "sb3-ppo", "lean-ppo"])
def test_an_export_is_not_trained_on(runs, name, tmp_path, capsys):
    _, res = runs[name]
    before = sorted(p.name for p in res.out_dir.rglob("*"))
    with pytest.raises(ValueError, match="is an export .*no replay buffer and no optimiser"):
        train(config(name, res.out_dir), progress=False)
    with pytest.raises(ValueError, match="is an export"):
        train(config(name, res.out_dir), progress=False, restart=True)
    assert sorted(p.name for p in res.out_dir.rglob("*")) == before   # untouched, no .lock
    if name == "sb3-ppo":  # the same through the command line: one line, exit 2
        assert main(["train", "--config", str(res.out_dir / "config.yaml"),
                     "--no-progress"]) == 2
        assert "is an export" in capsys.readouterr().err


def test_policy_from_an_actor_only_export_is_refused(runs, tmp_path):
    _, res = runs["lean-ddpg"]
    cfg = config("lean-ddpg", tmp_path / "f", reward="misc-f", policy_from=str(res.out_dir),
                 total_steps=100)
    with pytest.raises(ValueError, match="keeps the actor only"):
        train(cfg, progress=False)


def test_the_command_and_its_refusals(runs, tmp_path, capsys):
    src, res = runs["sb3-ppo"]
    out = tmp_path / "kept"
    assert main(["export", str(src), str(out), "--checkpoint", "400",
                 "--trained-commit", "abc1234"]) == 0
    text = capsys.readouterr().out
    assert "model.zip" in text and "total" in text and "left out" in text
    kept_state = json.loads(next(out.rglob("state.json")).read_text())
    rec = kept_state["export"]
    # --trained-commit only fills in for a run that recorded no commit itself
    assert rec["trained_by"]["commit"] == (kept_state.get("code_commit") or "abc1234")

    def refused(*args, match):
        assert main(["export", *map(str, args)]) == 2
        err = capsys.readouterr().err
        assert match in err and "Traceback" not in err, err

    refused(src, out, match="exists and is not empty")
    refused(src, tmp_path / "b", "--checkpoint", "best", match="not a best one")
    refused(src, tmp_path / "b", "--checkpoint", "123", match="no checkpoint at step 123")
    refused(res.out_dir, tmp_path / "b", match="is an export already")
    refused(src, src / "kept", match="inside the run directory")
    refused(tmp_path / "missing", tmp_path / "b", match="run directory not found")
    empty = tmp_path / "empty-run"
    empty.mkdir()
    (empty / "config.yaml").write_text((src / "config.yaml").read_text())
    refused(empty, tmp_path / "b", match="has no checkpoint to export")
    refused(src, runs["lean-ppo"][0], "--force", match="holds a training run")
    assert not (tmp_path / "b").exists()
    # a run that recorded no physics version: the id's current one, marked assumed
    import shutil

    old = tmp_path / "old-run"
    shutil.copytree(src, old)
    text = (old / "config.yaml").read_text().splitlines(keepends=True)
    (old / "config.yaml").write_text("".join(t for t in text if not t.startswith("physics_version")))
    for st in old.rglob("state.json"):  # ... and no commit: --trained-commit fills it in
        d = json.loads(st.read_text())
        d.pop("code_commit", None)
        d.pop("code", None)
        st.write_text(json.dumps(d))
    physics = export_run(old, tmp_path / "old-kept").state["export"]["physics"]
    assert physics["physics_version"] == 1 and physics["assumed"] is True
    given = export_run(old, tmp_path / "old-given", trained_commit="abc1234").state["export"]
    assert given["trained_by"]["commit"] == "abc1234"
    # --force replaces an earlier export
    assert main(["export", str(src), str(out), "--force"]) == 0
    capsys.readouterr()
    forced = json.loads(next(out.rglob("state.json")).read_text())
    assert forced["export"]["trained_by"]["commit"] == forced.get("code_commit")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folders
    assert "physics_version" not in (tmp_path / "old-kept" / "config.yaml").read_text()


def test_video_of_an_export(runs, tmp_path):
    from misc.commands.video import video_from_run

    src, res = runs["lean-ddpg"]
    a = video_from_run(res.out_dir, out=tmp_path / "a.mp4", episodes=1, seed=0, width=64,
                       height=64)
    b = video_from_run(src, out=tmp_path / "b.mp4", episodes=1, seed=0, width=64, height=64)
    assert a.path.stat().st_size > 0 and a.successes == b.successes

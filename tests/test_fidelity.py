"""benchmarks/fidelity.py runs end to end on small data (2 episodes per task). Needs the
bench extra (gymnasium-robotics with mujoco 3.3); skipped without it, as in CI."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium_robotics")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fidelity():
    spec = importlib.util.spec_from_file_location("fidelity", ROOT / "benchmarks" / "fidelity.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.load_fetch_v4()
    return mod


def test_benchmark_runs_on_small_data(fidelity, tmp_path, capsys):
    out, js = tmp_path / "fidelity.md", tmp_path / "fidelity.json"
    args = ["--episodes", "2", "--slide-episodes", "3", "--replays", "2", "--strikes", "2",
            "--steps", "50",
            "--repeats", "1", "--out", str(out), "--json", str(js)]
    assert fidelity.main(args) == 0
    text = out.read_text()
    printed = capsys.readouterr().out
    assert text in printed                                  # printed as written
    assert "python benchmarks/fidelity.py --episodes 2" in text   # with its command
    for heading in ("## Controllers tuned on Fetch-v4", "## Open-loop replay",
                    "## Slide strikes", "## Env throughput", "Targets met:"):
        assert heading in text
    fig = json.loads(js.read_text())
    assert set(fig["success"]) == set(fidelity.TASKS)
    for task, s in fig["success"].items():
        assert 0.0 <= s["v4"] <= 1.0 and 0.0 <= s["ours"] <= 1.0
    assert fig["success"]["Reach"] == {"v4": 1.0, "ours": 1.0, "n": 2, "diff_se": 0.0}
    assert fig["success"]["Slide"]["n"] == 3
    assert "| Reach | 2 | 100.0% | 100.0% | +0.0 +- 0.0 | met |" in text
    for task in ("Push", "PickAndPlace", "Slide"):
        for sim in ("ours", "v4+noise"):
            d = fig["replay"][task][sim]
            assert d["obj_final"]["n"] == 2 and d["obj_final"]["median"] >= 0.0
    assert "obj_final" not in fig["replay"]["Reach"]["ours"]   # Reach has no object
    assert fig["strikes"]["n"] == 2 and fig["strikes"]["v4_median"] > 0.0
    assert 0.0 < fig["strikes"]["per_strike_geomean"] < 10.0
    assert "| travel per strike, ours / Fetch-v4 (geometric mean) |" in text
    assert all(o > 0 and v > 0 for o, v in fig["throughput"].values())

    # An earlier run's figures appear beside ours; notes below the marker are kept.
    again = tmp_path / "again.md"
    again.write_text("old figures\n\n" + fidelity.NOTES_MARKER + "\n\nWhat changed and why.\n")
    assert fidelity.main(["--tasks", "Push", "--episodes", "1", "--replays", "1",
                          "--strikes", "0", "--steps", "0", "--out", str(again),
                          "--before", str(js), "--before-label", "the first run"]) == 0
    text = again.read_text()
    assert '"before": the first run.' in text and "| Push | ours, before |" in text
    assert "old figures" not in text
    assert "seeds from" not in text
    assert text.endswith(fidelity.NOTES_MARKER + "\n\nWhat changed and why.\n")


def test_fetch_v4_replay_is_deterministic_and_noise_moves_it(fidelity):
    env = fidelity.make("PickAndPlace", "v4")
    acts, grip, obj, _ = fidelity.run_episode(env, "PickAndPlace", 3,
                                              fidelity.CONTROLLERS["PickAndPlace"]())
    _, grip2, obj2, _ = fidelity.run_episode(env, "PickAndPlace", 3, actions=acts)
    np.testing.assert_allclose(obj2, obj, atol=1e-9)
    np.testing.assert_allclose(grip2, grip, atol=1e-9)
    noisy = np.clip(acts + np.random.default_rng(0).normal(0, fidelity.NOISE, acts.shape),
                    -1, 1)
    _, grip3, _, _ = fidelity.run_episode(env, "PickAndPlace", 3, actions=noisy)
    assert 0 < np.abs(grip3 - grip).max() < 0.05
    env.close()


def test_strike_set_is_fixed_and_spread(fidelity):
    a, b = fidelity.strike_set(20), fidelity.strike_set(30)
    assert a == b[:20]                                      # any prefix of one sequence
    s, phi = np.array(a).T
    assert s.min() >= 0.3 and s.max() <= 1.0 and phi.min() >= -0.6 and phi.max() <= 0.6
    assert np.ptp(s) > 0.5 and np.ptp(phi) > 1.0


def test_success_figures_pair_the_seeds(fidelity):
    f = fidelity.success_figures([1, 1, 0, 0, 1, 0, 1, 0], [1, 0, 1, 0, 1, 0, 0, 0])
    assert f["v4"] == 0.5 and f["ours"] == 0.375 and f["n"] == 8
    assert f["diff_se"] == pytest.approx(3 ** 0.5 / 8)   # 3 seeds won in one sim only
    assert fidelity.success_figures([1, 0], [1, 0])["diff_se"] == 0.0


def test_strike_figures_pair_each_strike(fidelity):
    v4, ours = np.array([0.1, 0.2, 0.4]), np.array([0.2, 0.2, 0.2])   # ratios 2, 1, 0.5
    st = fidelity.figures({}, {}, (v4, ours), {})["strikes"]
    assert st["per_strike_geomean"] == pytest.approx(1.0)
    assert st["ratio_of_medians"] == pytest.approx(1.0)
    st = fidelity.figures({}, {}, (v4, np.array([0.2, 0.4, 0.8])), {})["strikes"]
    assert st["per_strike_geomean"] == pytest.approx(2.0) and st["n"] == 3


def test_first_seed_moves_the_episodes(fidelity, tmp_path):
    figs = []
    for first in ("0", "7"):
        out, js = tmp_path / f"f{first}.md", tmp_path / f"f{first}.json"
        assert fidelity.main(["--tasks", "Reach", "--episodes", "1", "--first-seed", first,
                              "--replays", "1", "--strikes", "0", "--steps", "0",
                              "--out", str(out), "--json", str(js)]) == 0
        figs.append(json.loads(js.read_text())["replay"]["Reach"]["ours"]["grip_final"])
    assert "(seeded episodes, seeds from 7)" in out.read_text()
    assert figs[0]["median"] != figs[1]["median"]     # another episode was replayed
    with pytest.raises(SystemExit):
        fidelity.main(["--first-seed", "-1"])


def test_heldout_controllers_are_measured_beside_fetch_v4(fidelity, tmp_path):
    """--controllers heldout: the held-out controllers' table, replay and failure figures
    (one episode each, Push only); refused with --write and on the tuning seeds."""
    out, js = tmp_path / "h.md", tmp_path / "h.json"
    assert fidelity.main(["--controllers", "heldout", "--tasks", "Push", "--episodes", "1",
                          "--replays", "1", "--out", str(out), "--json", str(js)]) == 0
    text = out.read_text()
    assert "## Held-out controllers" in text and fidelity.HELDOUT_FROZEN in text
    assert "## Controllers tuned on Fetch-v4" not in text and "## Slide strikes" not in text
    fig = json.loads(js.read_text())["heldout"]["Push"]
    assert len(fig) >= 3
    for c in fig.values():
        assert c["success"]["n"] == 1 and c["seeds"] == [0, 0]
        assert c["replay"]["ours"]["obj_final"]["n"] == 1
        assert set(c["failures"]) >= {"v4", "ours"}
    with pytest.raises(SystemExit):
        fidelity.main(["--controllers", "heldout", "--write"])
    with pytest.raises(SystemExit):
        fidelity.main(["--controllers", "heldout", "--first-seed", "99990"])


def test_edge_rest_finds_fingers_on_the_cube_top(fidelity):
    obj = np.tile([1.3, 0.75, 0.425], (51, 1))
    grip = np.tile([1.3 - 0.03, 0.75, 0.425 + 0.025 + fidelity.TIP_BELOW_GRIP + 0.001], (51, 1))
    n, z, dxy, d3 = fidelity.edge_rest(grip, obj, "Push")
    assert n == 50 and dxy == pytest.approx(0.03) and z == pytest.approx(grip[0, 2])
    grip[:, 2] = 0.425                                # beside the cube, at its centre height
    assert fidelity.edge_rest(grip, obj, "Push")[0] == 0

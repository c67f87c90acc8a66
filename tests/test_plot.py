"""misc.paper.plot: reading eval.csv files, pooling seeds into a mean with a 95% t-band, and the
PNG written by ``misc plot`` (synthetic runs, no training)."""
import csv
import math

import numpy as np
import pytest
import yaml

from misc.paper import plot
from misc.commands.cli import main

COLUMNS = ["step", "episodes", "success_rate", "mean_task_reward", "mi_estimate",
           "mi_reward_mean", "mi_reward_std", "mi_reward_max", "wall_time"]


def make_run(path, reward, algo, seed, steps, success, mi=None, env_id="bullet_envs/FetchPush-v1"):
    path.mkdir(parents=True)
    (path / "config.yaml").write_text(yaml.safe_dump(
        {"env_id": env_id, "algo": algo, "reward": reward, "seed": seed, "her": False}))
    with open(path / "eval.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for i, (s, r) in enumerate(zip(steps, success)):
            m = "" if mi is None else mi[i]
            w.writerow([s, 10 * i, r, -50 + 50 * r, m, "", "", "", 1.5 * i])
    return path


def test_t_quantile_matches_tables():
    assert plot.t_quantile_975(1) == pytest.approx(12.706, abs=1e-3)
    assert plot.t_quantile_975(4) == pytest.approx(2.776, abs=1e-3)
    assert plot.t_quantile_975(100) == pytest.approx(1.984, abs=1e-3)
    with pytest.raises(ValueError):
        plot.t_quantile_975(0)


def test_mean_band_on_known_numbers():
    steps = np.array([0, 10, 20])
    curves = [(steps, [0.0, 0.5, 1.0]), (steps, [0.2, 0.5, 0.8]), (steps, [0.4, 0.5, 0.6])]
    band = plot.mean_band(curves)
    assert band.n == 3
    np.testing.assert_allclose(band.steps, steps)
    np.testing.assert_allclose(band.mean, [0.2, 0.5, 0.8])
    # sample sd at steps 0 and 20 is 0.2, at step 10 it is 0; t_{0.975,2} = 4.303
    half = 4.3027 * 0.2 / math.sqrt(3)
    np.testing.assert_allclose(band.high - band.mean, [half, 0.0, half], atol=1e-3)
    np.testing.assert_allclose(band.mean - band.low, [half, 0.0, half], atol=1e-3)


def test_mean_band_interpolates_and_cuts_to_common_range():
    a = (np.array([0, 10, 20, 30]), np.array([0.0, 1.0, 2.0, 3.0]))
    b = (np.array([5, 15, 25]), np.array([0.0, 0.0, 0.0]))
    band = plot.mean_band([a, b])
    np.testing.assert_allclose(band.steps, [5, 10, 15, 20, 25])
    np.testing.assert_allclose(band.mean, 0.5 * np.array([0.5, 1.0, 1.5, 2.0, 2.5]))


def test_single_seed_band_is_the_curve():
    band = plot.mean_band([(np.array([0, 1]), np.array([0.3, 0.7]))])
    assert band.n == 1
    np.testing.assert_allclose(band.low, band.mean)
    np.testing.assert_allclose(band.high, band.mean)


def test_range_and_no_band_and_seed_curves():
    steps = np.array([0, 10])
    curves = [(steps, [0.0, 0.4]), (steps, [0.2, 1.0])]
    rng = plot.mean_band(curves, "range")
    np.testing.assert_allclose(rng.low, [0.0, 0.4])
    np.testing.assert_allclose(rng.high, [0.2, 1.0])
    np.testing.assert_allclose(rng.seeds, [[0.0, 0.4], [0.2, 1.0]])
    none = plot.mean_band(curves, "none")
    np.testing.assert_allclose(none.low, none.mean)
    np.testing.assert_allclose(none.high, [0.1, 0.7])
    t95 = plot.mean_band(curves)   # two seeds: 12.7 standard errors either side
    assert t95.high[1] - t95.mean[1] == pytest.approx(12.706 * 0.3, abs=1e-3)
    with pytest.raises(ValueError, match="band must be one of"):
        plot.mean_band(curves, "iqr")


def test_read_eval_csv_empty_cells_are_nan(tmp_path):
    run = make_run(tmp_path / "r", "task", "ddpg", 0, [0, 100], [0.0, 0.5])
    cols = plot.read_eval_csv(run / "eval.csv")
    np.testing.assert_allclose(cols["step"], [0, 100])
    assert np.isnan(cols["mi_estimate"]).all()
    steps, values = plot.load_runs([str(run)])[0].curve("mi_estimate")
    assert len(steps) == 0 and len(values) == 0


def test_groups_by_config_label_and_pools_seeds(tmp_path):
    steps = [0, 1000, 2000]
    for seed in range(3):
        make_run(tmp_path / f"misc-{seed}", "misc", "ddpg", seed, steps,
                 [0.0, 0.3 + 0.1 * seed, 0.8])
    for seed in range(2):
        make_run(tmp_path / f"task-{seed}", "task", "ddpg", seed, steps, [0.0, 0.1, 0.1])
    runs = plot.load_runs([str(tmp_path / "*")])
    bands = plot.group_bands(runs, "success_rate")
    assert set(bands) == {"misc/ddpg", "task/ddpg"}
    assert bands["misc/ddpg"].n == 3 and bands["task/ddpg"].n == 2
    np.testing.assert_allclose(bands["misc/ddpg"].mean, [0.0, 0.4, 0.8])
    # a folder of runs expands to the runs inside it; --label overrides the config label
    runs = plot.load_runs([str(tmp_path)], labels=["all"])
    assert {r.label for r in runs} == {"all"} and len(runs) == 5


def test_plot_png_has_requested_size_and_draws_curves(tmp_path):
    import matplotlib.image as mpimg

    steps = [0, 1000, 2000, 3000]
    for seed in range(3):
        make_run(tmp_path / "runs" / f"misc-{seed}", "misc", "ddpg", seed, steps,
                 [0.0, 0.2 * seed, 0.5, 0.9], mi=[0.0, 0.01, 0.05, 0.1 + 0.01 * seed])
    out = plot.plot_runs([str(tmp_path / "runs" / "misc-*")], tmp_path / "p.png",
                         metrics=["success_rate", "mi_estimate"], width=6.4, height=4.0, dpi=100)
    assert out.is_file()
    img = mpimg.imread(out)
    assert img.shape[:2] == (800, 640)  # height = 2 panels x 4 in x 100 dpi
    # the C0 line colour (#1f77b4) appears somewhere: a curve was drawn
    c0 = np.array([0x1F, 0x77, 0xB4]) / 255.0
    assert (np.abs(img[..., :3] - c0).max(axis=-1) < 0.05).sum() > 100


def test_plot_errors(tmp_path):
    make_run(tmp_path / "r", "task", "ddpg", 0, [0, 1], [0.0, 1.0])
    with pytest.raises(FileNotFoundError, match="no run directory"):
        plot.load_runs([str(tmp_path / "nothing-*")])
    with pytest.raises(ValueError, match="no column 'nope'"):
        plot.plot_runs([str(tmp_path / "r")], tmp_path / "p.png", metrics=["nope"])
    with pytest.raises(ValueError, match="one --label per run pattern"):
        plot.load_runs([str(tmp_path / "r")], labels=["a", "b"])


def test_cli_plot(tmp_path, capsys):
    make_run(tmp_path / "r0", "misc", "sac", 0, [0, 10], [0.1, 0.9])
    make_run(tmp_path / "r1", "misc", "sac", 1, [0, 10], [0.3, 0.7])
    out = tmp_path / "fig" / "curves.png"
    assert main(["plot", str(tmp_path / "r*"), "--out", str(out), "--metric",
                 "success_rate,mean_task_reward"]) == 0
    assert out.is_file() and str(out) in capsys.readouterr().out
    assert main(["plot", str(tmp_path / "missing"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no run directory" in err and len(err.strip().splitlines()) == 1
    assert main(["plot", str(tmp_path / "r0"), "--metric", "bogus", "--out", str(out)]) == 2
    assert "bogus" in capsys.readouterr().err
    out2 = tmp_path / "range.png"
    assert main(["plot", str(tmp_path / "r*"), "--out", str(out2), "--band", "range",
                 "--seeds"]) == 0
    assert out2.is_file()
    with pytest.raises(SystemExit):
        main(["plot", str(tmp_path / "r*"), "--band", "iqr"])

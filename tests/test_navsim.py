import numpy as np
import pytest
from sklearn.metrics import precision_recall_curve, roc_auc_score

from bitrap.navsim import (
    SCORE_FLOOR,
    average_precision_40,
    bezier_paths,
    collision_labels,
    collision_scores,
    find_scenes,
    roc_auc,
)


@pytest.mark.parametrize("control", ["box", "corridor"])
def test_bezier_paths_start_and_end_where_they_must(control):
    rng = np.random.default_rng(0)
    start, goal = np.array([1.0, 2.0]), np.array([5.0, -1.0])
    paths = bezier_paths(start, goal, 50, rng, control=control)
    assert paths.shape == (50, 12, 2)
    np.testing.assert_allclose(paths[:, -1], np.broadcast_to(goal, (50, 2)))
    step = np.linalg.norm(goal - start) / 12
    first = np.linalg.norm(paths[:, 0] - start, axis=1)
    assert first.max() < 4 * step  # the first way-point is about one (curved, jittered) step away
    assert len({tuple(p[5]) for p in paths}) == 50  # random curves
    if control == "box":  # curves stay in the start-goal rectangle, up to the way-point jitter
        lo, hi = np.minimum(start, goal) - 0.5 * step, np.maximum(start, goal) + 0.5 * step
        assert (paths >= lo - 1e-9).all() and (paths <= hi + 1e-9).all()


def _paths_one_by_one(start, goal, n_paths, rng, steps=12, jitter=0.5, control="box"):
    """The simulation's candidate paths written as a plain loop over paths (the reference)."""
    import math

    d = goal - start
    length = max(float(np.linalg.norm(d)), 1e-6)
    along, spread = d / length, max(0.6 * length, 0.5)
    across = np.array([-along[1], along[0]])
    dense = np.linspace(0.0, 1.0, 200)
    out = np.empty((n_paths, steps, 2))
    for i in range(n_paths):
        if control == "box":
            ctrl = [rng.uniform(np.minimum(start, goal), np.maximum(start, goal)) for _ in range(1 + i % 2)]
        else:
            ctrl = [start + rng.uniform(0, 1) * d + rng.uniform(-spread, spread) * across for _ in range(1 + i % 2)]
        pts = np.array([start, *sorted(ctrl, key=lambda c: float((c - start) @ along)), goal])
        n = len(pts) - 1
        curve = np.stack([math.comb(n, k) * dense**k * (1 - dense) ** (n - k) for k in range(n + 1)], -1) @ pts
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
        targets = arc[-1] * np.arange(1, steps + 1) / steps
        wp = np.stack([np.interp(targets, arc, curve[:, 0]), np.interp(targets, arc, curve[:, 1])], -1)
        wp[:-1] += rng.uniform(-jitter, jitter, size=(steps - 1, 2)) * arc[-1] / steps
        out[i] = wp
    return out


@pytest.mark.parametrize("control", ["box", "corridor"])
def test_vectorised_paths_equal_the_path_by_path_loop(control):
    for seed, (start, goal) in enumerate([([1.0, 2.0], [5.0, -1.0]), ([0.0, 0.0], [0.0, 0.0]), ([3, 3], [3.2, 2.9])]):
        start, goal = np.array(start, float), np.array(goal, float)
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        got = bezier_paths(start, goal, 31, a, control=control)
        ref = _paths_one_by_one(start, goal, 31, b, control=control)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
        assert a.random() == b.random()  # the same numbers were drawn


def test_unknown_control_reading_is_an_error():
    with pytest.raises(ValueError, match="control='wide'"):
        bezier_paths(np.zeros(2), np.ones(2), 4, np.random.default_rng(0), control="wide")


def test_collision_labels():
    path_through = np.linspace([0, 0], [11, 0], 12)[None]
    far = path_through + np.array([0, 5.0])
    gt = np.linspace([0, 0.1], [11, 0.1], 12)[None]  # walks 0.1 m beside the path, same timing
    assert collision_labels(np.concatenate([path_through, far]), gt).tolist() == [True, False]
    late = gt[:, ::-1]  # same places, opposite timing: only the middle crossing is close in time
    assert collision_labels(path_through, late + np.array([0, 1.0])).tolist() == [False]


def test_auc_and_ap40_agree_with_sklearn():
    rng = np.random.default_rng(3)
    for _ in range(5):
        y = rng.random(300) < 0.1
        s = np.round(rng.normal(size=300) + y, 1)  # with ties
        assert abs(roc_auc(y, s) - roc_auc_score(y, s)) < 1e-12  # same statistic, up to rounding
        precision, recall, _ = precision_recall_curve(y, s)
        levels = np.arange(1, 41) / 40
        ref = np.mean([precision[recall >= r].max() for r in levels])
        assert abs(average_precision_40(y, s) - ref) < 1e-12


def test_path_avoiding_the_predicted_crowd_scores_lowest():
    rng = np.random.default_rng(1)
    # A crowd predicted to stand around (5, 0) for all 12 steps; paths from (0, 0) to (10, 0).
    crowd = rng.normal([5.0, 0.0], 0.3, size=(3, 2000, 12, 2))
    straight = np.linspace([10 / 12, 0], [10, 0], 12)
    detour = straight + np.array([0.0, 4.0]) * np.sin(np.linspace(0, np.pi, 12))[:, None]
    detour[-1] = [10, 0]
    scores = collision_scores(np.stack([straight, detour]), crowd)
    assert scores[1] < scores[0] and scores[0] > SCORE_FLOOR
    pooled = collision_scores(np.stack([straight, detour]), crowd, kde="pooled")
    assert pooled[1] < pooled[0]


@pytest.mark.parametrize("kde", ["per-step", "pooled"])
def test_scores_equal_scipy_kdes_evaluated_everywhere(kde):
    """The lazily evaluated score is the max over every way-point and every neighbour's KDE."""
    from scipy.stats import gaussian_kde

    rng = np.random.default_rng(5)
    # Three neighbours: two elongated clouds walking across the paths' area, one far away.
    base = np.stack([np.linspace([0, -2], [6, 2], 12), np.linspace([6, 0], [0, 0.5], 12), np.full((12, 2), 40.0)])
    samples = base[:, None] + rng.normal(0, 1, (3, 400, 12, 2)) * [0.6, 0.15] * np.linspace(0.2, 1, 12)[:, None]
    paths = np.concatenate([bezier_paths(np.zeros(2), np.array([6.0, 0.0]), 40, rng),
                            bezier_paths(np.array([0.0, 8.0]), np.array([6.0, 8.0]), 10, rng)])  # 10 far paths
    got = collision_scores(paths, samples, kde)
    if kde == "per-step":
        ll = np.stack([[gaussian_kde(samples[j, :, t].T).logpdf(paths[:, t].T) for t in range(12)]
                       for j in range(3)])  # (J, T, P)
        ref = np.maximum(ll, SCORE_FLOOR).max(axis=(0, 1))
    else:
        from bitrap.navsim import Clouds

        pick = np.random.default_rng(0).choice(400 * 12, size=2000, replace=False)
        pooled = samples.reshape(3, -1, 2)[:, pick]
        assert Clouds(samples, kde).n == 2000
        ll = np.stack([gaussian_kde(pooled[j].T).logpdf(paths.reshape(-1, 2).T).reshape(50, 12) for j in range(3)])
        ref = np.maximum(ll, SCORE_FLOOR).max(axis=(0, 2))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert (ref[:40] > SCORE_FLOOR).any() and (ref[40:] == SCORE_FLOOR).all()
    # The first 40 paths share their goal, which is then scored once for all of them.
    np.testing.assert_allclose(collision_scores(paths[:40], samples, kde), ref[:40], rtol=0, atol=1e-9)


def test_bound_maps_never_fall_below_the_density():
    """The map bound of a cloud at a point is at least its exact log-density, inside the sample
    box, around it and far beyond the map (border cells), wherever that density could count
    (above the floor; below it float32 may underflow to -inf); and it is tight enough to prune."""
    import torch

    from bitrap.navsim import Clouds

    rng = np.random.default_rng(3)
    modes = rng.normal(0, 2, (4, 1, 1, 2))  # two windows, each a two-mode cloud per step
    samples = np.concatenate([modes[:2] + rng.normal(0, 0.3, (2, 300, 3, 2)),
                              modes[2:] + rng.normal(0, [0.05, 0.8], (2, 300, 3, 2))], axis=1)
    clouds = Clouds(samples)
    cloud = torch.as_tensor(rng.integers(0, clouds.windows * clouds.steps, 4000))
    at = torch.as_tensor(np.concatenate([rng.normal(0, 3, (3000, 2)), rng.normal(0, 60, (1000, 2))]))
    white_at, bound = clouds._candidates(cloud, at)
    exact = clouds._log_density(cloud, white_at)
    counts = exact > SCORE_FLOOR - 10
    assert bool((bound[counts] >= exact[counts]).all()) and bool((exact[bound < SCORE_FLOOR] < SCORE_FLOOR).all())
    assert (~counts).sum() > 100  # the far points were far
    near = exact > SCORE_FLOOR
    assert near.sum() > 1000 and float((bound - exact)[near].median()) < 1.0


def test_compiled_kernels_give_the_eager_scores():
    from bitrap.navsim import Clouds

    rng = np.random.default_rng(8)
    base = np.stack([np.linspace([0, -2], [6, 2], 12), np.linspace([6, 0], [0, 0.5], 12)])
    samples = base[:, None] + rng.normal(0, 0.5, (2, 500, 12, 2))
    paths = bezier_paths(np.zeros(2), np.array([6.0, 0.0]), 30, rng)
    eager = Clouds(samples).scores(paths)
    compiled = Clouds(samples, compiled=True).scores(paths)
    np.testing.assert_allclose(compiled, eager, rtol=0, atol=1e-12)
    from bitrap.navsim import _kernels, kernel_log_sum

    assert _kernels(True)["exact"] is not kernel_log_sum  # compiled for real, not the eager fallback
    assert (eager > SCORE_FLOOR).sum() > 10


def test_paths_of_several_generators_are_their_own_draws_concatenated():
    start, goal = np.array([1.0, 2.0]), np.array([5.0, -1.0])
    together = bezier_paths(start, goal, 9, [np.random.default_rng(s) for s in range(3)])
    apart = np.concatenate([bezier_paths(start, goal, 9, np.random.default_rng(s)) for s in range(3)])
    np.testing.assert_array_equal(together, apart)


@pytest.mark.parametrize("control", ["box", "corridor"])
def test_paths_of_several_robots_are_their_calls_one_after_the_other(control):
    starts, goals = np.array([[1.0, 2.0], [0.0, 0.0], [3.0, 3.0]]), np.array([[5.0, -1.0], [0.0, 0.0], [3.2, 2.9]])
    a, b = [np.random.default_rng(s) for s in range(2)], [np.random.default_rng(s) for s in range(2)]
    together = bezier_paths(starts, goals, 7, a, control=control)
    apart = np.stack([bezier_paths(s, g, 7, b, control=control) for s, g in zip(starts, goals)])
    assert together.shape == (3, 14, 12, 2)
    np.testing.assert_array_equal(together, apart)
    assert all(x.random() == y.random() for x, y in zip(a, b))


def test_find_scenes_groups_by_file_and_frame():
    from bitrap.data.simulator import simulate_windows

    w = simulate_windows("test", n_agents=3, seed=0)
    w.frame[:] = 70
    w.file[:] = "a.txt"
    w.file[0] = "b.txt"
    scenes = find_scenes(w)
    assert all(w.file[s.robot] == "a.txt" for s in scenes)
    assert len(scenes) == len(w) - 1 and all(len(s.neighbours) == len(w) - 2 for s in scenes)


def test_max_scenes_keeps_whole_frame_groups():
    from bitrap.data.simulator import simulate_windows

    w = simulate_windows("test", n_agents=12, seed=0)
    w.file[:] = "a.txt"
    w.frame[:] = np.arange(len(w)) // 3  # groups of three windows
    full = find_scenes(w)
    some = find_scenes(w, max_scenes=5)
    assert len(full) == len(w) and 0 < len(some) <= 5
    assert {s.robot for s in some} <= {s.robot for s in full}
    for s in some:  # each kept robot has the two other windows of its frame as neighbours
        assert len(s.neighbours) == 2 and set(w.frame[s.neighbours]) == {w.frame[s.robot]}
    assert len({w.frame[s.robot] for s in some}) * 3 == len(some)
    with pytest.raises(ValueError, match="max_scenes"):
        find_scenes(w, max_scenes=0)


def test_navsim_end_to_end_on_simulated_walkers(tmp_path, tiny_overrides):
    import json

    from bitrap.config import load_config
    from bitrap.navsim import run_navsim
    from bitrap.train import fit

    run = tmp_path / "run"
    fit(load_config(None, [*tiny_overrides, "data.sim_agents=12", "optim.epochs=1"]), run, progress=False)
    r = run_navsim(run, tmp_path / "nav", n_paths=10, samples=40, repeats=2, progress=False, compiled=False)
    saved = json.loads((tmp_path / "nav" / "navsim.json").read_text())
    assert saved["scenes"] == r["scenes"] == saved["all_scenes"] > 0 and len(saved["per_repeat"]) == 2
    assert saved["seconds_total"] >= saved["seconds_predict"] + saved["seconds_simulate"] > 0
    assert saved["model"] == "bitrap_np_h32"  # the tiny model is 32 wide: its rows are not the paper width's
    for key in ("spcr", "spcr_random", "auc", "ap40"):
        assert set(saved[key]) == {"mean", "std"}
        assert 0 <= saved[key]["mean"] <= 1 and saved[key]["std"] >= 0, (key, saved[key])
    assert (tmp_path / "nav" / "navsim_roc.png").is_file() and (tmp_path / "nav" / "navsim_pr.png").is_file()


def test_table_row_says_when_scenes_were_subsampled():
    from bitrap.navsim import table_row

    stat = {"mean": 0.01, "std": 0.002}
    result = {"model": "bitrap_np", "protocol": "honest", "scene": "univ", "kde": "per-step", "control": "box",
              "scenes": 300, "all_scenes": 1200, "collided_to_free": "1:20", "spcr": stat, "spcr_random": stat,
              "auc": stat, "ap40": stat}
    assert "| 300 of 1200 |" in table_row(result, "bitrap navsim x")
    assert "| 1200 |" in table_row({**result, "scenes": 1200}, "bitrap navsim x")
    # A narrow variant gets its own row and its family's paper numbers; TraP-NP has none.
    assert "| bitrap_np_bwd32 |" in table_row({**result, "model": "bitrap_np_bwd32"}, "x")
    assert "5.8 % / 81.0 / 33.4" in table_row({**result, "model": "bitrap_np_bwd32"}, "x")
    assert "| – |" in table_row({**result, "model": "trap_np"}, "x")


def test_model_label_names_the_widths():
    from bitrap.config import ModelConfig
    from bitrap.navsim import model_label

    assert model_label(ModelConfig()) == "bitrap_np"
    assert model_label(ModelConfig(backward_hidden=32, backward_input=32)) == "bitrap_np_bwd32"
    assert model_label(ModelConfig(variant="bitrap_gmm", hidden=32)) == "bitrap_gmm_h32"


@pytest.mark.parametrize("kde", ["per-step", "pooled"])
def test_batched_simulation_equals_the_repeat_by_repeat_loop(kde):
    """simulate() scores all repeats of a frame's robots at once and reuses the frame's KDEs; the
    result must be what scoring each scene of each repeat on its own gives."""
    from bitrap.data.simulator import simulate_windows
    from bitrap.navsim import curves, simulate

    w = simulate_windows("test", n_agents=12, seed=2)
    w.file[:] = "a.txt"
    w.frame[:] = np.arange(len(w)) // 4  # frame groups of four windows
    rng = np.random.default_rng(0)
    # Predicted futures: the true future plus noise, so that scores and labels are related.
    samples = w.fut[:, None] + rng.normal(0, 0.3, (len(w), 300, w.t_fut, 2))
    scenes = find_scenes(w)
    got = simulate(w, samples, n_paths=30, repeats=3, seed=4, kde=kde, progress=False)
    for rep in range(3):
        r, pick = np.random.default_rng(4 * 1000 + rep), np.random.default_rng([4, rep, 1])
        safe, rand, all_s, all_l = [], [], [], []
        for sc in scenes:
            start, goal = w.obs[sc.robot, -1].astype(float), w.fut[sc.robot, -1].astype(float)
            paths = bezier_paths(start, goal, 30, r, w.t_fut)
            labels = collision_labels(paths, w.fut[sc.neighbours])
            scores = collision_scores(paths, samples[sc.neighbours], kde)
            safe.append(labels[pick.choice(np.flatnonzero(scores == scores.min()))])
            rand.append(labels[pick.integers(30)])
            all_s.append(scores)
            all_l.append(labels)
        s, lab = np.concatenate(all_s), np.concatenate(all_l)
        rep_got = got["per_repeat"][rep]
        assert rep_got["spcr"] == np.mean(safe) and rep_got["spcr_random"] == np.mean(rand)
        assert abs(rep_got["auc"] - roc_auc(lab, s)) < 1e-12 and lab.any()
        assert abs(rep_got["ap40"] - average_precision_40(lab, s)) < 1e-12
        assert rep_got["curves"] == curves(lab, s)


def test_navsim_command_runs_several_runs_in_one_process(tmp_path, tiny_np_run, capsys, monkeypatch):
    import json
    import shutil

    import bitrap.plot
    from bitrap.cli import main

    # The figures are checked by the end-to-end test above; drawing them here only costs time.
    curves = []
    monkeypatch.setattr(bitrap.plot, "plot_navsim_curves", lambda result, out: curves.append(out.name))
    monkeypatch.setattr(bitrap.plot, "plot_navsim_scene", lambda *args: None)

    a, b = tmp_path / "eth", tmp_path / "hotel"
    shutil.copytree(tiny_np_run, a)
    shutil.copytree(tiny_np_run, b)
    results = tmp_path / "results.md"
    args = ["navsim", str(a), str(b), "--out", str(tmp_path / "nav"), "--paths", "5", "--samples", "30",
            "--repeats", "1", "--results", str(results), "--no-compile", "--no-progress"]
    assert main(args) == 0
    for name in ("eth", "hotel"):
        saved = json.loads((tmp_path / "nav" / name / "navsim.json").read_text())
        assert saved["scenes"] > 0 and saved["run_dir"] == str(tmp_path / name)
    assert "bitrap_np_h32" in results.read_text()
    assert curves == ["eth", "hotel"]  # each run's figures go to its own folder
    assert main([*args, "--scene", "hotel"]) == 2
    assert "--scene works with one run directory only" in capsys.readouterr().err
    twin = tmp_path / "other" / "eth"  # same folder name as `a`: both outputs would go to nav/eth
    assert main(["navsim", str(a), str(twin), "--out", str(tmp_path / "nav2"), "--results", ""]) == 2
    assert "distinct folder names" in capsys.readouterr().err and not (tmp_path / "nav2").exists()

"""End to end on the simulator: train, resume, evaluate, CLI."""

import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file, save_file

from bitrap.cli import main
from bitrap.config import ConfigError, load_config
from bitrap.evaluate import evaluate_run
from bitrap.train import fit


def test_run_directory_contents(tmp_path, tiny_overrides):
    cfg = load_config(None, tiny_overrides)
    res = fit(cfg, tmp_path / "run", progress=False)
    run = tmp_path / "run"
    for name in ("config.yaml", "log.txt", "metrics.jsonl", "checkpoints/best.safetensors",
                 "checkpoints/best.json", "checkpoints/last.safetensors", "checkpoints/last.optim.safetensors"):
        assert (run / name).is_file(), name
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [0, 1]
    assert res.best_epoch == min(range(2), key=lambda e: lines[e]["val_ade"])
    assert load_config(run / "config.yaml").to_dict() == cfg.to_dict()
    with pytest.raises(FileExistsError, match="--resume"):
        fit(cfg, run, progress=False)


def test_keep_epochs_keeps_each_epoch_and_best_is_one_of_them(tmp_path, tiny_overrides, capsys):
    run = tmp_path / "run"
    fit(load_config(None, [*tiny_overrides, "run.keep_epochs=true"]), run, progress=False)
    kept = sorted(p.name for p in (run / "checkpoints").glob("epoch_*.safetensors"))
    assert kept == ["epoch_000.safetensors", "epoch_001.safetensors"]
    best = load_file(str(run / "checkpoints/best.safetensors"))
    best_epoch = json.loads((run / "checkpoints/best.json").read_text())["epoch"]
    same = load_file(str(run / f"checkpoints/epoch_{best_epoch:03d}.safetensors"))
    for k in best:
        np.testing.assert_array_equal(best[k].numpy(), same[k].numpy(), err_msg=k)
    rep = evaluate_run(run, "val", samples=5, checkpoint="epoch_001", device="cpu", progress=False)
    assert rep["protocol"]["checkpoint"] == "epoch_001"
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", str(run), "--checkpoint", "epoch1"])
    assert exit_info.value.code == 2 and "best, last or epoch_NNN" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="epoch_005"):
        evaluate_run(run, "val", samples=5, checkpoint="epoch_005", device="cpu", progress=False)


def test_resume_continues_exactly(tmp_path, tiny_overrides):
    cfg = load_config(None, [*tiny_overrides, "optim.epochs=3"])
    fit(cfg, tmp_path / "straight", progress=False)
    cfg1 = load_config(None, [*tiny_overrides, "optim.epochs=1"])
    fit(cfg1, tmp_path / "cut", progress=False)  # a run "killed" after its first epoch ...
    fit(cfg, tmp_path / "cut", resume=True, progress=False)  # ... and resumed to the end
    a = load_file(str(tmp_path / "straight/checkpoints/last.safetensors"))
    b = load_file(str(tmp_path / "cut/checkpoints/last.safetensors"))
    for k in a:
        np.testing.assert_array_equal(a[k].numpy(), b[k].numpy(), err_msg=k)
    va = [json.loads(x)["val_ade"] for x in (tmp_path / "straight/metrics.jsonl").read_text().splitlines()]
    vb = [json.loads(x)["val_ade"] for x in (tmp_path / "cut/metrics.jsonl").read_text().splitlines()]
    assert va == vb

    changed = load_config(None, [*tiny_overrides, "optim.epochs=4", "optim.lr=0.01"])
    with pytest.raises(ConfigError, match=r"--resume with a different config: optim.lr: saved 0.001, now 0.01"):
        fit(changed, tmp_path / "cut", resume=True, progress=False)  # epochs may change, the rate may not


def test_a_run_killed_inside_an_epoch_resumes_exactly_from_its_partial_checkpoint(tmp_path, tiny_overrides,
                                                                                   monkeypatch, caplog):
    import shutil

    import bitrap.train

    fit(load_config(None, tiny_overrides), tmp_path / "straight", progress=False)
    save, calls = bitrap.train.save_checkpoint, []

    def killed_after_third_partial(folder, name, *args, **kwargs):
        out = save(folder, name, *args, **kwargs)
        calls.append(name)
        if calls.count("partial") == 3:
            raise KeyboardInterrupt  # the session ends inside epoch 0
        return out

    often = load_config(None, [*tiny_overrides, "run.checkpoint_minutes=1e-9"])  # a partial after every batch
    monkeypatch.setattr(bitrap.train, "save_checkpoint", killed_after_third_partial)
    with pytest.raises(KeyboardInterrupt):
        fit(often, tmp_path / "cut", progress=False)
    monkeypatch.setattr(bitrap.train, "save_checkpoint", save)
    ckpt = tmp_path / "cut/checkpoints"
    assert calls == ["partial"] * 3 and not (ckpt / "last.json").exists()
    assert json.loads((ckpt / "partial.json").read_text())["batch"] == 2
    with pytest.raises(FileExistsError, match="--resume"):
        fit(often, tmp_path / "cut", progress=False)
    shutil.copytree(tmp_path / "cut", tmp_path / "broken")
    with caplog.at_level("INFO", logger="bitrap.train"):
        fit(load_config(None, tiny_overrides), tmp_path / "cut", resume=True, progress=False)
    assert "inside epoch 0, after batch 3" in caplog.text
    # a partial whose optimiser file comes from another save is ignored: the epoch starts again
    save_file({}, str(tmp_path / "broken/checkpoints/partial.optim.safetensors"), metadata={"bitrap_save": "other"})
    with caplog.at_level("WARNING", logger="bitrap.train"):
        fit(often, tmp_path / "broken", resume=True, progress=False)
    assert "ignoring the partial checkpoint" in caplog.text
    a = load_file(str(tmp_path / "straight/checkpoints/last.safetensors"))
    for run in ("cut", "broken"):
        b = load_file(str(tmp_path / run / "checkpoints/last.safetensors"))
        for k in a:
            np.testing.assert_array_equal(a[k].numpy(), b[k].numpy(), err_msg=f"{run} {k}")
        lines = [json.loads(x) for x in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]
        straight = [json.loads(x) for x in (tmp_path / "straight/metrics.jsonl").read_text().splitlines()]
        assert [r["val_ade"] for r in lines] == [r["val_ade"] for r in straight]
        assert [r["train_loss"] for r in lines] == pytest.approx([r["train_loss"] for r in straight], rel=1e-12)
        assert not list((tmp_path / run / "checkpoints").glob("partial*"))  # cleaned up at the epoch's end


def test_resume_refuses_checkpoint_files_from_two_saves(tmp_path, tiny_overrides):
    """A run killed between the renames of one save (weights new, JSON old) is caught, not resumed."""
    import shutil

    cfg = load_config(None, [*tiny_overrides, "optim.epochs=2"])
    fit(load_config(None, [*tiny_overrides, "optim.epochs=1"]), tmp_path / "a", progress=False)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    fit(cfg, tmp_path / "a", resume=True, progress=False)  # the clean resume works
    ckpt_a, ckpt_b = tmp_path / "a/checkpoints", tmp_path / "b/checkpoints"
    stamp = json.loads((ckpt_b / "last.json").read_text())["save_stamp"]
    assert len(stamp) == 32 and stamp != json.loads((ckpt_a / "last.json").read_text())["save_stamp"]
    shutil.copy(ckpt_a / "last.safetensors", ckpt_b / "last.safetensors")  # epoch-1 weights, epoch-0 JSON
    with pytest.raises(ValueError, match=r"last\.safetensors: written by another save than .*last\.json"):
        fit(cfg, tmp_path / "b", resume=True, progress=False)
    shutil.copy(ckpt_a / "last.json", ckpt_b / "last.json")  # weights and JSON agree, optimiser moments do not
    with pytest.raises(ValueError, match=r"last\.optim\.safetensors: written by another save"):
        fit(cfg, tmp_path / "b", resume=True, progress=False)
    old = json.loads((ckpt_a / "best.json").read_text())
    del old["save_stamp"]  # weights stamped, JSON not: also two saves
    (ckpt_a / "best.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match="written by another save"):
        evaluate_run(tmp_path / "a", "val", samples=2, seed=0, progress=False)
    save_file(load_file(str(ckpt_a / "best.safetensors")), str(ckpt_a / "best.safetensors"))
    evaluate_run(tmp_path / "a", "val", samples=2, seed=0, progress=False)  # from before stamps: loads


def test_broken_checkpoints_are_refused_with_the_file_named(tmp_path, tiny_overrides):
    """A sidecar that is not JSON, names a bad config or another architecture, weights that lack a
    tensor, or weights without their sidecar: each error names the file."""
    from safetensors import safe_open

    from bitrap.checkpoint import load_model

    run = tmp_path / "run"
    fit(load_config(None, [*tiny_overrides, "optim.epochs=1"]), run, progress=False)
    ckpt = run / "checkpoints"
    sidecar, weights = ckpt / "best.json", ckpt / "best.safetensors"
    good = sidecar.read_text()
    sidecar.write_text("{not json")
    with pytest.raises(ValueError, match=r"best\.json: invalid JSON"):
        load_model(run)
    meta = json.loads(good)
    meta["config"]["model"]["hidden"] = 48  # another width than the saved tensors
    sidecar.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"best\.safetensors: weights do not fit model.variant='bitrap_np'"):
        load_model(run)
    meta["config"]["model"]["hidden"] = "wide"
    sidecar.write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=r"model.hidden='wide'.*best\.json"):
        load_model(run)
    sidecar.write_text(good)
    with safe_open(str(weights), "pt") as f:
        stamp = f.metadata()
    tensors = load_file(str(weights))
    dropped = sorted(tensors)[0]
    del tensors[dropped]
    save_file(tensors, str(weights), metadata=stamp)  # same save stamp, one tensor short
    with pytest.raises(ValueError, match=rf"weights do not fit .*missing \[{dropped!r}"):
        load_model(run)
    sidecar.write_text(json.dumps({"epoch": 0}))
    with pytest.raises(ValueError, match=r"best\.json: no 'config' mapping"):
        load_model(run)
    sidecar.write_text(good)
    weights.write_bytes(b"version https://git-lfs.github.com/spec/v1\noid sha256:0\nsize 1\n")  # an LFS pointer
    with pytest.raises(ValueError, match=r"best\.safetensors: not a readable safetensors file"):
        load_model(run)
    sidecar.unlink()
    with pytest.raises(FileNotFoundError, match=r"no checkpoint \(expected best.safetensors and best.json\)$"):
        load_model(run)


def test_eval_is_deterministic_and_writes_report_and_samples(tmp_path, tiny_overrides):
    run = tmp_path / "run"
    fit(load_config(None, tiny_overrides), run, progress=False)
    r1 = evaluate_run(run, "test", samples=6, seed=4, report=tmp_path / "r1.json",
                      save_samples=tmp_path / "s1.npz", progress=False)
    r2 = evaluate_run(run, "test", samples=6, seed=4, save_samples=tmp_path / "s2.npz", progress=False)
    assert r1["ade"] == r2["ade"] and r1["fde"] == r2["fde"]
    rep = json.loads((tmp_path / "r1.json").read_text())
    for key in ("ade", "fde", "n_agents", "samples", "protocol", "seed"):
        assert key in rep
    assert rep["protocol"]["feature_mode"] == "honest" and rep["protocol"]["checkpoint"] == "best"
    s1, s2 = np.load(tmp_path / "s1.npz"), np.load(tmp_path / "s2.npz")
    n = rep["n_agents"]
    assert s1["obs"].shape == (n, 8, 2) and s1["gt"].shape == (n, 12, 2) and s1["pred"].shape == (n, 6, 12, 2)
    assert s1["file"].shape == s1["agent_id"].shape == s1["frame"].shape == (n,)
    np.testing.assert_array_equal(s1["pred"], s2["pred"])
    r3 = evaluate_run(run, "test", samples=6, seed=5, progress=False)
    assert r3["ade"] != r1["ade"]


def test_cli_train_eval(tmp_path, tiny_overrides, capsys):
    run = tmp_path / "cli_run"
    args = ["train", "configs/eth_ucy/bitrap_np.yaml", "--out", str(run), "--max-epochs", "1", "--no-progress"]
    for o in tiny_overrides:
        args += ["--set", o]
    assert main(args) == 0
    assert load_config(run / "config.yaml").optim.epochs == 1
    assert main(["eval", str(run), "--samples", "4", "--report", str(tmp_path / "r.json")]) == 0
    captured = capsys.readouterr()
    assert "best-of-4 ADE" in captured.out and "sampling" in captured.err  # the tqdm bar
    assert main(["eval", str(run), "--samples", "4", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "best-of-4 ADE" in captured.out and "sampling" not in captured.err  # no tqdm bar
    report = tmp_path / "nll.json"
    assert main(["eval", str(run), "--samples", "4", "--nll", "--nll-samples", "30", "--nll-max-agents", "6",
                 "--report", str(report), "--no-progress"]) == 0
    rep = json.loads(report.read_text())
    assert 0.0 <= rep["nll_clipped"] <= 1.0 and len(rep["nll_clipped_per_step"]) == len(rep["nll_per_step"])
    assert f"{100 * rep['nll_clipped']:.1f} % of agent-steps at the clip" in capsys.readouterr().out
    assert main(["train", "configs/eth_ucy/bitrap_np.yaml", "--out", str(tmp_path / "x"),
                 "--set", "optim.lr=fast"]) == 2
    assert "optim.lr='fast': expected float" in capsys.readouterr().err
    assert main(["train", "configs/eth_ucy/bitrap_np.yaml", "--print-config"]) == 0
    assert "variant: bitrap_np" in capsys.readouterr().out
    assert main(["train", "configs/eth_ucy/bitrap_np.yaml"]) == 2
    assert "--out DIR is required" in capsys.readouterr().err
    assert main(["reproduce", "jaad", "--protocol", "legacy", "--out", str(tmp_path / "r")]) == 2
    assert "--protocol: only for eth_ucy" in capsys.readouterr().err
    assert main(["reproduce", "jaad", "--figures", str(tmp_path / "f"), "--out", str(tmp_path / "r")]) == 2
    assert "--figures: only for eth_ucy" in capsys.readouterr().err
    assert main(["reproduce", "pie", "--scenes", "hotel", "--nll-precision", "bf16", "--out", str(tmp_path / "r")]) == 2
    assert "--scenes, --nll-precision: only for eth_ucy, not pie" in capsys.readouterr().err
    assert main(["reproduce", "eth_ucy", "--seeds", "0,a", "--out", str(tmp_path / "r")]) == 2
    assert "--seeds '0,a': expected comma-separated integers" in capsys.readouterr().err
    assert main(["eval", str(run), "--device", "gpu"]) == 2
    assert "--device 'gpu'" in capsys.readouterr().err


def test_legacy_protocol_is_kept_by_eval(tmp_path, tiny_overrides):
    run = tmp_path / "legacy"
    fit(load_config(None, [*tiny_overrides, "data.protocol=legacy", "optim.epochs=1"]), run, progress=False)
    rep = evaluate_run(run, "test", samples=3, progress=False)
    assert rep["protocol"]["feature_mode"] == "legacy" and "LEAKS" in rep["protocol"]["features"]


@pytest.mark.parametrize("variant", ["bitrap_np", "bitrap_gmm"])
def test_plot_run_writes_pngs(tmp_path, tiny_overrides, variant, monkeypatch):
    import bitrap.plot
    from bitrap.api import plot_run

    ellipses = []
    draw = bitrap.plot._ellipse
    monkeypatch.setattr(bitrap.plot, "_ellipse", lambda ax, mean, cov, alpha, color: (
        ellipses.append((mean, cov, alpha)), draw(ax, mean, cov, alpha, color)))
    run = tmp_path / variant
    fit(load_config(None, [*tiny_overrides, f"model.variant={variant}", "model.components=3",
                           "optim.epochs=1"]), run, progress=False)
    paths = plot_run(run, "test", tmp_path / "plots", agents=2, samples=5)
    assert len(paths) == 2 and all(p.suffix == ".png" and p.stat().st_size > 10_000 for p in paths)
    # the GMM's goal mixture is drawn: one 2-sigma ellipse per component and agent, opacity by weight
    assert len(ellipses) == (2 * 3 if variant == "bitrap_gmm" else 0)
    assert all(0.05 <= a <= 0.65 + 1e-6 and np.all(np.linalg.eigvalsh(c) > 0) for _, c, a in ellipses)
    if ellipses:  # each agent's heaviest component is the most opaque
        assert [max(a for _, _, a in ellipses[i:i + 3]) for i in (0, 3)] == pytest.approx([0.65, 0.65])


def test_reproduce_adds_nll_in_its_own_precision_and_writes_the_table(tmp_path, tiny_overrides):
    from bitrap.reproduce import reproduce_eth_ucy

    results = tmp_path / "results.md"
    kw = dict(model="bitrap_np", config="configs/eth_ucy/bitrap_np.yaml", overrides=[*tiny_overrides, "optim.epochs=1"],
              scenes=("hotel",), out=tmp_path / "runs", results=results, progress=False, nll=True,
              nll_max_agents=20, nll_precision="bf16")
    (row,) = reproduce_eth_ucy(**kw)
    assert {"anll", "fnll", "nll_per_step"} <= set(row) and row["nll_agents"] <= 20
    assert "| hotel | 0 |" in results.read_text() and "ANLL" in results.read_text()
    assert (tmp_path / "figures" / "nll_per_step_honest_hotel.json").exists()  # next to the results file
    (again,) = reproduce_eth_ucy(**kw, figures=tmp_path / "elsewhere")  # resumes: nothing retrained
    assert again["ade"] == row["ade"] and again["anll"] == row["anll"]
    curve = json.loads((tmp_path / "elsewhere" / "nll_per_step_honest_hotel.json").read_text())
    assert curve == {"bitrap_np": row["nll_per_step"]}


def test_reproduce_keeps_the_best_of_20_report_when_the_nll_is_interrupted(tmp_path, tiny_overrides, monkeypatch):
    import bitrap.reproduce
    from bitrap.evaluate import nll_of_run
    from bitrap.reproduce import reproduce_eth_ucy

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt  # the session ends while the 2000-sample draws are made

    kw = dict(model="bitrap_np", config="configs/eth_ucy/bitrap_np.yaml", overrides=[*tiny_overrides, "optim.epochs=1"],
              scenes=("hotel",), out=tmp_path / "runs", results=None, progress=False, nll=True, nll_max_agents=20,
              command="bitrap reproduce eth_ucy --nll")
    monkeypatch.setattr(bitrap.reproduce, "nll_of_run", stopped)
    with pytest.raises(KeyboardInterrupt):
        reproduce_eth_ucy(**kw)
    run = tmp_path / "runs/eth_ucy/bitrap_np-honest/seed0/hotel"
    kept = json.loads((run / "test_report.json").read_text())
    assert "anll" not in kept and np.isfinite(kept["ade"]) and kept["commands"] == [kw["command"]]
    assert not list(run.glob(".*.tmp"))
    monkeypatch.setattr(bitrap.reproduce, "nll_of_run", nll_of_run)
    monkeypatch.setattr(bitrap.reproduce, "fit", stopped)  # neither retrained ...
    monkeypatch.setattr(bitrap.reproduce, "evaluate_run", stopped)  # ... nor scored on best-of-20 again
    (row,) = reproduce_eth_ucy(**kw)
    assert row["ade"] == kept["ade"] and row["commands"] == [kw["command"]] and row["nll_agents"] <= 20
    # the NLL scored alone is the one evaluate_run scores with the same seed
    once = evaluate_run(run, "test", samples=20, seed=0, progress=False, nll=True, nll_max_agents=20)
    assert row["anll"] == pytest.approx(once["anll"]) and row["fnll"] == pytest.approx(once["fnll"])
    assert json.loads((run / "test_report.json").read_text())["anll"] == row["anll"]


def test_min_steps_lengthens_short_epochs_and_max_epochs_cancels_it(tmp_path, tiny_overrides, capsys):
    from bitrap.config import OptimConfig
    from bitrap.train import epochs_to_run

    assert epochs_to_run(OptimConfig(epochs=12, min_steps=3000), 109) == 28  # ETH-UCY univ
    assert epochs_to_run(OptimConfig(epochs=12, min_steps=3000), 259) == 12  # zara2: unchanged
    assert epochs_to_run(OptimConfig(epochs=12), 10) == 12
    fit(load_config(None, [*tiny_overrides, "optim.epochs=1"]), tmp_path / "one", progress=False)
    steps_per_epoch = json.loads((tmp_path / "one/metrics.jsonl").read_text())["step"]
    cfg = load_config(None, [*tiny_overrides, "optim.epochs=1", f"optim.min_steps={2 * steps_per_epoch + 1}"])
    fit(cfg, tmp_path / "three", progress=False)
    assert [json.loads(x)["epoch"] for x in (tmp_path / "three/metrics.jsonl").read_text().splitlines()] == [0, 1, 2]
    # --max-epochs means what it says, whatever min_steps the YAML sets
    import yaml

    capsys.readouterr()
    main(["train", "configs/eth_ucy/bitrap_np.yaml", "--max-epochs", "1", "--print-config"])
    optim = yaml.safe_load(capsys.readouterr().out)["optim"]
    assert optim["epochs"] == 1 and optim["min_steps"] == 0


def test_subsampled_nll_footnote_uses_english_ordinals():
    from bitrap.reproduce import _ordinal

    assert [_ordinal(n) for n in (2, 3, 5, 11, 13, 21, 22, 112)] == \
        ["2nd", "3rd", "5th", "11th", "13th", "21st", "22nd", "112th"]


def test_eth_table_keeps_scene_rows_whose_runs_are_gone(tmp_path):
    from bitrap.data.eth_ucy import SCENES
    from bitrap.reproduce import write_table

    def report(scene: str, i: int) -> dict:
        r = {"scene": scene, "seed": 0, "n_agents": 100 + i, "ade": 0.1 + i / 100, "fde": 0.2 + i / 100,
             "constant_velocity": {"ade": 0.5, "fde": 1.0}, "fde_ml": 0.7, "anll": -1.0 - i, "fnll": 2.0,
             "train_seconds": 60.0}
        return {**r, "nll_stride": 5, "nll_agents": 21} if scene == "univ" else r

    reports = [report(s, i) for i, s in enumerate(SCENES)]
    path = tmp_path / "results.md"
    path.write_text("# Results\n\nother text\n")
    write_table(path, "bitrap_gmm", "legacy", [r for r in reports if r["scene"] in ("univ", "zara1")], "cmd a")
    assert "| **average** |" not in path.read_text()  # two scenes: no average yet
    write_table(path, "bitrap_gmm", "legacy", [r for r in reports if r["scene"] not in ("univ", "zara1")], "cmd b")
    text = path.read_text()
    assert "other text" in text and text.count("bitrap_gmm:legacy:start") == 1
    assert [line.split(" | ")[0] for line in text.splitlines() if line.startswith("| ") and " | 0 | 1" in line] == \
        [f"| {s}" for s in SCENES]  # all five, in the usual order
    assert "Command(s): `cmd a`, `cmd b`" in text and "univ every 5th window (21 agents)" in text
    assert "| **average** | 0 | | 0.120 | 0.220 | 0.500 | 1.000 | 0.700 | -3.00 | 2.00 |" in text
    # Regenerating with every report at hand gives the same document as reading rows back.
    write_table(tmp_path / "direct.md", "bitrap_gmm", "legacy", reports, "cmd a`, `cmd b")
    direct = (tmp_path / "direct.md").read_text().split("<!--", 1)[1]
    assert text.split("<!--", 1)[1] == direct


def _put_nll_report(runs: Path, model: str, scene: str, values: list[float], seed: int = 0) -> None:
    """A legacy test report with a per-step NLL curve, where ``bitrap reproduce`` would write it."""
    run = runs / "eth_ucy" / f"{model}-legacy" / f"seed{seed}" / scene
    run.mkdir(parents=True)
    (run / "test_report.json").write_text(json.dumps({"ade": 0.1, "nll_per_step": values}))


def test_nll_figure_keeps_curves_whose_runs_are_gone(tmp_path):
    import shutil

    from bitrap.reproduce import nll_figures

    def put(model: str, values: list[float]) -> None:
        _put_nll_report(tmp_path / "runs", model, "hotel", values)

    figures = tmp_path / "figures"
    put("bitrap_gmm", [-3.0, -2.0, 1.0])
    assert nll_figures(tmp_path / "runs", "legacy", figures) == [figures / "nll_per_step_legacy_hotel.png"]
    shutil.rmtree(tmp_path / "runs")
    put("bitrap_np", [-2.5, -1.0, 2.0])
    nll_figures(tmp_path / "runs", "legacy", figures)
    kept = json.loads((figures / "nll_per_step_legacy_hotel.json").read_text())
    assert kept == {"bitrap_gmm": [-3.0, -2.0, 1.0], "bitrap_np": [-2.5, -1.0, 2.0]}
    assert (figures / "nll_per_step_legacy_hotel.png").stat().st_size > 0
    assert not list(figures.glob("*eth*"))  # no runs of eth: no figure, no sidecar
    (figures / "nll_per_step_legacy_hotel.json").write_text("{not json")
    with pytest.raises(ValueError, match="nll_per_step_legacy_hotel.json: not valid JSON"):
        nll_figures(tmp_path / "runs", "legacy", figures)


def test_nll_figure_falls_back_to_the_lowest_seed(tmp_path):
    from bitrap.reproduce import nll_figures

    def put(model: str, values: list[float], seed: int) -> None:
        _put_nll_report(tmp_path / "runs", model, "zara1", values, seed)

    figures = tmp_path / "figures"
    sidecar = figures / "nll_per_step_legacy_zara1.json"
    put("bitrap_gmm_zdec", [1.0, 2.0], seed=2)
    put("bitrap_gmm_zdec", [-1.0, 0.5], seed=1)
    put("bitrap_np", [0.0, 3.0], seed=0)
    nll_figures(tmp_path / "runs", "legacy", figures)
    assert json.loads(sidecar.read_text()) == {"bitrap_gmm_zdec (seed 1)": [-1.0, 0.5], "bitrap_np": [0.0, 3.0]}
    put("bitrap_gmm_zdec", [-2.0, 0.0], seed=0)  # seed 0 arrives: it replaces the seed-1 line
    nll_figures(tmp_path / "runs", "legacy", figures)
    assert json.loads(sidecar.read_text()) == {"bitrap_gmm_zdec": [-2.0, 0.0], "bitrap_np": [0.0, 3.0]}


def test_eth_table_summarises_seeds_with_mean_and_sample_sd(tmp_path):
    from bitrap.data.eth_ucy import SCENES
    from bitrap.reproduce import write_table

    def report(scene: str, i: int, seed: int) -> dict:
        r = {"scene": scene, "seed": seed, "n_agents": 100, "ade": 0.1 + i / 100 + seed / 500,
             "fde": 0.2 + 2 * seed / 1000, "constant_velocity": {"ade": 0.5, "fde": 1.0}, "train_seconds": 60.0}
        return {**r, "anll": -1.0, "fnll": 2.0 + seed} if seed == 0 or scene == "hotel" else r

    reports = [report(s, i, seed) for seed in (0, 1, 2) for i, s in enumerate(SCENES)]
    reports.append(report("eth", 0, 3))  # a fourth seed on one scene: in eth's row, not in the average
    path = tmp_path / "results.md"
    write_table(path, "bitrap_np", "legacy", reports, "cmd")
    text = path.read_text()
    # eth: ADE and FDE 0.100/0.200 + 0.002 per seed -> mean 0.103/0.203, sd 0.00258.
    assert "| eth | 0,1,2,3 | 0.103 ± 0.003 | 0.203 ± 0.003 | – | – |" in text  # NLL on seed 0 only
    assert "| hotel | 0,1,2 | 0.112 ± 0.002 | 0.202 ± 0.002 | -1.00 ± 0.00 | 3.00 ± 1.00 |" in text
    # The average row: per-seed averages over five scenes (ADE 0.120, 0.122, 0.124) of seeds 0-2 only.
    assert "| **average** | 0,1,2 | 0.122 ± 0.002 | 0.202 ± 0.002 | – | – |" in text
    # Reading the rows back from the document (no runs on disk) gives the same summary.
    before = text
    write_table(path, "bitrap_np", "legacy", reports[:1], "cmd")
    assert path.read_text() == before
    # One seed: no summary.
    write_table(tmp_path / "one.md", "bitrap_np", "legacy", reports[:5], "cmd")
    assert "Over seeds" not in (tmp_path / "one.md").read_text()


def test_seed_summary_takes_a_measure_over_the_seeds_that_have_it(tmp_path):
    from bitrap.data.eth_ucy import SCENES
    from bitrap.reproduce import write_table

    def report(scene: str, seed: int) -> dict:
        r = _eth_report(scene, seed, 0.2)
        return {**r, "anll": 1.0 + seed / 2, "fnll": 3.0} if seed != 1 else r  # NLL on seeds 0 and 2

    path = tmp_path / "results.md"
    write_table(path, "bitrap_np", "honest", [report(s, seed) for seed in (0, 1, 2) for s in SCENES], "cmd")
    text = path.read_text()
    # ANLL 1.0 and 2.0 on seeds 0 and 2: mean 1.5, sd 0.71; seed 1 has none, so it is not in the cell.
    assert "| eth | 0,1,2 | 0.200 ± 0.000 | 0.400 ± 0.000 | 1.50 ± 0.71 (0,2) | 3.00 ± 0.00 (0,2) |" in text
    assert "| **average** | 0,1,2 | 0.200 ± 0.000 | 0.400 ± 0.000 | 1.50 ± 0.71 (0,2) | 3.00 ± 0.00 (0,2) |" in text
    # NLL on one seed only: no spread to give.
    write_table(path, "trap_np", "honest", [report(s, seed) for seed in (0, 1) for s in SCENES], "cmd")
    assert "| eth | 0,1 | 0.200 ± 0.000 | 0.400 ± 0.000 | – | – |" in path.read_text()


def _eth_report(scene: str, seed: int, ade: float) -> dict:
    return {"scene": scene, "seed": seed, "n_agents": 100, "ade": ade, "fde": 2 * ade,
            "constant_velocity": {"ade": 0.5, "fde": 1.0}, "train_seconds": 60.0}


def test_eth_table_rows_read_back_keep_their_unrounded_values(tmp_path, caplog):
    import re

    from bitrap.reproduce import write_table

    # Three seeds whose ADE shows as 0.100 and a fourth at 0.1010: the mean is 0.10055, which the
    # rounded cells would give as 0.10025.
    path = tmp_path / "results.md"
    write_table(path, "bitrap_np", "legacy", [_eth_report("eth", s, 0.1004) for s in (0, 1, 2)], "cmd")
    assert "<!-- bitrap:unrounded {" in path.read_text()
    write_table(path, "bitrap_np", "legacy", [_eth_report("eth", 3, 0.1010)], "cmd")  # seeds 0-2 read back
    assert "| eth | 0,1,2,3 | 0.101 ± 0.000 | 0.201 ± 0.001 |" in path.read_text()
    # A cell edited by hand no longer matches its unrounded value: the cell wins, with a warning.
    text = path.read_text().replace("| eth | 0 | 100 | 0.100 |", "| eth | 0 | 100 | 0.110 |")
    path.write_text(text)
    with caplog.at_level("WARNING", logger="bitrap.reproduce"):
        write_table(path, "bitrap_np", "legacy", [_eth_report("eth", 3, 0.1010)], "cmd")
    assert "eth seed 0: the table's cells differ from its unrounded values" in caplog.text
    assert "| eth | 0,1,2,3 | 0.103 ± 0.005 |" in path.read_text()  # (0.110 + 2 * 0.1004 + 0.1010) / 4
    # A damaged hidden line: every kept row falls back to its cells, with a warning.
    path.write_text(re.sub(r"bitrap:unrounded \{.*\} -->", "bitrap:unrounded {not json} -->", path.read_text()))
    caplog.clear()
    with caplog.at_level("WARNING", logger="bitrap.reproduce"):
        write_table(path, "bitrap_np", "legacy", [_eth_report("eth", 3, 0.1010)], "cmd")
    assert "the bitrap:unrounded line is not" in caplog.text
    assert '<!-- bitrap:unrounded {"eth:3":{"ade":0.101,' in path.read_text()  # seeds 0-2 now rounded


def test_eth_table_keeps_summary_lines_of_an_older_document(tmp_path):
    import re

    from bitrap.reproduce import write_table

    # A document written before the hidden line existed: its hotel summary came from unrounded
    # reports (0.236), which the rounded cells (0.243, 0.229) would give as 0.236 ± 0.010 too, so
    # mark it by hand to see that it is kept, not recomputed.
    path = tmp_path / "results.md"
    reports = [_eth_report(scene, seed, 0.2 + seed / 100) for scene in ("eth", "hotel") for seed in (0, 1)]
    write_table(path, "bitrap_np", "legacy", reports, "cmd")
    text = re.sub(r"\n\n<!-- bitrap:unrounded .*? -->", "", path.read_text())
    text = text.replace("| hotel | 0,1 | 0.205 ± 0.007 |", "| hotel | 0,1 | 0.206 ± 0.007 |")
    text = text.replace("| eth | 0,1 | 0.205 ± 0.007 |", "| eth | 0,1 | 0.206 ± 0.007 |")
    path.write_text(text)
    write_table(path, "bitrap_np", "legacy", [_eth_report("eth", 1, 0.23)], "cmd")  # eth seed 1 on disk
    text = path.read_text()
    assert "| hotel | 0,1 | 0.206 ± 0.007 |" in text  # no seed of hotel on disk: kept as written
    assert "| eth | 0,1 | 0.215 ± 0.021 |" in text  # eth seed 1 on disk: recomputed (0.200, 0.230)
    assert '"eth:1":{"ade":0.23' in text and '"hotel:0"' not in text  # rounded rows are not "unrounded"
    # A table that gains NLL columns recomputes the lines it kept, which lack them.
    write_table(path, "bitrap_np", "legacy", [{**_eth_report("zara1", 0, 0.3), "anll": 1.0, "fnll": 2.0}], "cmd")
    assert "| hotel | 0,1 | 0.205 ± 0.007 | 0.410 ± 0.014 | – | – |" in path.read_text()


def test_val_max_windows_validates_every_epoch_on_the_same_strided_windows(tmp_path, tiny_overrides, monkeypatch):
    import bitrap.train as train_module
    from bitrap.data import load_split

    seen = []
    real = train_module.validate
    monkeypatch.setattr(train_module, "validate", lambda model, w, cfg, dev: seen.append(w) or real(model, w, cfg, dev))
    cfg = load_config(None, [*tiny_overrides, "run.val_max_windows=100"])
    val = load_split(cfg.data, "val", cfg.run.seed)
    stride = -(-len(val) // 100)
    assert stride > 1, len(val)
    fit(cfg, tmp_path / "run", progress=False)
    assert len(seen) == cfg.optim.epochs and all(len(w) == len(val.obs[::stride]) <= 100 for w in seen)
    np.testing.assert_array_equal(seen[0].obs, val.obs[::stride])
    np.testing.assert_array_equal(seen[1].fut, val.fut[::stride])
    assert f"validation windows (every {stride}" in (tmp_path / "run/log.txt").read_text()
    with pytest.raises(ConfigError, match="run.val_max_windows=-1"):
        load_config(None, ["run.val_max_windows=-1"])


def test_table_rows_read_back_feed_the_seed_comparison(tmp_path):
    import importlib.util

    from bitrap.data.eth_ucy import SCENES
    from bitrap.reproduce import read_table_rows, write_table

    path = tmp_path / "results.md"
    full = [_eth_report(s, seed, 0.2 + seed / 1000) for seed in (0, 1, 2) for s in SCENES]
    ablated = [_eth_report(s, seed, 0.2104 + seed / 1000) for seed in (0, 1) for s in SCENES]
    write_table(path, "bitrap_np", "honest", full, "cmd a")
    write_table(path, "trap_np", "honest", ablated, "cmd b")
    rows = read_table_rows(path, "trap_np", "honest")
    assert sorted((r["scene"], r["seed"]) for r in rows) == sorted((s, seed) for seed in (0, 1) for s in SCENES)
    assert rows[0]["ade"] == pytest.approx(0.2104) and "rounded" not in rows[0]  # unrounded, from the hidden line
    with pytest.raises(ValueError, match=r"results\.md: no section <!-- bitrap:eth_ucy:trap_np:legacy:start"):
        read_table_rows(path, "trap_np", "legacy")

    spec = importlib.util.spec_from_file_location("ablation_seeds", Path(__file__).parents[1] / "benchmarks" /
                                                  "ablation_seeds.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    lines = module.compare(read_table_rows(path, "bitrap_np", "honest"), rows)
    # Full: ADE 0.200, 0.201, 0.202 (sd 0.001); ablated 0.2104, 0.2114 (sd 0.000707): gain 0.0099,
    # se = sqrt(0.001² / 3 + 0.000707² / 2) = 0.000764, so 13.0 se; FDE is twice ADE. No NLL rows.
    assert "| eth | ADE | 0,1,2 / 0,1 | 0.201 ± 0.001 | 0.211 ± 0.001 | +0.010 (13.0 se) |" in lines
    assert "| eth | FDE | 0,1,2 / 0,1 | 0.402 ± 0.002 | 0.422 ± 0.001 | +0.020 (13.0 se) |" in lines
    assert lines[-1].startswith("| average | FDE | 0,1,2 / 0,1 |") and not any("NLL" in x for x in lines)
    one_seed = module.compare([r for r in read_table_rows(path, "bitrap_np", "honest") if r["seed"] == 0],
                              [r for r in rows if r["seed"] == 0])
    assert "| hotel | ADE | 0 / 0 | 0.200 | 0.210 | +0.010 |" in one_seed  # no sd, no se


def test_plateau_schedule_cuts_the_rate_after_patience_epochs_and_resumes_exactly(tmp_path, tiny_overrides):
    plateau = [*tiny_overrides, "optim.lr_schedule=plateau", "optim.plateau_patience=0", "optim.lr=0.01"]
    fit(load_config(None, [*plateau, "optim.epochs=7"]), tmp_path / "straight", progress=False)
    rows = [json.loads(x) for x in (tmp_path / "straight/metrics.jsonl").read_text().splitlines()]
    best = float("inf")
    for row, following in zip(rows, rows[1:]):  # the rate each epoch trained with
        improved = row["val_ade"] < best * (1 - 1e-4)  # ReduceLROnPlateau's relative threshold
        best = min(best, row["val_ade"])
        assert following["lr"] == pytest.approx(row["lr"] * (1.0 if improved else 0.2)), rows
    assert rows[0]["lr"] == 0.01 and rows[-1]["lr"] < 0.01, "the tiny run never plateaued: the test tests nothing"
    fit(load_config(None, [*plateau, "optim.epochs=2"]), tmp_path / "cut", progress=False)
    fit(load_config(None, [*plateau, "optim.epochs=7"]), tmp_path / "cut", resume=True, progress=False)
    a = load_file(str(tmp_path / "straight/checkpoints/last.safetensors"))
    b = load_file(str(tmp_path / "cut/checkpoints/last.safetensors"))
    for k in a:
        np.testing.assert_array_equal(a[k].numpy(), b[k].numpy(), err_msg=k)
    state = [json.loads((tmp_path / run / "checkpoints/last.json").read_text())["lr_plateau"]
             for run in ("straight", "cut")]
    assert state[0] == state[1] and state[0]["last_epoch"] == 7  # the schedule's state went through the resume
    with pytest.raises(ConfigError, match="optim.lr_schedule"):
        load_config(None, ["optim.lr_schedule=cosine"])
    with pytest.raises(ConfigError, match="optim.plateau_on"):
        load_config(None, ["optim.plateau_on=val_ade"])


def test_plateau_on_val_loss_steps_on_the_unweighted_validation_loss(tmp_path, tiny_overrides, monkeypatch):
    import torch

    import bitrap.train as train_module
    from bitrap.data import load_split
    from bitrap.models import build_model

    # The schedule follows the validation loss, whatever the validation ADE does: scripted losses
    # (improve, improve, worse, improve, level, improve) give cuts after epochs 2 and 4 only.
    scripted = iter([3.0, 2.0, 2.5, 1.0, 1.0, 0.5])
    monkeypatch.setattr(train_module, "validation_loss", lambda *args, **kwargs: next(scripted))
    overrides = [*tiny_overrides, "optim.lr_schedule=plateau", "optim.plateau_on=val_loss",
                 "optim.plateau_patience=0", "optim.lr=0.01", "optim.epochs=6"]
    fit(load_config(None, overrides), tmp_path / "run", progress=False)
    rows = [json.loads(x) for x in (tmp_path / "run/metrics.jsonl").read_text().splitlines()]
    assert [r["val_loss"] for r in rows] == [3.0, 2.0, 2.5, 1.0, 1.0, 0.5]
    assert [r["lr"] for r in rows] == pytest.approx([0.01, 0.01, 0.01, 0.002, 0.002, 0.0004])
    monkeypatch.undo()

    # The value: goal + path + KL of model.loss on the validation windows, unweighted, in eval mode.
    cfg = load_config(None, overrides)
    val = load_split(cfg.data, "val", cfg.run.seed)
    assert len(val) <= 512  # one batch of validation_loss
    model = build_model(cfg.model, cfg.data.t_fut, dt=val.dt)
    step = 2000  # the KL weight is near its maximum: a weighted sum would differ
    torch.manual_seed(12345)
    model.eval()
    with torch.no_grad():
        terms = model.loss(val.batch(np.arange(len(val)), torch.device("cpu")), step, cfg.optim)
    expected = float(terms["goal"] + terms["traj"] + terms["kl"])
    assert float(terms["loss"]) != pytest.approx(expected)
    model.train()  # validation_loss switches to eval mode itself
    before = torch.get_rng_state()
    assert train_module.validation_loss(model, val, cfg, torch.device("cpu"), step) == pytest.approx(expected, rel=1e-5)
    assert torch.equal(torch.get_rng_state(), before)  # the training noise is not disturbed

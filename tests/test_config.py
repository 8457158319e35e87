import re
from pathlib import Path

import pytest
import yaml

from bitrap.config import Config, ConfigError, load_config


def test_defaults_yaml_and_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("data:\n  scene: zara1\noptim:\n  lr: 2.0e-3\n")
    cfg = load_config(p, ["optim.lr=5e-4", "model.mlp=[64, 32]", "data.root=/data"])
    assert cfg.data.scene == "zara1" and cfg.optim.lr == 5e-4 and cfg.model.mlp == (64, 32)
    assert Config.from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()


def test_all_errors_reported_together(tmp_path):
    with pytest.raises(ConfigError) as e:
        load_config(None, ["optim.lr=abc", "data.nope=1", "optim.epochs=2.5"])
    msg = str(e.value)
    assert "optim.lr='abc': expected float" in msg and "data.nope" in msg and "optim.epochs=2.5" in msg


def test_value_checks_and_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="data.protocol='leaky'"):
        load_config(None, ["data.protocol=leaky"])
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("data: [1, 2\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="expected key=value"):
        load_config(None, ["optim.lr"])


CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").rglob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[f"{p.parent.name}/{p.name}" for p in CONFIGS])
def test_every_shipped_config_loads(path):
    """Each YAML under configs/ names only known keys with valid values, and round-trips."""
    cfg = load_config(path)
    assert Config.from_dict(cfg.to_dict()).to_dict() == cfg.to_dict()


@pytest.mark.parametrize("override", [
    "data.source=kitti", "data.min_history=0", "data.min_history=9", "model.variant=bitrap_vae",
    "model.best_of_many=both", "model.select_precision=fp16", "run.precision=fp16", "run.select_metric=nll",
    "optim.batch_size=0", "model.k_train=0", "model.gmm_sample=mean", "model.mi_on=both",
    "model.encoder_dropout=1.0", "distill.samples=0", "distill.weight=-0.5",
    "model.forward_z=true", "model.logit_center=true", "model.test_logit_clip=false",
    "data.t_obs=1", "data.t_fut=0", "data.dt=0.0", "data.frame_step=0", "model.hidden=0", "model.components=0",
    "model.latent=-1", "optim.lr=0.0", "optim.epochs=0", "run.eval_samples=0", "run.device=gpu", "run.max_steps=-1",
    "run.checkpoint_minutes=-1.5", "model.recognition_frame=absolute", "model.recognition_init=h0",
    "model.goal_frame=scene", "model.goal_head=conv", "model.goal_embed=none",
])
def test_each_out_of_range_value_is_named(override):
    """Every check of Config.validate names its field and the value given (variant bitrap_np by default)."""
    key, raw = override.split("=")
    value = re.escape(repr(yaml.safe_load(raw)))
    with pytest.raises(ConfigError, match=rf"{re.escape(key)}={value}: expected"):
        load_config(None, [override])


def test_scene_frame_options_need_a_source_with_a_scene_origin():
    with pytest.raises(ConfigError, match=r"data.source='simulator': expected eth_ucy for model.recognition_frame"):
        load_config(None, ["data.source=simulator", "model.recognition_frame=scene"])
    cfg = load_config(None, ["model.variant=bitrap_gmm", "model.goal_frame=scene", "model.recognition_init=state"])
    assert cfg.model.goal_frame == "scene" and cfg.model.recognition_init == "state"


def test_linear_goal_head_is_for_the_gmm_only():
    with pytest.raises(ConfigError, match=r"model.goal_head='linear': expected mlp for model.variant='bitrap_np'"):
        load_config(None, ["model.goal_head=linear"])
    assert load_config(None, ["model.variant=bitrap_gmm", "model.goal_head=linear"]).model.goal_head == "linear"
    with pytest.raises(ConfigError, match=r"model.goal_embed='separate': expected shared for model.variant='trap_np'"):
        load_config(None, ["model.variant=trap_np", "model.goal_embed=separate"])


def test_wrong_shapes_of_config_are_named(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("data: 5\n")
    with pytest.raises(ConfigError, match=r"data \(.*c.yaml\): expected a mapping, got 5"):
        load_config(p)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="<top>.*expected a mapping"):
        load_config(p)
    with pytest.raises(ConfigError, match="<top>.*expected a mapping"):  # also with overrides on top
        load_config(p, ["optim.lr=0.1"])


def test_unparsable_override_and_non_utf8_file_are_named(tmp_path):
    with pytest.raises(ConfigError, match=r"--set 'model.mlp=\[32,': the value is not valid YAML"):
        load_config(None, ["model.mlp=[32,"])
    p = tmp_path / "latin1.yaml"
    p.write_bytes("# caf\xe9\ndata: {}\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1\.yaml: not a UTF-8 text file"):
        load_config(p)


def test_unknown_or_absent_device_is_a_value_error():
    import torch

    from bitrap.device import resolve_device

    with pytest.raises(ValueError, match="--device 'gpu': expected auto, cpu, cuda or cuda:N"):
        resolve_device("gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="--device cuda: CUDA is not available"):
            resolve_device("cuda")
    assert resolve_device("cpu").type == "cpu"
    with pytest.raises(ConfigError, match="model.mlp=5: expected a list"):
        load_config(None, ["model.mlp=5"])
    with pytest.raises(ConfigError, match="lr is not a section"):
        load_config(None, ["optim.lr=1", "optim.lr.x=2"])

from pathlib import Path

import pytest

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

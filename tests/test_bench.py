"""bitrap bench: sections are measured independently and merged into one document."""

import json

import pytest

from bitrap.bench import run_bench


def test_sections_merge_into_the_existing_figures(tmp_path):
    out = tmp_path / "bench.md"
    out.with_suffix(".json").write_text(json.dumps({"machine": {}, "train_step_ms": {"bitrap_np_goal_fp32": 91.0}}))
    res = run_bench(out, threads=1, repeats=2, sections=("online",))
    assert res["train_step_ms"] == {"bitrap_np_goal_fp32": 91.0}  # kept from the earlier run
    assert res["online_update_ms"] > 0 and res["online_update_ms_bf16"] > 0 and "online" in res["measured"]
    text = out.read_text()
    assert "| fp32 | 91 |" in text and "OnlinePredictor update" in text
    assert json.loads(out.with_suffix(".json").read_text()) == res


def test_unknown_section_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="unknown bench section"):
        run_bench(tmp_path / "b.md", sections=("gpu",))

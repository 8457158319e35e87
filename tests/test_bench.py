"""bitrap bench: sections are measured independently and merged into one document."""

import json

import pytest

from bitrap.bench import read_notes, run_bench


def test_sections_merge_into_the_existing_figures(tmp_path, monkeypatch):
    import bitrap.bench

    # One of the six online timings is measured for real (the small model in fp32); the others,
    # emulated bf16 and the paper width among them, would only make the test slow.
    real = bitrap.bench.online_update_ms
    monkeypatch.setattr(bitrap.bench, "online_update_ms", lambda threads, repeats, **kw: (
        real(threads, repeats, **kw) if (kw.get("hidden"), kw.get("precision")) == (32, "fp32") else 7.0))
    out = tmp_path / "bench.md"
    out.with_suffix(".json").write_text(json.dumps({"machine": {}, "train_step_ms": {"bitrap_np_goal_fp32": 91.0}}))
    res = run_bench(out, threads=1, repeats=2, sections=("online",))
    assert res["online_ms"]["32_fp32"] != 7.0
    assert res["train_step_ms"] == {"bitrap_np_goal_fp32": 91.0}  # kept from the earlier run
    assert set(res["online_ms"]) == {f"{h}_{p}" for h in (256, 64, 32) for p in ("fp32", "bf16")}
    assert "online" in res["measured"]
    assert all(ms > 0 for ms in res["online_ms"].values())
    text = out.read_text()
    assert "| fp32 | 91 |" in text and "OnlinePredictor update" in text and "| 32 | `eth-ucy-np-small` | bf16 |" in text
    assert f"--out {out} --sections online`" in text  # the command names only what was measured
    assert json.loads(out.with_suffix(".json").read_text()) == res


def test_hand_written_notes_survive_a_rerun(tmp_path, monkeypatch):
    # This test is about the document, not the timing (measured for real in the test above).
    monkeypatch.setattr("bitrap.bench.online_update_ms", lambda threads, repeats, **kw: 12.5)
    out = tmp_path / "bench.md"
    old = {"machine": {"cpu": "x", "threads": 1, "torch": "t", "python": "p"}, "online_update_ms": 50.0,
           "kde_univ": {"agents": 10, "samples": 2000, "steps": 12, "seconds": 3.0}}
    out.with_suffix(".json").write_text(json.dumps(old))
    out.write_text("# Benchmarks\n\n<!-- bitrap:bench:note:kde -->\nWhy the KDE takes 3 s.\n"
                   "<!-- bitrap:bench:note:end -->\n")
    res = run_bench(out, threads=1, repeats=2, sections=("online",))
    text = out.read_text()
    assert "Why the KDE takes 3 s." in text and text.index("KDE-NLL metric") < text.index("Why the KDE")
    assert res["online_ms"]["256_fp32"] == 12.5 and "online_update_ms" not in res  # old layout converted


def test_unclosed_note_is_an_error():
    with pytest.raises(ValueError, match="no closing"):
        read_notes("<!-- bitrap:bench:note:kde -->\nopen note")


def test_unknown_section_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="unknown bench section"):
        run_bench(tmp_path / "b.md", sections=("gpu",))

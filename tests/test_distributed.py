"""Two-process CPU training with torchrun (gloo): both ranks must end with identical weights."""

import json
import os
import shutil
import signal
import subprocess
import sys

import pytest

from bitrap.evaluate import evaluate_run


def test_torchrun_two_processes_identical_weights(tmp_path, tiny_overrides):
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable), "torchrun")
    if not os.path.exists(torchrun):
        pytest.skip("torchrun not found next to the Python executable")
    out = tmp_path / "ddp"
    # --standalone picks a free rendezvous port: a fixed one may still be held by an earlier run.
    cmd = [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "bitrap", "train",
           "configs/eth_ucy/bitrap_np.yaml", "--out", str(out), "--no-progress"]
    for o in tiny_overrides:
        cmd += ["--set", o]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # Own process group, so that a timeout takes the worker ranks down with torchrun.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=os.path.dirname(os.path.dirname(__file__)), start_new_session=True)
    try:
        _, stderr = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, stderr = proc.communicate()
        pytest.fail(f"torchrun did not finish in 300 s; its stderr ends:\n{stderr[-2000:]}")
    assert proc.returncode == 0, stderr[-2000:]
    meta = json.loads((out / "checkpoints" / "last.json").read_text())
    assert meta["world_size"] == 2
    a, b = meta["rank_checksums"]
    assert a == b  # gradients averaged every step: the two replicas never drift apart
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2  # written once (rank 0), one line per epoch
    assert evaluate_run(out, "test", samples=3, progress=False)["n_agents"] > 0  # a normal checkpoint

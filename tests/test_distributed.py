"""Two-process CPU training with torchrun (gloo): both ranks must end with identical weights."""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bitrap.evaluate import evaluate_run


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid``, read from /proc (torchrun starts each rank in its own session)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended while we looked
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            found.append(c)
            todo.append(c)
    return found


def _kill_tree(pid: int) -> None:
    for p in [*_descendants(pid), pid]:
        for kill in (os.killpg, os.kill):
            try:
                kill(p, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def test_torchrun_two_processes_identical_weights(tmp_path, tiny_overrides):
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable), "torchrun")
    if not os.path.exists(torchrun):
        pytest.skip("torchrun not found next to the Python executable")
    out = tmp_path / "ddp"
    # --standalone picks a free rendezvous port; --local-addr keeps the ranks off the machine's host
    # name, which on some CI sandboxes does not resolve and leaves the ranks retrying for half an hour.
    cmd = [torchrun, "--standalone", "--local-addr", "127.0.0.1", "--nproc_per_node", "2", "-m", "bitrap",
           "train", "configs/eth_ucy/bitrap_np.yaml", "--out", str(out), "--no-progress"]
    for o in tiny_overrides:
        cmd += ["--set", o]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if os.path.exists("/sys/class/net/lo"):  # gloo on the loopback device, whatever the host name says
        env["GLOO_SOCKET_IFNAME"] = "lo"
    log = tmp_path / "torchrun.log"
    # Output to a file, not a pipe: a rank that outlives torchrun cannot then block the test on the pipe.
    with open(log, "w") as sink:
        proc = subprocess.Popen(cmd, stdout=sink, stderr=subprocess.STDOUT, text=True, env=env,
                                cwd=os.path.dirname(os.path.dirname(__file__)), start_new_session=True)
        try:
            proc.wait(timeout=300)
        except subprocess.TimeoutExpired:
            _kill_tree(proc.pid)
            proc.wait()
            pytest.fail(f"torchrun did not finish in 300 s; its output ends:\n{log.read_text()[-2000:]}")
    assert proc.returncode == 0, log.read_text()[-2000:]
    meta = json.loads((out / "checkpoints" / "last.json").read_text())
    assert meta["world_size"] == 2
    a, b = meta["rank_checksums"]
    assert a == b  # gradients averaged every step: the two replicas never drift apart
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2  # written once (rank 0), one line per epoch
    assert evaluate_run(out, "test", samples=3, progress=False)["n_agents"] > 0  # a normal checkpoint


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def test_kill_tree_reaches_processes_in_other_sessions():
    """The timeout path above must take down ranks that torchrun started with their own session."""
    code = ("import subprocess, sys, time; "
            "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(600)'], start_new_session=True); "
            "time.sleep(600)")
    parent = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        for _ in range(100):  # wait for the grandchild to exist
            kids = _descendants(parent.pid)
            if kids:
                break
            subprocess.run(["sleep", "0.05"])
        assert kids, "the child process never started"
        _kill_tree(parent.pid)
        parent.wait(timeout=10)
        for _ in range(100):
            if not any(_alive(k) for k in kids):
                break
            subprocess.run(["sleep", "0.05"])
        else:
            pytest.fail(f"processes {kids} survived the kill")
    finally:
        _kill_tree(parent.pid)

"""Two-process CPU training (gloo), as torchrun runs it: both ranks must end with identical weights."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bitrap.evaluate import evaluate_run

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _check_ddp_run(out: Path) -> None:
    meta = json.loads((out / "checkpoints" / "last.json").read_text())
    assert meta["world_size"] == 2
    a, b = meta["rank_checksums"]
    assert a == b  # gradients averaged every step: the two replicas never drift apart
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2  # written once (rank 0), one line per epoch
    assert evaluate_run(out, "test", samples=3, progress=False)["n_agents"] > 0  # a normal checkpoint


def _train_cmd(out: Path, overrides: list[str]) -> list[str]:
    cmd = ["-m", "bitrap", "train", "configs/eth_ucy/bitrap_np.yaml", "--out", str(out), "--no-progress"]
    for o in overrides:
        cmd += ["--set", o]
    return cmd


def _env() -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if os.path.exists("/sys/class/net/lo"):  # gloo on the loopback device, whatever the host name says
        env["GLOO_SOCKET_IFNAME"] = "lo"
    return env


def test_two_ranks_identical_weights(tmp_path, tiny_overrides):
    """Two ranks started by hand with the environment torchrun gives them (env:// rendezvous on
    127.0.0.1): no elastic agent, so nothing here depends on the machine's host name."""
    out = tmp_path / "ddp"
    port = str(_free_port())
    procs, logs = [], []
    for rank in range(2):
        env = {**_env(), "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": port, "WORLD_SIZE": "2",
               "RANK": str(rank), "LOCAL_RANK": str(rank)}
        logs.append(tmp_path / f"rank{rank}.log")
        with open(logs[-1], "w") as sink:  # a file, not a pipe: nothing can block on a full pipe
            procs.append(subprocess.Popen([sys.executable, *_train_cmd(out, tiny_overrides)], stdout=sink,
                                          stderr=subprocess.STDOUT, env=env, cwd=REPO, start_new_session=True))
    deadline = time.monotonic() + 300
    try:  # poll both: a rank that fails leaves the other waiting in a collective, so stop at once
        while any(p.poll() is None for p in procs) and not any(p.returncode for p in procs):
            if time.monotonic() > deadline:
                pytest.fail("the two ranks did not finish in 300 s; rank 0's output ends:\n"
                            + logs[0].read_text()[-2000:])
            time.sleep(0.2)
    finally:
        for p in procs:
            if p.poll() is None:
                _kill_tree(p.pid)
                p.wait()
    for p, log in zip(procs, logs):
        assert p.returncode == 0, log.read_text()[-2000:]
    _check_ddp_run(out)


@pytest.mark.slow
def test_torchrun_two_processes_identical_weights(tmp_path, tiny_overrides):
    """The README's torchrun command itself. Slow-marked: torchrun's agent looks up the host name
    (for its event log, and for the rendezvous without --local-addr), which on some CI sandboxes
    costs minutes."""
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable), "torchrun")
    if not os.path.exists(torchrun):
        pytest.skip("torchrun not found next to the Python executable")
    out = tmp_path / "ddp"
    cmd = [torchrun, "--standalone", "--local-addr", "127.0.0.1", "--nproc_per_node", "2",
           *_train_cmd(out, tiny_overrides)[1:]]
    log = tmp_path / "torchrun.log"
    with open(log, "w") as sink:
        proc = subprocess.Popen(cmd, stdout=sink, stderr=subprocess.STDOUT, env=_env(), cwd=REPO,
                                start_new_session=True)
        try:
            proc.wait(timeout=300)
        except subprocess.TimeoutExpired:
            _kill_tree(proc.pid)  # the ranks run in sessions of their own: kill them one by one
            proc.wait()
            pytest.fail(f"torchrun did not finish in 300 s; its output ends:\n{log.read_text()[-2000:]}")
    assert proc.returncode == 0, log.read_text()[-2000:]
    _check_ddp_run(out)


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
            time.sleep(0.05)
        assert kids, "the child process never started"
        _kill_tree(parent.pid)
        parent.wait(timeout=10)
        for _ in range(100):
            if not any(_alive(k) for k in kids):
                break
            time.sleep(0.05)
        else:
            pytest.fail(f"processes {kids} survived the kill")
    finally:
        if parent.poll() is None:  # only while unreaped: a reaped pid may already name another process
            _kill_tree(parent.pid)

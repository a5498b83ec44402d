"""Start local processes as torchrun does (WORLD_SIZE, RANK, LOCAL_RANK and the env:// rendezvous on
localhost), for the data-parallel tests."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(code: str, world: int = 2, timeout_s: float = 240, may_fail: bool = False) -> list[int]:
    """Run `python -c code` as ranks 0..world-1; return their exit codes. When a rank fails the others
    are stopped, as torchrun stops the remaining workers. Unless `may_fail`, a non-zero exit code is an
    AssertionError showing the ranks' output."""
    env = {**os.environ, "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(free_port()), "WORLD_SIZE": str(world),
           "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests"),
                                                                 os.environ.get("PYTHONPATH", "")])}
    logs = [tempfile.TemporaryFile() for _ in range(world)]   # not pipes: a full pipe would block a rank
    procs = [subprocess.Popen([sys.executable, "-c", code], env={**env, "RANK": str(r), "LOCAL_RANK": str(r)},
                              stdout=logs[r], stderr=subprocess.STDOUT) for r in range(world)]
    deadline = time.monotonic() + timeout_s
    try:
        while any(p.poll() is None for p in procs):
            if time.monotonic() > deadline:
                raise AssertionError("data-parallel run did not finish in time")
            if any(p.poll() not in (None, 0) for p in procs):   # a rank failed: stop the others
                time.sleep(2.0)
                for p in procs:
                    if p.poll() is None:
                        p.send_signal(signal.SIGKILL)
            time.sleep(0.2)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    codes = [p.wait() for p in procs]
    output = []
    for f in logs:
        f.seek(0)
        output.append(f.read().decode(errors="replace")[-3000:])
        f.close()
    if not may_fail and any(codes):
        raise AssertionError(f"ranks exited with {codes}:\n" + "\n".join(output))
    return codes

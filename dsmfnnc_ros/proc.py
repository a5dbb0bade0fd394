"""Stopping child processes the way a terminal's Ctrl-C does (used by the tests, the demo and bench)."""
from __future__ import annotations

import signal
import subprocess
from typing import Iterable


def stop_processes(procs: Iterable[subprocess.Popen], sig: int = signal.SIGINT,
                   timeout_s: float = 10.0) -> list[bool]:
    """
    Send ``sig`` to every process still running, then wait, then kill.

    Wait up to ``timeout_s`` for each; kill the ones that did not exit.  Returns, per process, whether it exited by
    itself.
    """
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    exited = []
    for p in procs:
        try:
            p.wait(timeout_s)
            exited.append(True)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
            exited.append(False)
    return exited

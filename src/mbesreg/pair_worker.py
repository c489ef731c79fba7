"""The worker process of one job's pairs, seen from the job: start it, send it a pair, wait
at most the pair's timeout, kill it on a timeout and start a fresh one for the next pair.

:class:`PairWorker` runs :mod:`mbesreg._worker` in a separate interpreter (its thread
count set before any library is imported); :mod:`mbesreg.predict` (a method's
registrations) and :mod:`mbesreg.descriptors` (a model's descriptors) run their pairs
through it, and :func:`failure_status` names what a pair that did not return became.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from pathlib import Path

from .pairs import open_pairs

__all__ = ["PairWorker", "failure_status", "pair_tasks"]

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _fd_or_none(stream):
    try:
        stream.flush()
        return stream.fileno()
    except (AttributeError, OSError, ValueError):
        return None


class _Worker:
    """A worker interpreter (see :mod:`mbesreg._worker`) and its connection."""

    def __init__(self, adapter, target, model_from, params, threads, model_path, device,
                 timeout_s, import_root=None):  # fmt: skip
        parent_sock, child_sock = socket.socketpair()
        env = dict(os.environ)
        for k in _THREAD_VARS:
            env[k] = str(threads)
        src_dir = str(Path(__file__).resolve().parents[1])
        paths = [src_dir, import_root, env.get("PYTHONPATH")]
        env["PYTHONPATH"] = os.pathsep.join(p for p in paths if p)
        fd = child_sock.fileno()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mbesreg._worker", str(fd)],
            pass_fds=[fd],
            env=env,
            stdin=subprocess.DEVNULL,
            # the worker's messages go where ours go (the job's log under Snakemake)
            stdout=_fd_or_none(sys.stdout),
            stderr=_fd_or_none(sys.stderr),
        )
        child_sock.close()
        self.parent = Connection(parent_sock.detach())
        self.parent.send(
            (target, model_from, params, threads, str(model_path) if model_path else None, device)
        )
        # importing Open3D / torch and loading a model take a while: allow a generous start
        if not self.parent.poll(max(120.0, timeout_s)):
            self.kill()
            raise RuntimeError(f"the {adapter} worker did not start")
        try:
            kind, msg = self.parent.recv()
        except EOFError as e:
            code = self.proc.wait(10)
            raise RuntimeError(f"the {adapter} worker died at start (exit code {code})") from e
        if kind == "fatal":
            self.kill()
            raise RuntimeError(f"cannot start method adapter {adapter!r}: {msg}")

    @property
    def exitcode(self):
        """The worker's exit code, waiting briefly for a dying worker to be reaped."""
        try:
            return self.proc.wait(5)
        except subprocess.TimeoutExpired:
            return None

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        self.parent.close()

    def stop(self):
        try:
            self.parent.send(None)
        except (BrokenPipeError, OSError):
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self.parent.close()


def pair_tasks(blocks) -> list[tuple]:
    """``(pairs data, row, pair_id)`` of every row of ``blocks`` (``(pairs_path,
    clouds_path, start, stop)``, rows ``start:stop`` of each pairs folder's table, in order)."""
    opened = [(open_pairs(p, c), int(a), int(b)) for p, c, a, b in blocks]
    return [(data, j, str(data.table["pair_id"].iloc[j])) for data, a, b in opened
            for j in range(a, b)]  # fmt: skip


class PairWorker:
    """The worker process of one job's pairs (see :class:`_Worker`): started at the first
    :meth:`run`, started afresh after a timeout or a crash, stopped when the ``with`` block
    ends. The arguments are :class:`_Worker`'s."""

    def __init__(self, *args):
        self._args = args
        self._worker: _Worker | None = None

    def run(self, task: tuple, timeout_s: float) -> tuple[str, object, float]:
        """Send one pair's task and wait at most ``timeout_s``: ``(kind, payload,
        seconds)``, ``kind`` the worker's answer (``"ok"``: payload ``(result,
        runtime_s)``; ``"error"``: ``(message, traceback)``) or ``"timeout"`` (the worker
        is killed) or ``"died"`` (payload: its exit code); ``seconds`` as the parent
        measured them."""
        if self._worker is None:
            self._worker = _Worker(*self._args)
        worker = self._worker
        worker.parent.send(task)
        t0 = time.perf_counter()
        if not worker.parent.poll(max(float(timeout_s), 0.0)):
            worker.kill()
            self._worker = None
            return "timeout", None, time.perf_counter() - t0
        try:
            kind, payload = worker.parent.recv()
        except (EOFError, OSError):
            code = worker.exitcode
            worker.kill()
            self._worker = None
            return "died", code, time.perf_counter() - t0
        return kind, payload, time.perf_counter() - t0

    def __enter__(self) -> PairWorker:
        return self

    def __exit__(self, *exc) -> None:
        if self._worker is not None:
            self._worker.stop()
            self._worker = None


def failure_status(kind: str, payload) -> str:
    """The ``status`` of a pair whose :meth:`PairWorker.run` did not return ``"ok"``."""
    if kind == "timeout":
        return "timeout"
    if kind == "died":
        return f"error: worker died (exit code {payload})"
    return f"error: {payload[0]}"

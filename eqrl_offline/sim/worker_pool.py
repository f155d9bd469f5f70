"""The worker processes of the local pools (``eqrl eval --workers N``, ``eqrl train-online --workers N``): started,
watched and ended in one way.

Each worker talks to the main process over its own pipe, whose child end the main process closes once the worker has
started. A worker that dies (killed, out of memory, a crash in native code) therefore gives end-of-file on its pipe,
even in the middle of a message, and the main process, which waits on every pipe and every process sentinel at once,
never blocks on it. A dead worker is an environment fault: :class:`~eqrl_offline.errors.EqrlFault` naming the worker,
its pid and how it died (``killed by SIGKILL``, ``exited with code 1``). :meth:`WorkerPool.close` ends every worker
still running (SIGTERM, then SIGKILL) and reaps it, on success, on a fault and on Ctrl-C / SIGTERM of the main process
(``eqrl_cli/common.py`` turns SIGTERM into an exception, so the pool's ``finally`` runs) alike: no worker is left behind.
A worker whose main process is gone ends too: its next send or receive on the pipe fails.

Messages are plain pickles (:class:`Plain`), not multiprocessing's: that pickler (with torch's reductions, which
``import torch`` registers) would pass a tensor as a shared-memory file descriptor through the main process's
resource-sharer thread, whose handshake with a worker killed meanwhile ends in a traceback on the main process's
stderr (and a segment left in /dev/shm). A plain pickle carries the tensor's bytes: the same values, nothing shared.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import signal
import time
from collections.abc import Callable
from multiprocessing.connection import wait

from eqrl_offline.errors import EqrlError, EqrlFault, fault_from_oserror


def how_it_ended(exitcode: int | None) -> str:
    """A process's exit as words: ``killed by SIGKILL``, ``exited with code 1``."""
    if exitcode is None:
        return "closed its pipe but is still running"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    if exitcode == 0:
        return "exited before it finished its work"
    return f"exited with code {exitcode}"


def report_error(e: BaseException):
    """What a worker sends for an exception of its own: our errors as they are (they pickle), an OS error as a fault,
    anything else as its type and message."""
    if isinstance(e, EqrlError):
        return e
    if isinstance(e, OSError):
        return fault_from_oserror(e, "a worker's rollout")
    if isinstance(e, MemoryError):
        return EqrlFault("worker", "out of memory")
    return f"{type(e).__name__}: {e}"


class Plain:
    """A connection whose messages are plain pickles (see the module's note)."""

    def __init__(self, conn):
        self.conn = conn

    def send(self, obj) -> None:
        self.conn.send_bytes(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))

    def recv(self):
        return pickle.loads(self.conn.recv_bytes())

    def poll(self, timeout: float = 0.0) -> bool:
        return self.conn.poll(timeout)

    def fileno(self) -> int:
        return self.conn.fileno()

    def close(self) -> None:
        self.conn.close()


def _entry(target: Callable, args: tuple, conn) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process handles Ctrl-C and ends the workers
    conn = Plain(conn)
    try:
        target(*args, conn)
    except (BrokenPipeError, EOFError, ConnectionResetError):
        pass  # the main process is gone or closed the pipe: nothing to report to
    finally:
        conn.close()


class WorkerPool:
    """``len(args)`` processes running ``target(*args[i], conn)``; ``what`` names them in messages ("eval worker")."""

    def __init__(self, target: Callable, args: list[tuple], what: str, duplex: bool = False):
        """``duplex``: the main process sends requests and each gets one reply (train-online's waves); otherwise the
        workers only send, and the caller says when one has sent its last message (:meth:`finished`)."""
        self.what, self.duplex = what, duplex
        self.conns, self.procs = [], []
        self.busy = set(range(len(args)))  # working (not waiting for a request): ended at once by close()
        ctx = mp.get_context("spawn")
        try:
            for a in args:
                if duplex:
                    mine, theirs = ctx.Pipe(duplex=True)
                else:
                    mine, theirs = ctx.Pipe(duplex=False)  # (reader, writer): the worker only sends
                p = ctx.Process(target=_entry, args=(target, a, theirs), daemon=True)
                self.conns.append(Plain(mine))
                self.procs.append(p)
                p.start()
                theirs.close()  # the worker holds the only writing end: its death is end-of-file here
        except BaseException:
            self.close()
            raise

    def __len__(self) -> int:
        return len(self.procs)

    def fault(self, i: int, hint: str = "") -> EqrlFault:
        """Worker ``i`` is gone: a fault naming it, its pid and its exit (reaped first, so the exit is known)."""
        p = self.procs[i]
        p.join(timeout=5)
        return EqrlFault(f"{self.what} {i + 1} of {len(self)} (pid {p.pid})",
                         f"died ({how_it_ended(p.exitcode)}); the other workers are ended{hint}")

    def finished(self, i: int) -> None:
        """Worker ``i`` sent its last message (a one-way pool)."""
        self.busy.discard(i)

    def send(self, i: int, msg, hint: str = "") -> None:
        self.busy.add(i)
        try:
            self.conns[i].send(msg)
        except (BrokenPipeError, ConnectionResetError, EOFError):
            raise self.fault(i, hint) from None

    def recv(self, i: int, hint: str = ""):
        """Worker ``i``'s next message; a fault if it died first."""
        return self.recv_any([i], hint)[1]

    def recv_any(self, among: list[int], hint: str = ""):
        """``(i, message)``: the next message of any worker in ``among``; a fault as soon as one of them died."""
        conns = {self.conns[i].conn: i for i in among}
        sentinels = {self.procs[i].sentinel: i for i in among}
        while True:
            ready = wait([*conns, *sentinels])
            for r in ready:
                if r in conns:
                    try:
                        msg = self.conns[conns[r]].recv()
                    except (EOFError, ConnectionResetError, OSError, pickle.UnpicklingError):
                        raise self.fault(conns[r], hint) from None
                    if self.duplex:
                        self.busy.discard(conns[r])  # its reply: it waits for the next request
                    return conns[r], msg
            for r in ready:  # a process gone with nothing left in its pipe (an end-of-file would have shown above)
                i = sentinels[r]
                if not self.conns[i].poll():
                    raise self.fault(i, hint)

    def close(self, grace_s: float = 5.0) -> None:
        """End every worker: one waiting for a request is asked to stop (``None``) and given up to ``grace_s``; one
        still working (a fault elsewhere, Ctrl-C, SIGTERM), or still running after that, gets SIGTERM, then SIGKILL if
        it outlives that too; all are reaped."""
        started = [(i, p) for i, p in enumerate(self.procs) if p.pid is not None]
        for i, p in started:
            if i in self.busy:
                p.terminate()
            elif self.duplex:
                try:
                    self.conns[i].send(None)
                except (BrokenPipeError, ConnectionResetError, OSError):
                    pass
        deadline = time.monotonic() + grace_s
        for _, p in started:
            p.join(timeout=max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.terminate()
        deadline = time.monotonic() + 5.0
        for _, p in started:
            p.join(timeout=max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
        for c in self.conns:
            c.close()

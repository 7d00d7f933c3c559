"""SIGINT / SIGTERM during a run: stop at the next chunk boundary, or at once if asked twice.

A chunk is one long XLA call; Python runs a signal handler only when the main thread is
back in the interpreter, i.e. after the chunk. So the C-level handler's wakeup byte is
also read by a watcher thread: it says at once that the run will stop after this chunk,
and on a second signal ends the process there (``os._exit``: the last checkpoint stays
the newest, a checkpoint being written is left as a temporary folder the next resume
removes). Exit codes follow the shell's convention: 128 + the signal (130, 143).

A loop of runs (``goaljax.sweep``) handles the signals itself between runs and records a
stop asked for there in ``PENDING``; a run that starts while one is pending takes it as
its first signal (it stops after its first chunk, with a checkpoint), so a signal that
lands while a run is still starting up is not lost.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)
PENDING = {"signum": None}  # a stop a loop of runs was asked for between runs (goaljax.sweep)


def exit_code(signum: int) -> int:
    return 128 + int(signum)


class StopRequests:
    """While active (``with StopRequests(...) as stop``), ``stop.signum`` is the first
    SIGINT/SIGTERM received (None: none). ``now_message(signum)`` is printed on the
    second one, before the process exits at once."""

    def __init__(self, now_message=lambda signum: ""):
        self.signum = None
        self.count = 0
        self._now_message = now_message
        self._old = {}
        self._old_fd = None
        self._pipe = None
        self._thread = None

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _note(self, signum: int) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum
            nl = "\n" if sys.stderr.isatty() else ""  # after the progress bar
            print(f"{nl}{signal.Signals(signum).name} received: stopping after this chunk, with a checkpoint "
                  f"(send it again to stop now, without one)", file=sys.stderr, flush=True)
        elif self.count >= 2:
            print(f"{signal.Signals(signum).name} again: stopping now. {self._now_message(signum)}",
                  file=sys.stderr, flush=True)
            os._exit(exit_code(self.signum))

    def _handler(self, signum, frame):  # noqa: ARG002 - the watcher thread has counted it already
        pass

    def _watch(self, rfd: int) -> None:
        while True:
            try:
                data = os.read(rfd, 16)
            except OSError:
                return
            if not data:
                return
            for b in data:
                if b in (int(s) for s in SIGNALS):
                    self._note(b)

    def __enter__(self):
        if PENDING["signum"] is not None and self.signum is None:  # asked for before this run installed its own
            self.signum, self.count = PENDING["signum"], 1
            print(f"{signal.Signals(self.signum).name} received while the run started: stopping after the first "
                  "chunk, with a checkpoint", file=sys.stderr, flush=True)
        if threading.current_thread() is not threading.main_thread():
            return self  # signals are delivered to the main thread only: nothing to install
        r, w = os.pipe()
        os.set_blocking(w, False)
        self._pipe = (r, w)
        for s in SIGNALS:
            self._old[s] = signal.signal(s, self._handler)
        self._old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._watch, args=(r,), daemon=True, name="goaljax-signals")
        self._thread.start()
        return self

    def __exit__(self, *exc):
        if self._pipe is None:
            return
        signal.set_wakeup_fd(self._old_fd if self._old_fd is not None else -1)
        for s, h in self._old.items():
            signal.signal(s, h)
        r, w = self._pipe
        os.close(w)  # the watcher reads EOF and ends
        self._thread.join(timeout=5)
        os.close(r)
        self._pipe = None

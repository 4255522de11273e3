"""Stopping a run cleanly: SIGINT / SIGTERM end it at the next chunk boundary with a checkpoint."""

from __future__ import annotations

import os


class StopSignal:
    """While installed, the first SIGINT or SIGTERM asks the host loop to stop at the next chunk
    boundary (it then checkpoints and exits 128 + the signal number); a second one stops the
    process at once. Signals the parent ignores (e.g. SIGINT of a background job) stay ignored."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict = {}

    def install(self) -> StopSignal:
        """Take over SIGINT and SIGTERM (main thread only; elsewhere a no-op)."""
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def release(self) -> None:
        """Give the signals back to their previous handlers."""
        import signal

        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _handle(self, signum: int, frame) -> None:
        import signal

        if self.signum is not None:  # asked twice: stop now, as if we had not caught it
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.signum = signum
        # os.write, not print: the handler may interrupt a print (tqdm's, for one).
        os.write(
            2,
            f"\ntrain.py: {signal.Signals(signum).name} received: stopping at the end of this "
            "chunk with a checkpoint (send it again to stop at once)\n".encode(),
        )

    @property
    def requested(self) -> bool:
        """Whether a stop was asked for."""
        return self.signum is not None

    @property
    def name(self) -> str:
        import signal

        return signal.Signals(self.signum).name if self.signum else ""

    @property
    def exit_code(self) -> int:
        """128 + the signal number (130 SIGINT, 143 SIGTERM), the shell's convention."""
        return 128 + (self.signum or 0)

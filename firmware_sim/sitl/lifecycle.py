"""The lifecycle shared by one vehicle (`SitlServer`) and a fleet of them (`Fleet`).

Owns `ThreadedRunner`: `start()` runs the owner's blocking `run()` in a daemon thread (an
exception that ends it is kept in `error`), `stop()` sets `stopping`, joins the thread and
`close()`s; also a context manager (start on enter, stop on exit). The owner provides
`run()`, `close()`, `stopping` (a threading.Event), `_thread`, `error` and
`_mark_running()` (called before the thread starts, so that waiters see it running).
Must not: know what is run.
"""

from __future__ import annotations

import threading

__all__ = ["ThreadedRunner"]


class ThreadedRunner:
    thread_name = "edgeflight-sitl"

    def _mark_running(self) -> None:
        raise NotImplementedError

    def start(self):
        """Run the event loop in a daemon thread."""
        def target():
            try:
                self.run()
            except BaseException as exc:  # surfaced by status() and stop()
                self.error = exc

        self._mark_running()
        self._thread = threading.Thread(target=target, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self.stopping.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

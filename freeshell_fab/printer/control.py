"""Requests to a running job from the user: pause, resume, cancel, emergency stop.

Example
-------
>>> control = StreamControl()
>>> control.pause(); control.pending
True
"""

from __future__ import annotations

import threading


class StreamControl:
    """Thread-safe requests to a running job: ``pause()``, ``resume()``, ``cancel()``,
    ``emergency_stop()``. A progress callback or another thread may call them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.pause_requested = self.resume_requested = False
        self.cancel_requested = self.stop_requested = False

    @property
    def pending(self) -> bool:
        """Is any request waiting for the streamer?"""
        return self.pause_requested or self.cancel_requested or self.stop_requested

    def pause(self) -> None:
        """Finish the lines in flight, save the position (M400, M114) and park the head 5 mm up."""
        with self._lock:
            self.pause_requested, self.resume_requested = True, False

    def resume(self) -> None:
        """Return to the saved position and modes, then go on with the job."""
        with self._lock:
            self.resume_requested = True

    def cancel(self) -> None:
        """Stop sending, let the printer finish what it has, run the safe end sequence."""
        with self._lock:
            self.cancel_requested = True

    def emergency_stop(self) -> None:
        """Send M112 at once: the printer halts and must be reset."""
        with self._lock:
            self.stop_requested = True

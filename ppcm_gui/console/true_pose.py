"""The simulated endoscope's pose: where the robot really is, not where its sensors say it is.

A real endoscope images from the tip's true pose. The snapshot carries the *measured* one (the
estimated shape, with ~0.3 mm of sensor noise per snapshot), so a simulated camera posed by it
shakes with the sensor noise, and a stereo pair taken with it has none of the robot's real pose
error (the pictures follow the estimate, not the robot) but all of one snapshot's noise
(docs/measurement.md). On the simulator the camera thread
therefore asks the plant for its true configuration (the allow-listed ``sim_configuration``
call) and turns it into the tip frame with the console's kinematics: the plant's sections are
constant-curvature arcs of the same geometry. With no simulator, or when the call fails or does
not answer in time, the provider returns None and the camera falls back to the measured pose;
after a failure it waits ``retry_s`` before it asks again, so a dead link costs one timeout per
second, not one per frame.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

CALL_TIMEOUT_S = 0.25  # a camera frame is 33 ms: a slower answer is a stale pose anyway
RETRY_S = 1.0


class TruePose:
    """A thread-safe tip-pose provider for a pose-driven camera: the plant's true tip frame.

    ``query(name, timeout)`` makes an allow-listed simulator call (the session's);
    ``available()`` says whether the station is the simulator now; ``tip_pose(C)`` is the
    kinematics' (4, 4) tip frame of a (3, 3) configuration (kappa, phi, s per section).
    """

    def __init__(
        self,
        query: Callable[[str, float], Any],
        available: Callable[[], bool],
        tip_pose: Callable[[np.ndarray], np.ndarray],
        *,
        timeout_s: float = CALL_TIMEOUT_S,
        retry_s: float = RETRY_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._query = query
        self._available = available
        self._tip_pose = tip_pose
        self._timeout_s = float(timeout_s)
        self._retry_s = float(retry_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._retry_at = -float("inf")
        self.error = ""  # the last failure, "" while the truth flows
        self.failures = 0

    def __call__(self) -> np.ndarray | None:
        """The true tip frame, or None (not on the simulator, or backing off after a failure)."""
        with self._lock:
            if self._clock() < self._retry_at:
                return None
        try:
            if not self._available():
                return None
            config = np.asarray(self._query("sim_configuration", self._timeout_s), dtype=float)
            if config.shape != (3, 3) or not np.all(np.isfinite(config)):
                raise ValueError(f"sim_configuration: expected a finite (3, 3), got {config!r}")
            pose = np.asarray(self._tip_pose(config), dtype=float)
        except Exception as exc:  # the camera must keep running on the measured pose
            with self._lock:
                self._retry_at = self._clock() + self._retry_s
                self.failures += 1
                first = not self.error
                self.error = f"{type(exc).__name__}: {exc}"
            if first:  # info: the camera goes on, and a dead link is reported elsewhere
                log.info(
                    "simulated endoscope: true pose unavailable (%s); measured pose used",
                    self.error,
                )
            return None
        with self._lock:
            self.error = ""
        return pose

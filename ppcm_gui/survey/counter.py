"""Live blade counting from the video: the phase of the blade pattern in a tracking region.

The inspector places a tracking region (a rotated rectangle) across the rotor so that its long
axis follows the blades' motion and it sees rotor blades only (no stator, no casing). Each frame
the region is resampled to a strip, averaged across its width into a profile of ``SAMPLES``
points, and the complex Fourier coefficient of the profile at the blade frequency gives a
**phase**. When the spool turns by one blade pitch the picture in the region repeats, so the
phase advances by exactly one turn (2π) per blade, whatever the perspective or the fisheye does
to the blades in between. The count is the unwrapped phase in turns: there is no accumulated
estimate that could drift, and a slow spool is as easy as a fast one (more frames per blade).
It fails only when the phase moves by more than half a turn between two frames (too fast for
the frame rate) or the pattern loses its contrast (probe moved, region on the casing).

Which frequency is the blade frequency (cycles per region length) cannot be told from one
frame: the brightness envelope (LED falloff, vignetting, a static row behind) often dominates
the low frequencies, and its phase does not turn at all. So every candidate in ``FREQUENCIES``
is tracked from the zero blade on, in parallel (a 15x64 matrix product per frame). Once the
pattern has moved by more than ``LEARN_TURNS`` blades, the candidates fall into groups that turn
0, 1, 2... times per blade (a closed loop per blade has an integer winding number); the counter
locks on the group turning least but not zero, and in it on the candidate whose amplitude
varied least (the loop furthest from the origin, so noise cannot flip it). The count from the
zero blade is then that candidate's turns, also for the frames before the lock. A region one to
four pitches long works.

Whatever in the region does not move with the rotor (the LED's highlight, the vignetting, a
stator row behind) adds a constant to each coefficient: it moves the loop away from the origin,
and a loop that no longer encloses the origin stops winding. So the phase is taken about the
loop's centre, a running mean of the coefficient weighted by how far its phase moved (about one
blade's worth): it follows the loop, not the clock, so it is the same at 0.1 and at 10 rpm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

SAMPLES = 64  # profile points along the region
FREQUENCIES = tuple(float(f) for f in np.arange(0.5, 4.01, 0.25))  # cycles per region
MAX_STEP_TURNS = 0.35  # a larger phase step between two frames is flagged "too fast"
LEARN_MAX_STEP = 0.45  # a candidate that stepped further while learning may have aliased
LEARN_TURNS = 1.25  # blades the pattern must move before the counter locks on a frequency
CENTRE_RATE = 1.0  # loop-centre update per turn of phase (about one blade of memory)
MIN_LOOP_RATIO = 0.2  # amplitude min/max a candidate needs over the learning (loop off 0)


class CounterError(ValueError):
    """A tracking region or setting out of range."""


@dataclass(frozen=True, slots=True)
class TrackingRegion:
    """A rectangle in normalised image coordinates (0..1 both ways), rotated by ``angle_deg``.

    The blades move along its length; ``width`` is across the motion (averaged away).
    """

    cx: float = 0.5
    cy: float = 0.5
    length: float = 0.6  # fraction of the image width
    width: float = 0.08  # fraction of the image height
    angle_deg: float = 0.0  # image x toward image y (clockwise on screen)

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("cx", 0.0, 1.0),
            ("cy", 0.0, 1.0),
            ("length", 0.02, 1.5),
            ("width", 0.005, 1.0),
            ("angle_deg", -180.0, 180.0),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise CounterError(f"tracking region {name} = {v!r}: allowed [{lo}, {hi}]")

    def moved(self, dx: float, dy: float) -> TrackingRegion:
        """The region shifted by (dx, dy) (normalised), kept inside the image."""
        return TrackingRegion(
            min(1.0, max(0.0, self.cx + dx)),
            min(1.0, max(0.0, self.cy + dy)),
            self.length,
            self.width,
            self.angle_deg,
        )

    def corners_px(self, width: int, height: int) -> np.ndarray:
        """(4, 2) corner pixels (for drawing the region over the video)."""
        c, ax, ay = self._axes(width, height)
        return np.array([c - ax - ay, c + ax - ay, c + ax + ay, c - ax + ay])

    def _axes(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = math.radians(self.angle_deg)
        u = np.array([math.cos(a), math.sin(a)])
        v = np.array([-math.sin(a), math.cos(a)])
        c = np.array([self.cx * width, self.cy * height])
        return c, 0.5 * self.length * width * u, 0.5 * self.width * height * v

    def strip(self, image: np.ndarray, rows: int = 8) -> np.ndarray:
        """The region resampled to a (rows, SAMPLES * 4) float32 grey strip."""
        h, w = image.shape[:2]
        c, ax, ay = self._axes(w, h)
        cols = SAMPLES * 4
        # Affine map strip (col, row) -> image: origin at the corner c - ax - ay.
        m = np.empty((2, 3))
        m[:, 0] = 2 * ax / cols
        m[:, 1] = 2 * ay / rows
        m[:, 2] = c - ax - ay + 0.5 * (m[:, 0] + m[:, 1])
        # Crop first so the warp (and the colour conversion) touch only the region's box.
        corners = self.corners_px(w, h)
        x0, y0 = np.floor(corners.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return np.zeros((rows, cols), np.float32)
        box = image[y0:y1, x0:x1]
        if box.ndim == 3:
            box = cv2.cvtColor(box, cv2.COLOR_RGB2GRAY)
        # Blur along the strip to its sample spacing first (no aliasing of machining marks).
        step = float(np.hypot(*m[:, 0]))
        if step > 1.5:
            k = 2 * int(step) + 1
            box = cv2.GaussianBlur(box, (k, k), 0.5 * step)
        m[:, 2] -= (x0, y0)
        return cv2.warpAffine(  # m maps strip pixels to box pixels: an inverse map
            box.astype(np.float32),
            m,
            (cols, rows),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )


def profile(image: np.ndarray, region: TrackingRegion) -> np.ndarray:
    """The region's (SAMPLES,) brightness profile along its length, mean removed."""
    strip = region.strip(image)
    p = cv2.resize(strip.mean(axis=0, keepdims=True), (SAMPLES, 1), interpolation=cv2.INTER_AREA)
    p = p[0].astype(np.float64)
    centred: np.ndarray = p - p.mean()
    return centred


_X = (np.arange(SAMPLES) + 0.5) / SAMPLES
_WINDOW = np.hanning(SAMPLES + 2)[1:-1]
_FREQ = np.asarray(FREQUENCIES)
_BASIS = _WINDOW[None, :] * np.exp(-2j * math.pi * _FREQ[:, None] * _X[None, :])  # (F, SAMPLES)


def coefficients(prof: np.ndarray) -> np.ndarray:
    """Windowed Fourier coefficients (F,) of a profile at every candidate frequency."""
    c: np.ndarray = _BASIS @ prof
    return c


@dataclass(frozen=True, slots=True)
class CountState:
    """The counter after one frame. ``turns`` is the continuous blade coordinate."""

    frame: int  # index of the frame this state is for
    turns: float  # unwrapped phase in turns since the zero blade (1.0 = one blade passed)
    blade: int | None  # number of the blade in the region (0 = zero blade), None before lock
    passes: int  # blades passed since the zero blade, signed (forward > 0)
    direction: int  # +1 forward / -1 reverse over the last frames, 0 still
    contrast: float  # amplitude / mean brightness: below the sensitivity = no pattern
    locked: bool  # the blade frequency is known: the count is valid
    fault: str = ""  # "", "no zero blade", "learning", "low contrast", "too fast", "probe moving"

    @property
    def phase(self) -> float:
        """Where the blade in the region is in its passage, [-0.5, 0.5): 0 is where the zero
        blade was when it was marked (the view the inspector framed)."""
        return self.turns - self.passes


class BladeCounter:
    """Per-frame blade counting (pure: feed it frames in order, it keeps no thread).

    ``sensitivity`` (0..1) sets the contrast the pattern needs: higher counts on fainter
    patterns but accepts more noise. ``blade_count`` wraps the blade number. ``sign`` is the
    phase direction that means forward (+1 or -1): the survey sets it from the turning tool's
    direction at the lock (:meth:`orient`); left alone, forward is the pattern's first motion.
    """

    def __init__(
        self,
        region: TrackingRegion | None = None,
        *,
        blade_count: int | None = None,
        sensitivity: float = 0.5,
    ) -> None:
        self.region = region or TrackingRegion()
        self.blade_count = blade_count
        self.sensitivity = sensitivity
        self.sign = 0  # 0 = not known yet
        self.frequency_index: int | None = None
        self._phase: np.ndarray | None = None  # (F,) last wrapped phases
        self._centre = np.zeros(len(FREQUENCIES), complex)  # (F,) loop centres
        self._turns = np.zeros(len(FREQUENCIES))  # (F,) unwrapped since the zero blade
        self._amp_lo = np.full(len(FREQUENCIES), np.inf)
        self._amp_hi = np.zeros(len(FREQUENCIES))
        self._max_step = np.zeros(len(FREQUENCIES))  # largest phase step while learning
        self._recent: list[float] = []
        self._offset = 0  # blade number of the zero reference
        self.state: CountState | None = None

    @property
    def sensitivity(self) -> float:
        return self._sensitivity

    @sensitivity.setter
    def sensitivity(self, value: float) -> None:
        if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
            raise CounterError(f"sensitivity = {value!r}: allowed [0, 1]")
        self._sensitivity = float(value)

    @property
    def min_contrast(self) -> float:
        """Contrast threshold of the sensitivity: 0.1 at 0, 0.001 at 1 (log scale)."""
        return float(0.1 * 10.0 ** (-2.0 * self._sensitivity))

    @property
    def reference_blade(self) -> int:
        """Number given to the blade in the region when the reference was set."""
        return self._offset

    @property
    def frequency(self) -> float | None:
        """The locked blade frequency in cycles per region length, None while learning."""
        return None if self.frequency_index is None else FREQUENCIES[self.frequency_index]

    def set_region(self, region: TrackingRegion) -> None:
        """Move the tracking region; the count restarts (a new zero blade is needed)."""
        self.region = region
        self.reset()

    def reset(self) -> None:
        self.frequency_index, self._phase, self.state, self.sign = None, None, None, 0
        self._turns[:] = 0.0
        self._centre[:] = 0.0
        self._amp_lo[:] = np.inf
        self._amp_hi[:] = 0.0
        self._max_step[:] = 0.0
        self._recent = []

    def set_zero(self, image: np.ndarray, frame: int = 0, *, blade: int = 0) -> CountState:
        """The blade now in the region is blade 0 (the inspector's marked blade), or blade
        ``blade`` when a survey resumes with the spool turned to where that blade is framed
        as the zero blade was."""
        self.reset()
        self._offset = int(blade)
        c = coefficients(profile(image, self.region))
        self._centre[:] = 0.0
        self._phase = np.angle(c)
        self._track_amplitude(np.abs(c))
        self.state = self._state(frame, self._contrast(np.abs(c), image), "learning")
        return self.state

    def orient(self, forward_sign: int) -> None:
        """Tell the counter which way is forward: the tool turned forward (+1) or reverse (-1)
        while the pattern moved in the current direction of its phase."""
        k = self.frequency_index
        if k is None or forward_sign not in (1, -1):
            return
        raw = np.sign(self._turns[k]) or 1.0
        self.sign = int(raw) * forward_sign
        if self.state is not None:  # re-expressed with the new sign
            self.state = self._state(self.state.frame, self.state.contrast, self.state.fault)

    def update(self, image: np.ndarray, frame: int, *, still: bool = True) -> CountState:
        """Count one frame. ``still`` is the robot's word that the probe does not move."""
        if self._phase is None:
            self.state = CountState(frame, 0.0, None, 0, 0, 0.0, False, "no zero blade")
            return self.state
        c = coefficients(profile(image, self.region))
        amp = np.abs(c)
        contrast = self._contrast(amp, image)
        if not still:
            self.state = self._state(frame, contrast, "probe moving")
            return self.state
        if contrast < self.min_contrast:
            self.state = self._state(frame, contrast, "low contrast")
            return self.state
        rel = c - self._centre
        ph = np.angle(rel)
        step = ((ph - self._phase + math.pi) % (2 * math.pi) - math.pi) / (2 * math.pi)
        self._phase = ph
        self._turns += step
        self._track_amplitude(np.abs(rel))
        # The centre follows the loop by phase travelled (speed-independent), then the phase
        # is re-taken about the new centre so the next step starts from where it is now.
        self._centre += np.minimum(1.0, CENTRE_RATE * np.abs(step)) * (c - self._centre)
        self._phase = np.angle(c - self._centre)
        if self.frequency_index is None:
            np.maximum(self._max_step, np.abs(step), out=self._max_step)
            self._learn()
        fault = "learning" if self.frequency_index is None else ""
        if self.frequency_index is not None:
            s = float(step[self.frequency_index])
            if abs(s) > MAX_STEP_TURNS:
                fault = "too fast"
            self._recent = [*self._recent, s][-8:]
        self.state = self._state(frame, contrast, fault)
        return self.state

    def _track_amplitude(self, amp: np.ndarray) -> None:
        np.minimum(self._amp_lo, amp, out=self._amp_lo)
        np.maximum(self._amp_hi, amp, out=self._amp_hi)

    def _learn(self) -> None:
        t = np.abs(self._turns)
        ratio = self._amp_lo / np.maximum(self._amp_hi, 1e-12)
        # A loop that comes near the origin winds on some blades and not on others, and a
        # candidate that stepped by nearly half a turn may have aliased: both unusable.
        moving = (t >= 0.6) & (ratio >= MIN_LOOP_RATIO) & (self._max_step <= LEARN_MAX_STEP)
        if not moving.any():
            return
        least = float(t[moving].min())
        if least < LEARN_TURNS:
            return
        group = moving & (t <= 1.5 * least)
        self.frequency_index = int(np.argmax(np.where(group, ratio, -1.0)))
        if self.sign == 0:
            self.sign = 1 if self._turns[self.frequency_index] > 0 else -1

    def _contrast(self, amp: np.ndarray, image: np.ndarray) -> float:
        # Normalised by the frame's brightness so the auto-gain does not matter.
        k = self.frequency_index
        a = float(amp.max() if k is None else amp[k])
        return a / (float(_WINDOW.sum()) * max(float(np.mean(image[::16, ::16])), 1.0))

    def _state(self, frame: int, contrast: float, fault: str) -> CountState:
        k = self.frequency_index
        if k is None:
            return CountState(frame, 0.0, None, 0, 0, contrast, False, fault)
        sign = self.sign or 1
        turns = self._offset + sign * float(self._turns[k])
        passes = math.floor(turns + 0.5)
        blade = passes if self.blade_count is None else passes % self.blade_count
        drift = sign * sum(self._recent)
        direction = 0 if abs(drift) < 1e-3 else (1 if drift > 0 else -1)
        return CountState(frame, turns, blade, passes, direction, contrast, True, fault)

"""Mapping editor support: which axis or button did the operator just move?"""

from __future__ import annotations

from ppcm_gui.devices.joystick import InputState


class InputCapture:
    """Detect which axis or button the operator moves, relative to a rest reading.

    An axis counts when it leaves its rest value by more than ``threshold`` (so a stick that
    rests off-centre, or a trigger resting at -1, is not mistaken for a deflection); a button
    when it goes from released to pressed. The largest axis deflection wins; buttons win ties.
    """

    def __init__(self, rest: InputState, threshold: float = 0.5) -> None:
        if not rest.connected:
            raise ValueError("no input device connected: nothing to capture")
        self.rest = rest
        self.threshold = threshold

    def detect(self, state: InputState) -> tuple[str, int, bool] | None:
        """("button", index, False), ("axis", index, inverted) or None; inverted when the
        deflection is negative (stick up on most pads), so "moving it" sets the direction."""
        if not state.connected or state.device != self.rest.device:
            return None
        for i, pressed in enumerate(state.buttons):
            before = i < len(self.rest.buttons) and self.rest.buttons[i]
            if pressed and not before:
                return ("button", i, False)
        best, best_delta = None, self.threshold
        for i, value in enumerate(state.axes):
            rest = self.rest.axes[i] if i < len(self.rest.axes) else 0.0
            delta = value - rest
            if abs(delta) > best_delta:
                best, best_delta = ("axis", i, delta < 0), abs(delta)
        return best

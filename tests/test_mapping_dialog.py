"""Mapping editor: capture by moving, TOML round trip, validated atomic save."""

from __future__ import annotations

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.console.input_capture import InputCapture
from ppcm_gui.console.mapping import (
    AXIS_ROLES,
    BUTTON_ACTIONS,
    AxisMapping,
    Mapping,
    load_mappings,
    mapping_to_toml,
    parse_mapping,
)
from ppcm_gui.devices.joystick import InputState


def _state(axes=(0.0, 0.0, 0.0, -1.0), buttons=(False,) * 8, device="pad"):
    return InputState(device, True, tuple(axes), tuple(buttons), time.perf_counter())


def test_capture_detects_the_moved_axis_relative_to_rest_and_its_direction():
    cap = InputCapture(_state())  # axis 3 rests at -1 (a trigger): not a deflection
    assert cap.detect(_state()) is None
    assert cap.detect(_state(axes=(0.0, -0.9, 0.0, -1.0))) == ("axis", 1, True)
    assert cap.detect(_state(axes=(0.7, 0.0, 0.0, -1.0))) == ("axis", 0, False)
    assert cap.detect(_state(axes=(0.0, 0.0, 0.0, 0.2))) == ("axis", 3, False)  # trigger pulled
    assert cap.detect(_state(axes=(0.3, -0.2, 0.0, -1.0))) is None  # below threshold
    assert cap.detect(_state(buttons=(False, False, True) + (False,) * 5)) == ("button", 2, False)
    assert cap.detect(_state(axes=(0.9, 0, 0, -1), device="other")) is None
    with pytest.raises(ValueError, match="no input device"):
        InputCapture(InputState.disconnected(0.0))


def test_capture_ignores_buttons_held_at_rest():
    held = (True,) + (False,) * 7
    cap = InputCapture(_state(buttons=held))
    assert cap.detect(_state(buttons=held)) is None


axes_st = st.builds(
    AxisMapping,
    axis=st.integers(0, 31),
    invert=st.booleans(),
    dead_zone=st.floats(0.0, 0.9),
    expo=st.floats(0.0, 1.0),
    scale=st.floats(-1.0, 1.0),
)


@settings(max_examples=100, deadline=None)
@given(
    name=st.text(min_size=1, max_size=20),
    match=st.lists(st.text(max_size=10), max_size=3),
    roles=st.dictionaries(st.sampled_from(AXIS_ROLES), axes_st),
    buttons=st.dictionaries(st.sampled_from(BUTTON_ACTIONS), st.integers(0, 62), max_size=7),
)
def test_toml_round_trip(name, match, roles, buttons):
    if len({a.axis for a in roles.values()}) < len(roles):
        return  # the parser refuses one axis for two roles, by design
    mapping = Mapping(name, tuple(match), roles, buttons, 63, "<test>")
    back = parse_mapping(mapping_to_toml(mapping), "<test>")
    assert back.name == name and back.match == tuple(match)
    assert back.axes == roles and back.buttons == buttons and back.deadman_button == 63


def test_dialog_captures_and_saves_a_user_mapping(qtbot, tmp_path):
    from ppcm_gui.widgets.mapping_dialog import MappingDialog

    mappings, _ = load_mappings(user_dir=tmp_path)
    base = mappings["xbox"]
    current = {"state": _state(axes=(0.0,) * 6, buttons=(False,) * 11, device="Xbox pad")}
    dialog = MappingDialog(
        None, base, lambda: current["state"], file_stem="xbox", save_dir=tmp_path
    )
    qtbot.addWidget(dialog)
    dialog.start_capture("push_pull")
    current["state"] = _state(
        axes=(0.0, 0.0, 0.0, 0.0, 0.0, -0.95), buttons=(False,) * 11, device="Xbox pad"
    )
    qtbot.waitUntil(lambda: dialog.mapping.axes["push_pull"].axis == 5, timeout=3000)
    assert dialog.mapping.axes["push_pull"].invert is True
    dialog.start_capture("capture")
    current["state"] = _state(
        axes=(0.0,) * 6, buttons=(False,) * 9 + (True, False), device="Xbox pad"
    )
    qtbot.waitUntil(lambda: dialog.mapping.buttons.get("capture") == 9, timeout=3000)
    with qtbot.waitSignal(dialog.saved, timeout=3000):
        path = dialog.save()
    assert path == tmp_path / "xbox.toml"
    reloaded, errors = load_mappings(user_dir=tmp_path)
    assert not errors
    assert reloaded["xbox"].axes["push_pull"].axis == 5
    assert reloaded["xbox"].buttons["capture"] == 9
    assert not list(tmp_path.glob("*.tmp"))  # atomic: no temp file left


def test_dialog_reports_nothing_moved(qtbot, tmp_path, monkeypatch):
    import ppcm_gui.widgets.mapping_dialog as md

    monkeypatch.setattr(md, "CAPTURE_TIMEOUT_S", 0.1)
    mappings, _ = load_mappings(user_dir=tmp_path)
    still = _state(axes=(0.0,) * 6, buttons=(False,) * 11)
    dialog = md.MappingDialog(None, mappings["xbox"], lambda: still, save_dir=tmp_path)
    qtbot.addWidget(dialog)
    dialog.start_capture("bend")
    qtbot.waitUntil(lambda: "Nothing moved" in dialog.status.text(), timeout=3000)
    assert dialog.mapping == mappings["xbox"]

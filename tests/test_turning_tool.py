"""The turning tool: the simulated tool turns the scene's rotors, the serial driver speaks its
command set to a fake port."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppcm_gui.devices.serial_turning_tool import SerialTurningTool
from ppcm_gui.devices.sim.scene import Scene
from ppcm_gui.devices.sim.turning import SimulatedTurningTool, SpoolRotation
from ppcm_gui.devices.turning_tool import Direction, TurningTool, TurningToolError
from tests.turning_fakes import FakeToolPort

COMPRESSOR = Scene.load("compressor")


def _blade_angles(scene: Scene, stage: int) -> np.ndarray:
    """Engine-frame angle of each blade centre of a stage, degrees (from +Y toward +Z)."""
    b = scene.blades
    c = b.center[b.stage == stage]
    return np.degrees(np.arctan2(c[:, 2], c[:, 1]))


@settings(max_examples=40, deadline=None)
@given(st.floats(-720.0, 720.0))
def test_spool_turns_rotors_by_minus_position_and_leaves_stators(position):
    scene = Scene.load("compressor")
    before = {i: _blade_angles(scene, i) for i in range(len(scene.stages))}
    base = scene.blades
    SpoolRotation(scene).set_position(position)
    for i, stage in enumerate(scene.stages):
        turned = (_blade_angles(scene, i) - before[i] + 180.0) % 360.0 - 180.0
        want = (-position + 180.0) % 360.0 - 180.0 if stage.kind == "rotor" else 0.0
        np.testing.assert_allclose(
            (turned - want + 180.0) % 360.0 - 180.0, 0.0, atol=1e-7, err_msg=stage.name
        )
    b = scene.blades  # rigid: axial positions, radii, plate frames stay orthonormal
    np.testing.assert_allclose(b.center[:, 0], base.center[:, 0])
    np.testing.assert_allclose(
        np.hypot(b.center[:, 1], b.center[:, 2]), np.hypot(base.center[:, 1], base.center[:, 2])
    )
    np.testing.assert_allclose(np.einsum("ij,ij->i", b.normal, b.span_dir), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(b.span_dir, b.chord_dir), b.normal, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 25), st.floats(0.3, 0.7))
def test_forward_brings_the_next_blade_number_into_view(k, span):
    """Forward by k pitches: the ray that hit blade 0 now hits blade k (scene's ray query)."""
    scene = Scene.load("compressor")
    k %= scene.stages[1].blade_count  # R1's blade count (20 since the rows were made passable)
    spool = SpoolRotation(scene)
    target = scene.blade_point(1, 0, span, 0.5)
    k0 = scene.blade_id(1, 0)
    c = scene.blades.center[k0]
    normal = scene.to_base(c + scene.blades.normal[k0]) - scene.to_base(c)
    origin = target + 2.0 * normal  # in the passage, 2 mm off the face
    direction = target - origin
    assert scene.blade_at_ray(origin, direction).blade == 0
    spool.set_position(k * 360.0 / scene.stages[1].blade_count)
    hit = scene.blade_at_ray(origin, direction)
    assert hit is not None and (hit.stage, hit.blade) == (1, k)
    assert spool.blade_at_angle(1, 0.0) == pytest.approx(k, abs=1e-9)  # blade 0 sat at 0 deg


def test_simulated_tool_runs_indexes_and_stops_on_its_clock():
    t = [0.0]
    scene = Scene.load("turbine")
    tool = SimulatedTurningTool(SpoolRotation(scene), clock=lambda: t[0], rpm=0.5)
    assert isinstance(tool, TurningTool)
    with pytest.raises(TurningToolError, match="not connected"):
        tool.start()
    tool.connect()
    tool.start()
    t[0] = 10.0
    assert tool.state().position_deg == pytest.approx(30.0)  # 0.5 rpm = 3 deg/s
    assert tool.spool.angle_deg == pytest.approx(30.0)
    tool.set_direction(Direction.REVERSE)
    t[0] = 12.0
    assert tool.state().position_deg == pytest.approx(24.0)
    tool.stop()
    t[0] = 20.0
    assert tool.state().position_deg == pytest.approx(24.0) and not tool.state().running
    tool.index(2, 46)
    assert tool.state().indexing
    t[0] = 60.0
    s = tool.state()
    assert s.position_deg == pytest.approx(24.0 + 720.0 / 46) and not s.running
    with pytest.raises(TurningToolError, match="out of range"):
        tool.set_speed(50.0)
    with pytest.raises(TurningToolError, match="non-zero"):
        tool.index(0, 46)
    blind = SimulatedTurningTool(SpoolRotation(scene), clock=lambda: t[0], has_encoder=False)
    assert blind.state().position_deg is None


def _serial(port: FakeToolPort) -> SerialTurningTool:
    tool = SerialTurningTool("fake://", opener=lambda *_: port)
    tool.connect()
    return tool


def test_serial_tool_command_set_against_a_fake_port():
    port = FakeToolPort()
    tool = _serial(port)
    assert isinstance(tool, TurningTool)
    assert tool.identity == "FAKE-TT1 fw1.0" and "FAKE-TT1" in tool.description
    tool.set_speed(0.5)
    tool.start()
    port.advance(10.0)
    s = tool.state()
    assert s.running and not s.indexing and s.rpm == 0.5 and s.direction is Direction.FORWARD
    assert s.position_deg == pytest.approx(30.0)
    tool.set_direction(Direction.REVERSE)
    tool.start()
    port.advance(2.0)
    assert tool.state().position_deg == pytest.approx(24.0)
    tool.stop()
    tool.index(1, 60)
    assert tool.state().indexing
    port.advance(10.0)
    s = tool.state()
    assert not s.running and s.position_deg == pytest.approx(30.0)
    assert port.log == [
        "ID?", "SPD 0.500", "RUN F", "STA?", "POS?", "RUN R", "STA?", "POS?", "STOP",
        "MOV 6.0000", "STA?", "POS?", "STA?", "POS?",
    ]  # fmt: skip
    tool.close()
    assert port.closed and port.log[-1] == "STOP"
    assert not tool.state().connected


def test_serial_tool_refusals_timeouts_and_no_encoder():
    port = FakeToolPort(encoder=False)
    tool = _serial(port)
    assert tool.state().position_deg is None
    with pytest.raises(TurningToolError, match="out of range"):
        tool.set_speed(9.0)  # refused by the driver before it is sent
    port.silent = True
    with pytest.raises(TurningToolError, match="no reply"):
        tool.stop()
    assert "no reply" in tool.state().error
    port.silent, port.garble = False, True
    with pytest.raises(TurningToolError, match="garbled"):
        tool.start()
    port.garble = False
    with pytest.raises(TurningToolError, match="refused: ERR 1"):
        tool._ok("JUMP")
    not_a_tool = FakeToolPort()
    not_a_tool._handle = lambda line: "HELLO"  # type: ignore[method-assign]
    with pytest.raises(TurningToolError, match="not a turning tool"):
        _serial(not_a_tool)
    assert not_a_tool.closed

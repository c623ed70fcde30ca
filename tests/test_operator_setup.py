"""Workstation conventions: python-can's configuration, platform places, the log, cameras, Qt."""

from __future__ import annotations

import logging
import os
import stat
import sys
from pathlib import Path

import can
import pytest

from ppcm_gui.core import paths
from ppcm_gui.devices.can_config import python_can_source, resolve_can
from ppcm_gui.devices.factory import StationOpenError


@pytest.fixture
def no_host_can(monkeypatch):
    monkeypatch.setenv("PPCM_PYTHON_CAN_CONFIG", "1")  # the suite turns it off elsewhere
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])


# ------------------------------------------------------------------ python-can configuration
def test_without_any_configuration_the_embedded_simulator_is_used(config, no_host_can):
    choice = resolve_can(config)
    assert choice.interface == "virtual" and "built-in" in choice.source


def test_python_can_environment_is_honoured_and_named(config, no_host_can, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    choice = resolve_can(config)
    assert (choice.interface, choice.channel, choice.bitrate) == ("virtual", "bench", 500_000)
    assert "CAN_INTERFACE" in choice.source and "bench" in choice.summary


def test_python_can_config_json_in_the_environment(config, no_host_can, monkeypatch):
    monkeypatch.setenv("CAN_CONFIG", '{"interface": "virtual", "channel": "json"}')
    assert resolve_can(config).channel == "json"


def test_a_canrc_file_is_honoured_and_named(config, no_host_can, tmp_path, monkeypatch):
    rc = tmp_path / ".canrc"
    rc.write_text("[default]\ninterface = virtual\nchannel = rig7\nbitrate = 250000\n")
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(rc)])
    choice = resolve_can(config)
    assert (choice.channel, choice.bitrate) == ("rig7", 250_000)
    assert str(rc) in choice.source


def test_the_command_line_wins_and_channel_overrides_any_source(config, no_host_can, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can0")
    choice = resolve_can(config, "virtual")
    assert choice.interface == "virtual" and choice.source == "command line"
    assert resolve_can(config, "virtual", "x", 500_000).source == "command line"
    choice = resolve_can(config, channel="can1")
    assert (choice.interface, choice.channel) == ("socketcan", "can1")
    assert "environment" in choice.source and "command line" in choice.source


def test_the_tool_own_user_setting_beats_python_can(no_host_can, monkeypatch):
    from ppcm_gui.core.config import load_config

    mine = load_config(use_user_file=False, overrides={"can": {"channel": "mine"}})
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    choice = resolve_can(mine)
    assert (choice.interface, choice.channel) == ("virtual", "mine")
    assert "ppcm config" in choice.source


def test_a_python_can_config_naming_no_real_interface_is_refused(config, no_host_can, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "nosuch")
    with pytest.raises(StationOpenError, match=r"environment CAN_INTERFACE.*--interface"):
        resolve_can(config)


def test_python_can_not_configured(no_host_can, monkeypatch):
    assert python_can_source() == ({}, "")
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    assert python_can_source()[0] == {"interface": "socketcan"}
    monkeypatch.setenv("PPCM_PYTHON_CAN_CONFIG", "0")  # the opt-out (and the suite's default)
    assert python_can_source() == ({}, "")


# ------------------------------------------------------------------ places and the log
def test_places_follow_the_platform_conventions(monkeypatch, tmp_path):
    if not sys.platform.startswith("linux"):
        pytest.skip("XDG variables are a Linux convention")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "c"))
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "s"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "d"))
    monkeypatch.delenv("PPCM_CONFIG", raising=False)
    from ppcm_gui.core.config import user_config_path

    assert user_config_path() == tmp_path / "c" / "ppcm-gui" / "ppcm.toml"
    assert paths.log_dir().is_relative_to(tmp_path / "s")
    assert paths.default_data_root() == tmp_path / "d" / "ppcm-gui" / "inspections"


def test_one_setting_chooses_the_inspection_data_root(tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "LEGACY_DATA_ROOT", tmp_path / "ppcm-captures")
    assert paths.data_root(None, "") == paths.default_data_root()
    (tmp_path / "ppcm-captures" / "sessions").mkdir(parents=True)  # the old default, in use
    assert paths.data_root(None, "") == tmp_path / "ppcm-captures"
    assert paths.data_root(None, str(tmp_path)) == tmp_path
    assert paths.data_root(tmp_path / "cli", str(tmp_path)) == tmp_path / "cli"


def test_the_console_puts_its_data_under_the_saved_root(qapp_theme, tmp_path, config):
    from ppcm_gui.app import Console, ConsoleOptions, _settings

    root = tmp_path / "hangar-share"
    s = _settings(tmp_path / "s.ini")
    s.setValue(paths.DATA_ROOT_KEY, str(root))
    s.sync()
    console = Console(
        config,
        ConsoleOptions(camera="test:64x48@5", settings_path=tmp_path / "s.ini"),
        open_station=_refuse,
        make_worker=lambda *a, **k: None,
    )
    try:
        assert console.window.capture_dir == root
        console.window.set_data_root(tmp_path / "next")
        assert _settings(tmp_path / "s.ini").value(paths.DATA_ROOT_KEY) == str(tmp_path / "next")
    finally:
        console.window.close()
        console.shutdown()


def _refuse(*_a, **_k):
    raise StationOpenError("no adapter in this test")


def test_the_log_file_rotates_and_records_the_operational_events(tmp_path):
    from ppcm_gui.core.eventlog import EventLog
    from ppcm_gui.core.logs import close_logging, setup_logging
    from ppcm_gui.core.snapshot import SafeStop, SafeStopCause
    from ppcm_gui.core.station import StationFault

    path = setup_logging(tmp_path / "log", stderr_level=None)
    try:
        handler = next(
            h for h in logging.getLogger().handlers if getattr(h, "_ppcm", False) and h.baseFilename
        )
        assert handler.maxBytes > 0 and handler.backupCount > 0  # rotating, bounded
        t = [0.0]
        ev = EventLog(clock=lambda: t[0])
        ev.connected("virtual:ppcm (simulator)", "CAN virtual:ppcm (from built-in default)")
        ev.safe_stop(SafeStop(SafeStopCause.EMERGENCY_STOP, "operator", 1.0))
        ev.station_faults(StationFault.NONE)
        ev.station_faults(StationFault.BALLSCREW_LIMIT)
        for _ in range(50):  # a held key against a limit: one line, then a count
            ev.messages(["refused: kappa limit"])
        t[0] = 10.0
        ev.messages(["refused: other"])
        ev.safe_stop(None)
        ev.disconnected("by operator")
        ev.connect_failed("cannot open CAN interface 'socketcan' channel 'can0': no device")
        ev.close()
    finally:
        close_logging()
    text = path.read_text(encoding="utf-8")
    for needle in (
        "connected: virtual:ppcm",
        "SAFE STOP: emergency stop: operator",
        "station faults:",
        "refused/warning: refused: kappa limit",
        "(repeated 49 times)",
        "safe stop cleared",
        "disconnected: by operator",
        "connect failed: cannot open CAN interface",
    ):
        assert needle in text, needle
    assert text.count("refused: kappa limit") == 2
    first = text.splitlines()[0]
    assert first[:4].isdigit() and first[10] == " "  # timestamped


# ------------------------------------------------------------------ cameras
def _fake_sysfs(root: Path) -> Path:
    for node, name, index in (
        ("video0", "HD USB Endoscope", "0"),
        ("video1", "HD USB Endoscope", "1"),  # its metadata node
        ("video10", "Integrated Camera", "0"),
        ("video2", "Integrated Camera", "0"),
    ):
        d = root / node
        d.mkdir(parents=True)
        (d / "name").write_text(name + "\n")
        (d / "index").write_text(index + "\n")
    return root


def test_cameras_are_listed_with_their_names(tmp_path):
    from ppcm_gui.devices.camera_listing import _v4l2_devices

    found = _v4l2_devices(_fake_sysfs(tmp_path / "v4l"))
    assert [d.spec for d in found] == ["0", "2", "10"]
    assert found[0].label == "HD USB Endoscope (/dev/video0)"
    assert _v4l2_devices(tmp_path / "none") == []


def test_camera_specs_url_pipeline_and_typos():
    import cv2

    from ppcm_gui.devices.camera import CameraError, open_camera
    from ppcm_gui.devices.camera_opencv import OpenCVSource

    assert isinstance(open_camera("http://10.0.0.2/stream.mjpg"), OpenCVSource)
    gst = "gst:videotestsrc ! videoconvert ! appsink"
    if cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
        src = open_camera(gst)
        assert src.api == cv2.CAP_GSTREAMER and src.spec.startswith("videotestsrc")
    else:
        with pytest.raises(CameraError, match="no GStreamer backend"):
            open_camera(gst)
    with pytest.raises(CameraError, match="no such device, file or URL"):
        open_camera("tets")
    with pytest.raises(CameraError, match="sim:compressor, sim:turbine"):
        open_camera("sim:turbin")


def test_view_camera_offers_devices_and_remembers_a_url(fake_console, monkeypatch, qtbot):
    from ppcm_gui.console import camera_service
    from ppcm_gui.devices.camera_listing import CameraDevice

    w = fake_console.window
    monkeypatch.setattr(
        camera_service,
        "list_cameras",
        lambda: [CameraDevice("0", "HD USB Endoscope (/dev/video0)")],
    )
    w.refresh_camera_menu()
    labels = [a.text() for a in w.camera_menu.actions()]
    assert "Camera 0: HD USB Endoscope (/dev/video0)" in labels
    assert any(text.startswith("Other: URL") for text in labels)
    old = w.camera_spec
    try:
        assert w.set_camera("test:64x48@5")
        assert w.settings.value("camera/spec") == "test:64x48@5"
    finally:
        w.set_camera(old or "test")


# ------------------------------------------------------------------ Qt platform and the window
def test_missing_xcb_libraries_are_named_with_their_packages(tmp_path):
    from ppcm_gui import qtcheck

    fake = tmp_path / "ldd"
    fake.write_text(
        "#!/bin/sh\necho '\tlibxcb-icccm.so.4 => not found'\n"
        "echo '\tlibxcb-keysyms.so.1 => not found'\necho '\tlibc.so.6 => /lib/libc.so.6'\n"
        "echo '\tlibxcb-icccm.so.4 => not found'\n"
    )
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    plugin = tmp_path / "libqxcb.so"
    plugin.write_bytes(b"")
    assert qtcheck.missing_libraries(plugin, str(fake)) == [
        "libxcb-icccm.so.4",
        "libxcb-keysyms.so.1",
    ]
    assert qtcheck.debian_package("libxkbcommon-x11.so.0") == "libxkbcommon-x11-0"
    assert qtcheck.debian_package("libEGL.so.1") == "libegl1"
    if not sys.platform.startswith("linux"):
        return
    orig = qtcheck.missing_libraries
    cache = tmp_path / "cache" / "qt-platform-ok"
    try:
        qtcheck.missing_libraries = lambda p: orig(p, str(fake))
        text = qtcheck.explain_platform_failure({"DISPLAY": ":0"}, plugin, cache)
        assert not cache.exists()  # a failed check is never remembered
        qtcheck.missing_libraries = lambda p: []
        assert qtcheck.explain_platform_failure({"DISPLAY": ":0"}, plugin, cache) == ""
        assert cache.exists()
        qtcheck.missing_libraries = lambda p: orig(p, str(fake))
        assert qtcheck.explain_platform_failure({"DISPLAY": ":0"}, plugin, cache) == ""  # cached
        plugin.write_bytes(b"changed")  # another Qt: checked again
        assert "libxcb-icccm4" in qtcheck.explain_platform_failure({"DISPLAY": ":0"}, plugin, cache)
    finally:
        qtcheck.missing_libraries = orig
    assert "\n" not in text and "apt-get install libxcb-icccm4 libxcb-keysyms1" in text
    assert "cursor" not in text  # not Qt's misleading hint
    assert qtcheck.explain_platform_failure({"QT_QPA_PLATFORM": "offscreen"}, plugin) == ""
    assert qtcheck.explain_platform_failure({"WAYLAND_DISPLAY": "wayland-0"}, plugin) == ""
    assert "DISPLAY" in qtcheck.explain_platform_failure({}, plugin)


def test_help_and_file_menus_offer_the_log_folder_and_the_data_root(
    fake_console, tmp_path, monkeypatch
):
    from ppcm_gui.widgets import window_operations

    w = fake_console.window
    texts = [a.text() for m in w.menuBar().actions() for a in m.menu().actions()]
    assert "Open log folder" in texts and "Where files go…" in texts
    assert "Inspection data folder…" in texts
    opened = []
    monkeypatch.setattr(
        window_operations.QDesktopServices, "openUrl", lambda url: opened.append(url)
    )
    w.log_dir = tmp_path / "logs"
    w.open_log_folder()
    assert [u.toLocalFile() for u in opened] == [str(tmp_path / "logs")]


def test_the_window_fits_the_available_screen(fake_console):
    w = fake_console.window
    need = w.minimumSizeHint()
    # 1366x768 less a 40 px task bar: the docks scroll, nothing pushes the status bar off
    assert need.width() <= 1366 and need.height() <= 728, need
    avail = w.screen().availableGeometry()
    w.fit_to_screen()
    assert w.width() <= max(avail.width(), need.width())
    assert w.height() <= max(avail.height(), need.height())
    assert avail.contains(w.geometry().topLeft())


def test_window_and_desktop_entry_icon_ship():
    from ppcm_gui.core.resources import resource_path

    svg = resource_path("icons", "ppcm-gui.svg").read_text()
    assert "<svg" in svg
    assert os.path.getsize(resource_path("icons", "ppcm-gui.svg")) < 20_000


def test_the_desktop_entry_installer_writes_entry_and_icon(tmp_path):
    from ppcm_gui.desktop import install

    entry, icon = install(tmp_path, exec_cmd="/opt/ppcm/.venv/bin/ppcm-gui")
    text = entry.read_text()
    assert entry == tmp_path / "applications" / "ppcm-gui.desktop"
    assert "Exec=/opt/ppcm/.venv/bin/ppcm-gui\n" in text and "Icon=ppcm-gui\n" in text
    assert text.startswith("[Desktop Entry]\nType=Application\n")
    assert icon.read_text().startswith("<svg")
    assert install(tmp_path, exec_cmd="x")[0] == entry  # again: replaced, not duplicated

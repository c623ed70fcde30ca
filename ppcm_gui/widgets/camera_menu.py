"""View > Camera: the operator switches the console's camera (through the camera service).

A mixin of the main window. The window never opens a camera itself: it asks the app's
:class:`~ppcm_gui.console.camera_service.CameraService`, which owns the one camera thread.
"""

from __future__ import annotations

from PySide6.QtWidgets import QInputDialog

from ppcm_gui.console.camera_service import SPEC_HELP, camera_choices, menu_key


class CameraMenu:
    @property
    def camera_spec(self) -> str:
        """The camera in use, else the one saved from the last start."""
        return self.camera.spec or str(self.settings.value("camera/spec", "") or "")

    def set_camera(self, spec: str) -> bool:
        """Switch the camera (View > Camera); the choice is saved for the next start."""
        try:
            self.camera.open(spec)
        except Exception as exc:  # a camera failure must never stop the console
            self.statusBar().showMessage(f"camera {spec}: {exc}", 15000)
            self.show_problem("Camera not opened", str(exc))
            self._check_camera_action()
            return False
        self.settings.setValue("camera/spec", spec)
        self._check_camera_action()
        return True

    def refresh_camera_menu(self) -> None:
        """Test pattern, simulated scenes, the cameras the OS reports now, and "Other…"."""
        menu = self.camera_menu
        for act in self.camera_group.actions():
            self.camera_group.removeAction(act)
        menu.clear()
        self.camera_actions = {}
        entries = camera_choices(self.camera_spec)
        for spec, label in entries.choices:
            act = menu.addAction(label, lambda spec=spec: self.set_camera(spec))
            act.setCheckable(True)
            self.camera_group.addAction(act)
            self.camera_actions[spec] = act
        if not entries.devices_found:
            none = menu.addAction("(no camera device found)")
            none.setEnabled(False)
        menu.addSeparator()
        menu.addAction("Other: URL, file or GStreamer pipeline…", self._ask_camera)
        self._check_camera_action()

    def _ask_camera(self) -> None:
        text, ok = QInputDialog.getText(
            self, "Camera", f"Camera: {SPEC_HELP}", text=self.camera_spec or "rtsp://"
        )
        if ok and text.strip():
            self.set_camera(text.strip())

    def _check_camera_action(self) -> None:
        act = self.camera_actions.get(menu_key(self.camera_spec))
        if act is not None:
            act.setChecked(True)
        elif self.camera_group.checkedAction() is not None:
            self.camera_group.checkedAction().setChecked(False)

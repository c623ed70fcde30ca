"""The cameras the operating system reports, for the camera menu."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True, slots=True)
class CameraDevice:
    """A camera the OS reports: ``spec`` for ``--camera`` / the settings, ``label`` to show."""

    spec: str
    label: str


def list_cameras(
    sysfs: Path = Path("/sys/class/video4linux"), probe: int = 4
) -> list[CameraDevice]:
    """Video capture devices with their names where the OS gives them.

    Linux: V4L2's sysfs (name, and only the first node of each device: the others carry
    metadata). Elsewhere OpenCV gives no names, so indices 0..probe-1 are tried briefly.
    """
    if sys.platform.startswith("linux"):
        return _v4l2_devices(sysfs)
    import cv2  # only here: OpenCV gives no names, so indices are tried

    found = []
    for index in range(probe):  # pragma: no cover - platform branch
        cap = cv2.VideoCapture(index)
        try:
            if cap.isOpened():
                found.append(CameraDevice(str(index), f"Camera {index}"))
        finally:
            cap.release()
    return found


def _v4l2_devices(sysfs: Path) -> list[CameraDevice]:
    out: list[CameraDevice] = []
    if not sysfs.is_dir():
        return out
    for node in sorted(sysfs.glob("video*"), key=lambda p: _natural(p.name)):
        try:
            name = (node / "name").read_text(encoding="utf-8", errors="replace").strip()
            index = (node / "index").read_text().strip() if (node / "index").exists() else "0"
        except OSError:
            continue
        if index != "0":
            continue
        number = node.name[len("video") :]
        if not number.isdigit():
            continue
        out.append(CameraDevice(number, f"{name or 'camera'} (/dev/{node.name})"))
    return out


def _natural(name: str) -> tuple[str, int]:
    digits = name.lstrip("abcdefghijklmnopqrstuvwxyz")
    return (name[: len(name) - len(digits)], int(digits) if digits.isdigit() else -1)

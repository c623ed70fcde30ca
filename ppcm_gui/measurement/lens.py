"""Which lens the console measures and undistorts with: the calibration store first.

A camera's stored calibration (``calibration_store``, keyed by the camera spec as its name and
an empty serial unless the driver reports one) wins. The simulated endoscope (spec ``sim`` or
``sim:<scene>``) renders with the published borescope lens of ``core.camera_model``, so without a
stored calibration the console uses that one and says so; a real camera without a
calibration has none (measurement and undistortion are refused with the reason).

Also the capture side of undistortion: :class:`UndistortedCapture` turns a raw frame into the
image to save plus the sidecar entry that says so, and names the raw file kept beside it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ppcm_gui.core.camera_model import FisheyeCamera, MountedCamera
from ppcm_gui.measurement import calibration_store
from ppcm_gui.measurement.calibration import Undistorter

RAW_SUFFIX = "_raw.png"


@dataclass(frozen=True)
class LensChoice:
    lens: MountedCamera | None
    source: str  # "calibration <file>", "simulator lens (no calibration stored)" or why none

    @property
    def ok(self) -> bool:
        return self.lens is not None


def is_simulated(spec: str) -> bool:
    s = (spec or "").strip()
    return s == "sim" or s.startswith("sim:")


def choose_lens(store_dir: str | os.PathLike[str], spec: str, size: tuple[int, int]) -> LensChoice:
    """The lens for camera ``spec`` whose frames are ``size`` (w, h) pixels."""
    try:
        res = calibration_store.load_for(store_dir, spec, "")
    except FileNotFoundError:
        res = None
    except ValueError as exc:  # a damaged or foreign file: say so, never guess
        return LensChoice(None, f"calibration unusable: {exc}")
    if res is not None:
        cam = res.camera if res.camera.size == size else res.camera.scaled(*size)
        path = calibration_store.calibration_path(store_dir, spec, "")
        return LensChoice(MountedCamera(cam), f"calibration {path.name} (RMS {res.rms_px:.2f} px)")
    if is_simulated(spec):
        return LensChoice(
            MountedCamera(FisheyeCamera.borescope(*size)), "simulator lens (no calibration stored)"
        )
    return LensChoice(None, f"no calibration stored for camera {spec!r}: calibrate it first")


class UndistortedCapture:
    """Undistortion of captures: the saved image, the sidecar entry and the raw file."""

    def __init__(self, choice: LensChoice, balance: float = 0.5) -> None:
        if choice.lens is None:
            raise ValueError(choice.source)
        self.choice = choice
        self.balance = balance
        self.undistort = Undistorter(choice.lens.camera, balance=balance)

    def image(self, raw: np.ndarray) -> np.ndarray:
        out: np.ndarray = self.undistort(raw)
        return out

    def sidecar(self) -> dict[str, Any]:
        """``undistortion`` entry: the saved image is a pinhole view with ``new_K``; the raw
        fisheye frame (what a re-measurement needs) is beside it with ``raw_suffix``."""
        return {
            "undistorted": True,
            "lens_source": self.choice.source,
            "lens": self.undistort.camera.to_dict(),
            "balance": self.balance,
            "new_K": np.asarray(self.undistort.new_K, dtype=float).tolist(),
            "raw_suffix": RAW_SUFFIX,
        }

    @staticmethod
    def save_raw(image_path: str | os.PathLike[str], raw: np.ndarray) -> Path:
        """Write the raw frame beside the capture (temp file + rename)."""
        p = Path(image_path)
        out = p.with_name(p.stem + RAW_SUFFIX)
        ok, buf = cv2.imencode(
            ".png", np.ascontiguousarray(raw[..., ::-1] if raw.ndim == 3 else raw)
        )
        if not ok:
            raise OSError(f"could not encode the raw frame for {out}")
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_bytes(buf.tobytes())
        os.replace(tmp, out)
        return out


def raw_image_path(image_path: str | os.PathLike[str], sidecar: dict[str, Any]) -> Path:
    """The raw (distorted) frame of a capture: itself unless the sidecar says undistorted."""
    p = Path(image_path)
    entry = sidecar.get("undistortion")
    if isinstance(entry, dict) and entry.get("undistorted"):
        return p.with_name(p.stem + str(entry.get("raw_suffix", RAW_SUFFIX)))
    return p

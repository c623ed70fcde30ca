"""Simulated tip endoscope: what the 1280x720, 120 deg, 10-120 mm depth-of-field camera sees.

Rendering is a small deferred renderer built on OpenCV + numpy, sized for ~30 frames/s on one core:

1. Blade plates are split into sub-quads, projected with the lens model and rasterised
   far-to-near with ``cv2.fillConvexPoly`` into a blade-id buffer (painter's algorithm).
2. Per pixel the exact ray/plate intersection of the id's blade gives depth, incidence and the
   plate coordinates that look up the blade's own texture (seeded surface detail and the scene's
   ground-truth defects painted in). Hub and casing are exact ray/cylinder intersections; the
   nearest surface wins, so raster errors only ever cost a pixel at a blade's edge.
3. Lighting is the tip LED at the camera: inverse-square falloff, Lambert plus a coaxial specular
   lobe modulated by the machining marks; vignetting; a stateless auto-gain; display gamma.
4. Depth of field: sharp inside [10, 120] mm, Gaussian blur growing outside it, made by blending
   two pre-blurred layers by a per-pixel blur map. Then upscale and seeded sensor noise.

Lens: OpenCV's fisheye model (``ppcm_gui.core.camera_model``: equidistant base with the
Kannala-Brandt k1..k4 distortion), ``fov_deg`` is the **diagonal** field of view; a calibration
can recover it (``intrinsics()`` is the truth). Camera frame: looks along +z, image x = camera +x
(right), image down = camera +y (OpenCV convention), so image "up" is camera -y. Poses are the tip
frame in the base (port) frame; the camera frame is ``pose @ camera_mount`` (identity unless a
mount is given, so by default a pose is the camera frame).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ppcm_gui.core.camera_model import FisheyeCamera, MountedCamera
from ppcm_gui.devices.sim.endoscope_camera import SimulatedCamera, look_at
from ppcm_gui.devices.sim.endoscope_post import add_noise, depth_of_field, expose, make_noise
from ppcm_gui.devices.sim.endoscope_raster import check_pose, cylinders, rasterise
from ppcm_gui.devices.sim.endoscope_textures import (
    MIP_LEVELS,
    TILE_CHORD,
    TILE_SPAN,
    blade_texture,
    build_atlas,
    cylinder_noise,
    defect_pixel,
)
from ppcm_gui.devices.sim.scene import Scene

__all__ = [
    "TILE_CHORD",
    "TILE_SPAN",
    "EndoscopeRenderer",
    "SimulatedCamera",
    "blade_texture",
    "defect_pixel",
    "look_at",
]

_CAMBER = 0.35  # rad: shading-normal turn from mid-chord to either edge
_TINT = {
    "titanium": np.array([0.95, 1.0, 1.05], dtype=np.float32),
    "nickel": np.array([0.75, 0.92, 1.12], dtype=np.float32),
}


def _pose_key(r_ce: np.ndarray, t_ce: np.ndarray) -> bytes:
    """Cache key of a camera pose, quantised (1e-9 rotation, 1e-6 mm): a still probe's pose
    jitters at rounding level, and a change below that cannot move a pixel."""
    return np.concatenate([np.round(r_ce.ravel(), 9), np.round(t_ce, 6)]).tobytes()


class EndoscopeRenderer:
    """Renders BGR frames of a :class:`Scene` seen from a tip pose; deterministic per seed."""

    def __init__(
        self,
        scene: Scene,
        *,
        width: int = 1280,
        height: int = 720,
        fov_deg: float = 120.0,
        seed: int = 0,
        internal_scale: float = 0.5,
        focus_range_mm: tuple[float, float] = (10.0, 120.0),
        noise_sigma: float = 2.0,
        led_power: float = 1.0,
        camera: FisheyeCamera | None = None,
        camera_mount: np.ndarray | None = None,
        cache: bool = True,
    ) -> None:
        if not (isinstance(width, int) and 16 <= width <= 8192):
            raise ValueError(f"width = {width!r}: out of range, allowed integer [16, 8192]")
        if not (isinstance(height, int) and 16 <= height <= 8192):
            raise ValueError(f"height = {height!r}: out of range, allowed integer [16, 8192]")
        if not 10.0 <= fov_deg <= 200.0:
            raise ValueError(f"fov_deg = {fov_deg!r}: out of range, allowed [10, 200]")
        if not 0.1 <= internal_scale <= 1.0:
            raise ValueError(f"internal_scale = {internal_scale!r}: out of range, allowed [0.1, 1]")
        near, far = focus_range_mm
        if not 0.0 < near < far:
            raise ValueError(f"focus_range_mm = {focus_range_mm!r}: need 0 < near < far")
        if not 0.0 <= noise_sigma <= 50.0:
            raise ValueError(f"noise_sigma = {noise_sigma!r}: out of range, allowed [0, 50]")
        if not 0.0 < led_power <= 100.0:
            raise ValueError(f"led_power = {led_power!r}: out of range, allowed (0, 100]")
        self.scene = scene
        self.width, self.height = width, height
        self.fov_deg = float(fov_deg)
        self.seed = int(seed)
        self.focus_range_mm = (float(near), float(far))
        self.noise_sigma = float(noise_sigma)
        self.led_power = float(led_power)
        self._w = max(16, round(width * internal_scale))
        self._h = max(16, round(height * internal_scale))
        self._scale = self._w / width  # internal px per output px
        if camera is None:
            camera = FisheyeCamera.borescope(width, height, fov_deg)
        elif camera.size != (width, height):
            raise ValueError(f"camera size {camera.size}: must be the output size {width, height}")
        else:
            self.fov_deg = 2.0 * math.degrees(camera.field_angle_max())
        self.camera = camera
        mount = np.eye(4) if camera_mount is None else check_pose(camera_mount)
        self.mount = MountedCamera(camera, mount)
        self._cam = camera.scaled(self._w, self._h)  # the lens on the internal pixel grid
        self.focal_px = self._cam.focal_px  # internal resolution
        self._rays, self._vignette = self._make_rays(self._cam)
        self._vignette_flat = self._vignette.reshape(-1)
        self._rays_t = np.ascontiguousarray(self._rays.T)  # (3, h*w) planar
        self._low_size = ((self._w + 1) // 2, (self._h + 1) // 2)  # what cv2.pyrDown makes
        rays_low, _ = self._make_rays(self._cam.scaled(*self._low_size))
        self._rays_low_t = np.ascontiguousarray(rays_low.T)
        self._rub_bands = [
            (st.axial_mm - st.axial_half_extent_mm, st.axial_mm + st.axial_half_extent_mm)
            for st in scene.stages
            if st.kind == "rotor"
        ]
        self._atlas, self._tile_geom = build_atlas(scene, self.seed)
        b = scene.blades
        # Texel size (mm) of each blade's level-0 tile: picks the mip level per frame.
        self._texel_mm = np.maximum(2 * b.half_span / TILE_SPAN, 2 * b.half_chord / TILE_CHORD)
        self._cyl_noise = cylinder_noise(self.seed)
        self._noise = make_noise(self.seed, self.noise_sigma, width, height)
        # Per-pose caches (see render): the probe is held still for most of an inspection and
        # the whole survey, so the hub/casing pass and, while no blade moves, the whole frame
        # before the noise are reused. One entry each, replaced whole (thread-safe to read).
        self.cache = bool(cache)
        self._static: tuple[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        self._frame: tuple[bytes, object, np.ndarray] | None = None

    # ----------------------------------------------------------------- setup

    @staticmethod
    def _make_rays(cam: FisheyeCamera) -> tuple[np.ndarray, np.ndarray]:
        """Unit ray per pixel centre (h*w, 3) of the lens, and the vignetting map."""
        u, v = np.meshgrid(
            np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64)
        )
        rays = cam.unproject(np.stack([u, v], axis=-1)).reshape(-1, 3)
        theta = np.arccos(np.clip(rays[:, 2], -1.0, 1.0)).reshape(cam.height, cam.width)
        # Natural cos^4 falloff is too strong for a fisheye design; endoscope lenses keep ~40 %
        # at the corner of the field.
        vig = 0.35 + 0.65 * np.cos(np.clip(theta, 0, math.pi / 2)) ** 1.5
        return rays.astype(np.float32), vig.astype(np.float32)

    def _texture_rows(self, dist: np.ndarray) -> np.ndarray:
        """Per-blade rows (half chord, x0 + sx, sx, y0 + sy, sy) of this frame's texture lookup.

        The mip level is chosen per blade from its distance: texels per internal pixel at
        the blade centre, so far blades do not alias (sparkle) and near ones stay sharp.
        """
        b = self.scene.blades
        footprint = dist / self.focal_px / self._texel_mm
        level = np.clip(np.rint(np.log2(np.maximum(footprint, 1e-6))), 0, MIP_LEVELS - 1)
        g = self._tile_geom[level.astype(np.int64), np.arange(len(b))]  # (B, 4)
        sx, sy = 0.5 * (g[:, 2] - 1), 0.5 * (g[:, 3] - 1)
        return np.stack([b.half_chord, g[:, 0] + sx, sx, g[:, 1] + sy, sy], axis=0).astype(
            np.float32
        )

    # ----------------------------------------------------------------- projection

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Output-pixel coordinates (N, 2) of camera-frame points (the lens model, OpenCV
        pixel convention: pixel (0, 0) is centred on (0, 0))."""
        return self.camera.project(np.asarray(points_cam, dtype=np.float64))

    def intrinsics(self) -> MountedCamera:
        """Ground truth of the lens (K, D, output size) and of the camera-to-tip transform."""
        return self.mount

    def _project_internal(self, p: np.ndarray) -> np.ndarray:
        return self._cam.project(p)

    # ----------------------------------------------------------------- render

    def render(
        self, tip_pose: np.ndarray, t: float = 0.0, *, index: int | None = None
    ) -> np.ndarray:
        """One (H, W, 3) uint8 BGR frame. ``tip_pose``: 4x4 camera frame in the base frame.

        The noise pattern is chosen by ``index`` (frame number), default ``round(30 t)``, so the
        same seed, pose and index always give the same image.
        """
        if index is None:
            index = round(30.0 * t)
        r_ce, t_ce = self._engine_to_camera(tip_pose)
        blades = self.scene.blades  # a turning tool swaps the whole object when blades move
        key = _pose_key(r_ce, t_ce)
        hit = self._frame
        if self.cache and hit is not None and hit[0] == key and hit[1] is blades:
            return self._add_noise(hit[2], int(index))
        ids = rasterise(
            self.scene, r_ce, t_ce, self._project_internal, (self._w, self._h), self.fov_deg
        )
        depth, albedo, shade = self._shade(ids, r_ce, t_ce)
        img = expose(albedo, shade)
        img = depth_of_field(img, depth, self.focus_range_mm, self._scale)
        if (self._w, self._h) != (self.width, self.height):
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        if self.cache:
            self._frame = (key, blades, img)
        return self._add_noise(img, int(index))

    def labels(self, tip_pose: np.ndarray) -> np.ndarray:
        """Ground truth per pixel at the internal resolution: the flat blade index
        (:meth:`Scene.blade_id`) each pixel shows, -1 for hub, casing or nothing."""
        r_ce, t_ce = self._engine_to_camera(tip_pose)
        out = np.full(self._h * self._w, -1, dtype=np.int32)
        sel, k = self._shade(
            rasterise(
                self.scene, r_ce, t_ce, self._project_internal, (self._w, self._h), self.fov_deg
            ),
            r_ce,
            t_ce,
            labels=True,
        )
        out[sel] = k
        return out.reshape(self._h, self._w)

    def internal_ray(self, ix: int, iy: int) -> np.ndarray:
        """Camera-frame unit ray through the centre of internal pixel (ix, iy) (see labels)."""
        if not (0 <= ix < self._w and 0 <= iy < self._h):
            raise ValueError(
                f"pixel ({ix}, {iy}): out of range, allowed [0, {self._w}) x [0, {self._h})"
            )
        ray: np.ndarray = self._rays[iy * self._w + ix].astype(np.float64)
        return ray

    @property
    def internal_size(self) -> tuple[int, int]:
        """(width, height) the scene is shaded at before the upscale to the output size."""
        return self._w, self._h

    def _engine_to_camera(self, tip_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pose = check_pose(tip_pose) @ self.mount.T_tip_camera
        r_cb = pose[:3, :3].T
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r_cb, -r_cb @ pose[:3, 3]
        m = m @ self.scene.T_base_engine
        return m[:3, :3], m[:3, 3]

    def _shade(
        self, ids: np.ndarray, r_ce: np.ndarray, t_ce: np.ndarray, labels: bool = False
    ) -> tuple[np.ndarray, ...]:
        """Per-pixel depth (optical axis, mm; FAR = nothing), surface (display-encoded
        uint8 BGR albedo + gloss) and linear irradiance (LED falloff, lighting, vignetting).
        With ``labels``: only (pixel indices, blade indices) of the blade pixels.

        Per-pixel data is planar (one contiguous row per quantity): numpy is ~5x faster on
        contiguous rows than on interleaved columns, and ``np.take`` ~6x faster than indexing.
        """
        sc = self.scene
        h, w = self._h, self._w
        depth_t, cos_i, surf = (a.copy() for a in self._static_pass(r_ce, t_ce))
        flat = ids.reshape(-1)
        sel = np.flatnonzero(flat)
        if labels and not sel.size:
            return sel, sel
        if sel.size:
            b = sc.blades
            cn = b.center @ r_ce.T + t_ce
            hs, hc = b.half_span[:, None], b.half_chord[:, None]
            nn = b.normal @ r_ce.T
            un = b.span_dir @ r_ce.T / hs  # scaled: plate coordinates come out in [-1, 1]
            vn = b.chord_dir @ r_ce.T / hc
            table = np.concatenate(
                [
                    nn.T,
                    un.T,
                    vn.T,
                    np.einsum("ij,ij->i", nn, cn)[None],
                    np.einsum("ij,ij->i", un, cn)[None],
                    np.einsum("ij,ij->i", vn, cn)[None],
                    self._texture_rows(np.linalg.norm(cn, axis=1)),
                ],
                axis=0,
            ).astype(np.float32)  # (17, B)
            kk = flat[sel] - 1
            per = np.take(table, kk, axis=1)  # (17, M)
            dx, dy, dz = np.take(self._rays_t, sel, axis=1)
            den = dx * per[0] + dy * per[1] + dz * per[2]
            with np.errstate(divide="ignore", invalid="ignore"):
                tb = per[9] / den
            a = tb * (dx * per[3] + dy * per[4] + dz * per[5]) - per[10]  # span, -1 hub .. 1 tip
            dv = dx * per[6] + dy * per[7] + dz * per[8]
            bb = tb * dv - per[11]  # chord, -1 LE .. 1 TE
            ok = (tb > 0) & (np.abs(a) <= 1.002) & (np.abs(bb) <= 1.002)
            ok &= tb < np.take(depth_t, sel)
            if labels:
                return sel[ok], kk[ok]
            # Camber for the shading only: the normal turns by +-_CAMBER over the chord, which
            # moves the LED highlight into a spanwise band as on a real aerofoil.
            beta = _CAMBER * bb
            cos_b = np.abs(den * (1.0 - 0.5 * beta * beta) + (dv * per[12]) * beta)
            mx = per[13] + per[14] * bb
            my = per[15] - per[16] * a
            if not ok.all():
                sel, tb, cos_b, mx, my = (x[ok] for x in (sel, tb, cos_b, mx, my))
            depth_t[sel] = tb
            cos_i[sel] = cos_b
            mapx: np.ndarray = np.full(h * w, -8.0, dtype=np.float32)
            mapy: np.ndarray = np.full(h * w, -8.0, dtype=np.float32)
            mapx[sel] = mx
            mapy[sel] = my
            mapx, mapy = mapx.reshape(h, w), mapy.reshape(h, w)
            mask: np.ndarray = np.zeros(h * w, dtype=np.uint8)
            mask[sel] = 1
            mask = mask.reshape(h, w)
            m1, m2 = cv2.convertMaps(mapx, mapy, cv2.CV_16SC2)
            lin = cv2.INTER_LINEAR
            cv2.copyTo(cv2.remap(self._atlas, m1, m2, lin), mask, surf)

        np.clip(cos_i, 0.0, 1.0, out=cos_i)
        spec = cv2.pow(cos_i, 60.0).ravel()
        # LED at the camera: irradiance ~ P cos / t^2; coaxial view, so the half vector is the
        # view ray. 1.0 at 30 mm and normal incidence.
        shade = np.float32(self.led_power * 900.0) / (depth_t * depth_t)
        shade *= 0.5 * cos_i + 0.01 + np.float32(2.5 / 255.0) * surf[..., 3].ravel() * spec
        shade *= self._vignette_flat
        depth_z = depth_t * self._rays_t[2]
        return depth_z.reshape(h, w), surf, shade.reshape(h, w)

    def _static_pass(
        self, r_ce: np.ndarray, t_ce: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Hub and casing (they never move): flat depth, incidence and the 4-channel surface
        buffer, cached for the last pose (callers copy before writing blades into them)."""
        key = _pose_key(r_ce, t_ce)
        hit = self._static
        if self.cache and hit is not None and hit[0] == key:
            return hit[1]
        sc = self.scene
        h, w = self._h, self._w
        # Hub and casing are smooth: solve them at half resolution, upsample in one go.
        o_e = (-r_ce.T @ t_ce).astype(np.float32)
        d_e = r_ce.T.astype(np.float32) @ self._rays_low_t  # (3, n) camera -> engine
        lw, lh = self._low_size
        cyl = cv2.resize(
            cylinders(sc, self._cyl_noise, self._rub_bands, o_e, d_e).reshape(lh, lw, 3),
            (w, h),
            interpolation=cv2.INTER_LINEAR,
        )
        depth_t = np.ascontiguousarray(cyl[..., 0]).reshape(-1)
        cos_i = np.ascontiguousarray(cyl[..., 1]).reshape(-1)
        base = cyl[..., 2]
        tint = _TINT[sc.finish] * 255.0
        # BGR albedo and gloss in one 4-channel buffer: one texture lookup fills both.
        surf = cv2.merge(
            [cv2.convertScaleAbs(base, alpha=float(c)) for c in tint]
            + [np.full((h, w), round(0.15 * 255), dtype=np.uint8)]
        )

        out = (depth_t, cos_i, surf)
        if self.cache:
            self._static = (key, out)
        return out

    def _add_noise(self, img: np.ndarray, index: int) -> np.ndarray:
        return add_noise(img, index, self.seed, self.noise_sigma, self._noise)

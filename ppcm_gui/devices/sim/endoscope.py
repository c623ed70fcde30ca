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

Lens: equidistant fisheye (``r = f θ``), ``fov_deg`` is the **diagonal** field of view. Camera
frame: looks along +z, image x = camera +x (right), image down = camera +y (OpenCV convention), so
image "up" is camera -y. Poses are the camera frame in the base (port) frame.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import cv2
import numpy as np

from ppcm_gui.devices.sim.scene import Defect, Scene, Stage

TILE_SPAN = 224  # texture rows per blade (tip at row 0)
TILE_CHORD = 128  # texture columns per blade (leading edge at column 0)
_PAD = 2
_MIP_LEVELS = 4
_FINE = (4, 2)  # sub-quads per blade (span, chord) when it is near enough to curve visibly
_CAMBER = 0.35  # rad: shading-normal turn from mid-chord to either edge
_FAR = np.float32(1e4)  # mm: "no surface" depth
_TINT = {
    "titanium": np.array([0.95, 1.0, 1.05], dtype=np.float32),
    "nickel": np.array([0.75, 0.92, 1.12], dtype=np.float32),
}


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
        half_diag = 0.5 * math.hypot(self._w, self._h)
        self.focal_px = half_diag / math.radians(0.5 * fov_deg)  # internal resolution
        self._cx, self._cy = 0.5 * self._w, 0.5 * self._h
        self._rays, self._vignette = self._make_rays(self._w, self._h, self.focal_px)
        self._vignette_flat = self._vignette.reshape(-1)
        self._rays_t = np.ascontiguousarray(self._rays.T)  # (3, h*w) planar
        self._low_size = ((self._w + 1) // 2, (self._h + 1) // 2)  # what cv2.pyrDown makes
        rays_low, _ = self._make_rays(*self._low_size, self.focal_px * 0.5)
        self._rays_low_t = np.ascontiguousarray(rays_low.T)
        self._rub_bands = [
            (st.axial_mm - st.axial_half_extent_mm, st.axial_mm + st.axial_half_extent_mm)
            for st in scene.stages
            if st.kind == "rotor"
        ]
        self._atlas, self._tile_geom = _build_atlas(scene, self.seed)
        b = scene.blades
        # Texel size (mm) of each blade's level-0 tile: picks the mip level per frame.
        self._texel_mm = np.maximum(2 * b.half_span / TILE_SPAN, 2 * b.half_chord / TILE_CHORD)
        self._cyl_noise = _cylinder_noise(self.seed)
        self._noise = self._make_noise()

    # ----------------------------------------------------------------- setup

    @staticmethod
    def _make_rays(w: int, h: int, focal_px: float) -> tuple[np.ndarray, np.ndarray]:
        """Unit ray per pixel (h*w, 3) of the equidistant lens, and the vignetting map."""
        u, v = np.meshgrid(
            np.arange(w, dtype=np.float64) + 0.5 - 0.5 * w,
            np.arange(h, dtype=np.float64) + 0.5 - 0.5 * h,
        )
        r = np.hypot(u, v)
        theta = r / focal_px
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(r > 0, np.sin(theta) / r, 1.0 / focal_px)
        rays = np.stack([u * s, v * s, np.cos(theta)], axis=-1).reshape(-1, 3)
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
        level = np.clip(np.rint(np.log2(np.maximum(footprint, 1e-6))), 0, _MIP_LEVELS - 1)
        g = self._tile_geom[level.astype(np.int64), np.arange(len(b))]  # (B, 4)
        sx, sy = 0.5 * (g[:, 2] - 1), 0.5 * (g[:, 3] - 1)
        return np.stack([b.half_chord, g[:, 0] + sx, sx, g[:, 1] + sy, sy], axis=0).astype(
            np.float32
        )

    def _make_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """Two saturating uint8 planes (positive, negative) of seeded Gaussian read noise."""
        rng = np.random.default_rng([self.seed, 0x0015E])
        shape = (self.height + 64, self.width + 64, 3)
        n = np.rint(rng.normal(0.0, self.noise_sigma, size=shape)).astype(np.int16)
        pos = np.clip(n, 0, 255).astype(np.uint8)
        neg = np.clip(-n, 0, 255).astype(np.uint8)
        return pos, neg

    # ----------------------------------------------------------------- projection

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Output-pixel coordinates (N, 2) of camera-frame points under the fisheye model."""
        uv = self._project_internal(np.asarray(points_cam, dtype=np.float64))
        return uv / self._scale

    def _project_internal(self, p: np.ndarray) -> np.ndarray:
        rr = np.hypot(p[..., 0], p[..., 1])
        th = np.arctan2(rr, p[..., 2])
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(
                rr > 1e-12, self.focal_px * th / rr, self.focal_px / np.maximum(p[..., 2], 1e-12)
            )
        return np.stack([self._cx + p[..., 0] * s, self._cy + p[..., 1] * s], axis=-1)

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
        ids = self._rasterise(r_ce, t_ce)
        depth, albedo, shade = self._shade(ids, r_ce, t_ce)
        img = self._expose(albedo, shade)
        img = self._depth_of_field(img, depth)
        if (self._w, self._h) != (self.width, self.height):
            img = cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        return self._add_noise(img, int(index))

    def labels(self, tip_pose: np.ndarray) -> np.ndarray:
        """Ground truth per pixel at the internal resolution: the flat blade index
        (:meth:`Scene.blade_id`) each pixel shows, -1 for hub, casing or nothing."""
        r_ce, t_ce = self._engine_to_camera(tip_pose)
        out = np.full(self._h * self._w, -1, dtype=np.int32)
        sel, k = self._shade(self._rasterise(r_ce, t_ce), r_ce, t_ce, labels=True)
        out[sel] = k
        return out.reshape(self._h, self._w)

    def internal_ray(self, ix: int, iy: int) -> np.ndarray:
        """Camera-frame unit ray through the centre of internal pixel (ix, iy) (see labels)."""
        if not (0 <= ix < self._w and 0 <= iy < self._h):
            raise ValueError(
                f"pixel ({ix}, {iy}): out of range, allowed [0, {self._w}) x [0, {self._h})"
            )
        return self._rays[iy * self._w + ix].astype(np.float64)

    @property
    def internal_size(self) -> tuple[int, int]:
        """(width, height) the scene is shaded at before the upscale to the output size."""
        return self._w, self._h

    def _engine_to_camera(self, tip_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pose = _check_pose(tip_pose)
        r_cb = pose[:3, :3].T
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r_cb, -r_cb @ pose[:3, 3]
        m = m @ self.scene.T_base_engine
        return m[:3, :3], m[:3, 3]

    def _rasterise(self, r_ce: np.ndarray, t_ce: np.ndarray) -> np.ndarray:
        """Blade-id buffer (h, w) int32, 0 = no blade; sub-quads painted far to near."""
        b = self.scene.blades
        c = b.center @ r_ce.T + t_ce
        u = b.span_dir @ r_ce.T * b.half_span[:, None]
        v = b.chord_dir @ r_ce.T * b.half_chord[:, None]
        dist = np.linalg.norm(c, axis=1)
        size = np.linalg.norm(u, axis=1) + np.linalg.norm(v, axis=1)
        # Cull blades entirely behind the camera or far outside the field (bounding sphere).
        cos_half = math.cos(min(math.pi, math.radians(0.5 * self.fov_deg) + 0.2))
        ang_ok = c[:, 2] + size >= cos_half * np.maximum(dist - size, 0.0)
        keep = (c[:, 2] + size > 0.05) & ang_ok
        fine = keep & (size > 0.25 * dist)  # subtends > ~28 deg: fisheye-curved edges matter
        polys, kids = [], []
        for mask, (ns, nc) in ((keep & ~fine, (1, 1)), (fine, _FINE)):
            idx = np.flatnonzero(mask)
            if idx.size == 0:
                continue
            ga = np.linspace(-1.0, 1.0, ns + 1)
            gb = np.linspace(-1.0, 1.0, nc + 1)
            g = (
                c[idx, None, None, :]
                + ga[None, :, None, None] * u[idx, None, None, :]
                + gb[None, None, :, None] * v[idx, None, None, :]
            )  # (n, ns+1, nc+1, 3)
            q = np.stack([g[:, :-1, :-1], g[:, 1:, :-1], g[:, 1:, 1:], g[:, :-1, 1:]], axis=3)
            polys.append(q.reshape(-1, 4, 3))
            kids.append(np.repeat(idx + 1, ns * nc))
        ids = np.zeros((self._h, self._w), dtype=np.int32)
        if not polys:
            return ids
        quad = np.concatenate(polys)
        kid = np.concatenate(kids)
        eps = 0.05
        front = quad[:, :, 2].min(axis=1) > eps
        depth = np.linalg.norm(quad.mean(axis=1), axis=1)
        uv = self._project_internal(quad[front])  # (Q, 4, 2)
        lo, hi = uv.min(axis=1), uv.max(axis=1)
        vis = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < self._w) & (lo[:, 1] < self._h)
        fidx = np.flatnonzero(front)[vis]
        pts = np.rint(uv[vis] * 4.0).astype(np.int32)
        items = list(zip((-depth[fidx]).tolist(), kid[fidx].tolist(), pts, strict=True))
        lim = 16.0 * max(self._w, self._h)
        for qi in np.flatnonzero(~front & (quad[:, :, 2].max(axis=1) > eps)):
            clipped = _clip_near(quad[qi], eps)
            if clipped is None:
                continue
            puv = np.clip(self._project_internal(clipped), -lim, lim)
            items.append((-float(depth[qi]), int(kid[qi]), np.rint(puv * 4.0).astype(np.int32)))
        items.sort(key=lambda it: it[0])
        fill = cv2.fillConvexPoly
        for _, k, p in items:
            fill(ids, p, k, cv2.LINE_8, 2)
        return ids

    def _shade(self, ids: np.ndarray, r_ce: np.ndarray, t_ce: np.ndarray, labels: bool = False):
        """Per-pixel depth (optical axis, mm; _FAR = nothing), surface (display-encoded
        uint8 BGR albedo + gloss) and linear irradiance (LED falloff, lighting, vignetting).
        With ``labels``: only (pixel indices, blade indices) of the blade pixels.

        Per-pixel data is planar (one contiguous row per quantity): numpy is ~5x faster on
        contiguous rows than on interleaved columns, and ``np.take`` ~6x faster than indexing.
        """
        sc = self.scene
        h, w = self._h, self._w
        # Hub and casing are smooth: solve them at half resolution, upsample in one go.
        o_e = (-r_ce.T @ t_ce).astype(np.float32)
        d_e = r_ce.T.astype(np.float32) @ self._rays_low_t  # (3, n) camera -> engine
        lw, lh = self._low_size
        cyl = cv2.resize(
            self._cylinders(o_e, d_e).reshape(lh, lw, 3), (w, h), interpolation=cv2.INTER_LINEAR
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
            mapx = np.full(h * w, -8.0, dtype=np.float32)
            mapy = np.full(h * w, -8.0, dtype=np.float32)
            mapx[sel] = mx
            mapy[sel] = my
            mapx, mapy = mapx.reshape(h, w), mapy.reshape(h, w)
            mask = np.zeros(h * w, dtype=np.uint8)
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

    def _cylinders(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Nearest hub/casing hit per (planar) ray, as (n, 3) float32 rows of distance
        (_FAR = none), incidence cosine and display-encoded grey albedo (0..1)."""
        sc = self.scene
        n = d.shape[1]
        dx, dy, dz = d
        a = np.maximum(dy * dy + dz * dz, np.float32(1e-12))
        bq = o[1] * dy + o[2] * dz
        c0 = float(o[1] ** 2 + o[2] ** 2)
        out = np.zeros((n, 3), dtype=np.float32)
        t_best = np.full(n, _FAR, dtype=np.float32)
        rc = sc.casing_radius_mm
        disc = bq * bq - a * np.float32(c0 - rc * rc)
        sq = np.sqrt(np.maximum(disc, 0.0))
        pz_axis = sc.T_engine_base[:3, 2].astype(np.float32)
        p0 = sc.T_engine_base[:3, 3].astype(np.float32)
        r2_port = np.float32(0.25 * sc.port.diameter_mm**2)
        for tc in ((-bq - sq) / a, (-bq + sq) / a):
            cand = (disc >= 0) & (tc > 1e-4) & (t_best >= _FAR)
            # Inside the port hole: the ray leaves the engine there (planar test).
            rx = (o[0] - p0[0]) + tc * dx
            ry = (o[1] - p0[1]) + tc * dy
            rz = (o[2] - p0[2]) + tc * dz
            along = rx * pz_axis[0] + ry * pz_axis[1] + rz * pz_axis[2]
            hole = (rx * rx + ry * ry + rz * rz - along * along < r2_port) & (
                np.abs(along) < sc.port.diameter_mm
            )
            cand &= ~hole
            t_best[cand] = tc[cand]
        is_hub = np.zeros(n, dtype=bool)
        rh = sc.hub_radius_mm
        if rh > 0 and c0 > rh * rh:
            disc = bq * bq - a * np.float32(c0 - rh * rh)
            th = (-bq - np.sqrt(np.maximum(disc, 0.0))) / a
            x = o[0] + th * dx
            h0, h1 = sc.hub_extent_mm
            is_hub = (disc >= 0) & (th > 1e-4) & (x >= h0) & (x <= h1) & (th < t_best)
            t_best[is_hub] = th[is_hub]
        hit = t_best < _FAR
        tt = np.where(hit, t_best, 0.0)
        px = o[0] + tt * dx
        py = o[1] + tt * dy
        pz = o[2] + tt * dz
        rho = np.maximum(np.hypot(py, pz), 1e-6)
        # Procedural metal: circumferential turning marks, darker rub bands over the rotors.
        noise = self._cyl_noise
        nv, nu = noise.shape
        fu = px * np.float32(4.0)  # 0.25 mm per texel along the axis, linear in between
        iu0 = np.floor(fu)
        frac = fu - iu0
        iu = iu0.astype(np.int32) % nu
        iv = (np.arctan2(pz, py) * (nv / (2 * math.pi))).astype(np.int32) % nv
        row = iv * nu
        flat_noise = noise.ravel()
        base = np.take(flat_noise, row + iu) * (1.0 - frac)
        base += np.take(flat_noise, row + (iu + 1) % nu) * frac
        base *= np.where(is_hub, np.float32(0.45), np.float32(0.42))
        for lo, hi in self._rub_bands:
            base[(px > lo) & (px < hi) & ~is_hub] *= np.float32(0.8)
        base[~hit] = 0.0
        out[:, 0] = t_best
        out[:, 1] = np.abs(dy * py + dz * pz) / rho
        out[:, 2] = base
        return out

    def _expose(self, surf: np.ndarray, shade: np.ndarray) -> np.ndarray:
        """Stateless auto-gain on the bright end, display gamma, uint8.

        Albedo is stored display-encoded, so only the one-channel irradiance needs the
        gamma: (a_lin s)^(1/2.2) = a_disp s^(1/2.2).
        """
        lum = (surf[::8, ::8, :3].max(axis=2).astype(np.float32) * (1.0 / 255.0)) ** 2.2
        lum = (lum * shade[::8, ::8]).ravel()
        q = int(0.985 * (lum.size - 1))
        p = float(np.partition(lum, q)[q])
        gain = float(np.clip(0.85 / max(p, 1e-9), 0.01, 4.0))
        sg = cv2.pow(cv2.multiply(shade, gain), 1.0 / 2.2)
        out = cv2.multiply(surf, cv2.merge([sg, sg, sg, sg]), dtype=cv2.CV_8U)
        return cv2.cvtColor(out, cv2.COLOR_BGRA2BGR)

    def _depth_of_field(self, img: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Blend the sharp frame with a blurred one whose strength follows the depth.

        Everything blurred is made at half resolution (pyrDown already blurs by ~1 px): there
        the medium and strong blur are mixed by the blur map, then one upsample and one blend
        with the sharp frame.
        """
        near, far = self.focus_range_mm
        lw, lh = self._low_size
        d = cv2.resize(depth, (lw, lh), interpolation=cv2.INTER_NEAREST)
        # Sigma in output px: 8 px at 200 mm (80 mm beyond a 120 mm far limit), 6 px at 0 mm.
        k_far = self._scale * 8.0 / (2.0 / 3.0 * far)
        k_near = self._scale * 6.0 / near
        sig = np.maximum(np.maximum((d - far) * k_far, (near - d) * k_near), 0.0)
        if float(sig.max()) <= 0.05:
            return img
        # Erode first: an in-focus edge in front of a blurred background must stay sharp.
        sig = cv2.blur(cv2.erode(np.minimum(sig, 8.0), np.ones((5, 5), np.uint8)), (3, 3))
        s1, s2 = 1.2, 3.8  # internal-px sigma of the two blurred layers
        small = cv2.pyrDown(img)
        w2 = np.clip((sig - s1) * (1.0 / (s2 - s1)), 0.0, 1.0)
        blurred = cv2.blendLinear(small, cv2.GaussianBlur(small, (0, 0), 1.8), 1.0 - w2, w2)
        size = (self._w, self._h)
        blurred = cv2.resize(blurred, size, interpolation=cv2.INTER_LINEAR)
        w1 = cv2.resize(np.clip(sig * (1.0 / s1), 0.0, 1.0), size, interpolation=cv2.INTER_LINEAR)
        return cv2.blendLinear(img, blurred, 1.0 - w1, w1)

    def _add_noise(self, img: np.ndarray, index: int) -> np.ndarray:
        if self.noise_sigma <= 0:
            return img
        rng = np.random.default_rng([self.seed, index & 0x7FFFFFFF])
        ox1, oy1, ox2, oy2 = (int(v) for v in rng.integers(0, 64, size=4))
        pos, neg = self._noise
        hh, ww = self.height, self.width
        out = cv2.add(img, pos[oy1 : oy1 + hh, ox1 : ox1 + ww])
        return cv2.subtract(out, neg[oy2 : oy2 + hh, ox2 : ox2 + ww])


def _check_pose(tip_pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(tip_pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"tip_pose: expected a finite 4x4 matrix, got shape {pose.shape}")
    r = pose[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > 1e-3 or np.linalg.det(r) < 0:
        raise ValueError(
            f"tip_pose: rotation part is not a proper rotation (|RᵀR - I| = {err:.2g})"
        )
    return pose


def _clip_near(poly: np.ndarray, eps: float) -> np.ndarray | None:
    """Sutherland-Hodgman clip of a 3D polygon to z >= eps."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= eps, b[2] >= eps
        if ina:
            out.append(a)
        if ina != inb:
            s = (eps - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if len(out) >= 3 else None


def _periodic_blur(img: np.ndarray, sigma_x: float, sigma_y: float) -> np.ndarray:
    """Gaussian blur with wrap-around borders (the FFT is periodic; cv2 has no wrap mode)."""
    fy = np.fft.fftfreq(img.shape[0])[:, None]
    fx = np.fft.rfftfreq(img.shape[1])[None, :]
    g = np.exp(-2 * math.pi**2 * ((sigma_x * fx) ** 2 + (sigma_y * fy) ** 2))
    return np.fft.irfft2(np.fft.rfft2(img) * g, s=img.shape).astype(np.float32)


def _cylinder_noise(seed: int) -> np.ndarray:
    """Periodic (angle x axial) brightness map of casing and hub: fine turning marks that run
    round the circumference (vary along the axis, rows = angle), and slow blotches."""
    rng = np.random.default_rng([seed, 0xC71])
    n = rng.normal(0.0, 1.0, size=(512, 1024)).astype(np.float32)
    streak = _periodic_blur(n, 1.0, 12.0)
    blob = _periodic_blur(n, 40.0, 40.0)
    out = 1.0 + 0.10 * streak / (streak.std() + 1e-6) + 0.18 * blob / (blob.std() + 1e-6)
    return np.clip(out, 0.4, 1.6).astype(np.float32)


def _build_atlas(scene: Scene, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """All blade textures and their mip levels in one image.

    Returns the 4-channel atlas (display-encoded BGR albedo, gloss) and per (level, blade)
    the tile geometry ``(x0, y0, columns, rows)``. Level k is the tile shrunk 2^k times; each
    tile is padded on its own, so sampling never bleeds into a neighbour.
    """
    b = scene.blades
    n = len(b)
    by_blade: dict[int, list[Defect]] = {}
    for dfx in scene.defects:
        by_blade.setdefault(scene.blade_id(dfx.stage, dfx.blade), []).append(dfx)
    tiles = []
    for k in range(n):
        st = scene.stages[int(b.stage[k])]
        rng = np.random.default_rng([scene.seed, seed, k])
        tiles.append(blade_texture(rng, st, scene.finish, by_blade.get(k, [])))
    geom = np.zeros((_MIP_LEVELS, n, 4), dtype=np.float64)
    blocks, y_off, width = [], 0, 0
    for lev in range(_MIP_LEVELS):
        tc, ts = TILE_CHORD >> lev, TILE_SPAN >> lev
        th, tw = ts + 2 * _PAD, tc + 2 * _PAD
        cols = max(1, min(n, 4096 // tw))
        rows = (n + cols - 1) // cols
        block = np.zeros((rows * th, cols * tw, 4), dtype=np.uint8)
        for k, tile in enumerate(tiles):
            small = tile if lev == 0 else cv2.resize(tile, (tc, ts), interpolation=cv2.INTER_AREA)
            r, c = divmod(k, cols)
            block[r * th : (r + 1) * th, c * tw : (c + 1) * tw] = cv2.copyMakeBorder(
                small, _PAD, _PAD, _PAD, _PAD, cv2.BORDER_REPLICATE
            )
            geom[lev, k] = (c * tw + _PAD, y_off + r * th + _PAD, tc, ts)
        blocks.append(block)
        y_off += block.shape[0]
        width = max(width, block.shape[1])
    atlas = np.zeros((y_off, width, 4), dtype=np.uint8)
    y = 0
    for block in blocks:
        atlas[y : y + block.shape[0], : block.shape[1]] = block
        y += block.shape[0]
    return atlas, geom


def blade_texture(
    rng: np.random.Generator, stage: Stage, finish: str, defects: list[Defect]
) -> np.ndarray:
    """One blade's (TILE_SPAN, TILE_CHORD, 4) uint8 texture: BGR albedo and gloss.

    Rows run tip (0) to hub, columns leading (0) to trailing edge. Machining marks are fine
    chordwise streaks, discolouration is low-frequency noise, defects are painted at their
    ground-truth (span, chord) with their size in mm.
    """
    hh, ww = TILE_SPAN, TILE_CHORD
    streak = cv2.GaussianBlur(
        rng.normal(0.0, 1.0, size=(hh, ww)).astype(np.float32), (0, 0), sigmaX=7.0, sigmaY=0.6
    )
    streak /= streak.std() + 1e-6
    grain = cv2.GaussianBlur(
        rng.normal(0.0, 1.0, size=(hh, ww)).astype(np.float32), (0, 0), sigmaX=0.6
    )
    grain = (grain / (grain.std() + 1e-6))[..., None]
    low = cv2.resize(
        rng.normal(0.0, 1.0, size=(8, 5)).astype(np.float32),
        (ww, hh),
        interpolation=cv2.INTER_CUBIC,
    )
    low2 = cv2.resize(
        rng.normal(0.0, 1.0, size=(20, 12)).astype(np.float32),
        (ww, hh),
        interpolation=cv2.INTER_CUBIC,
    )
    if finish == "nickel":
        base = np.array([0.40, 0.50, 0.62], dtype=np.float32)  # warm, oxidised
        temper_blue = np.array([0.62, 0.38, 0.30], dtype=np.float32)
        temper_bronze = np.array([0.22, 0.42, 0.62], dtype=np.float32)
        heat = np.clip(low, 0.0, None)[..., None] * 0.2
        cold = np.clip(-low, 0.0, None)[..., None] * 0.2
        col = base * (1 - heat - cold) + temper_blue * heat + temper_bronze * cold
        col = col * (1.0 + 0.08 * low2[..., None]) * (1.0 + 0.05 * streak[..., None])
        col *= 1.0 + 0.06 * grain
        gloss = 0.35 + 0.12 * streak + 0.1 * low2
    else:
        base = np.array([0.62, 0.61, 0.58], dtype=np.float32)  # titanium grey
        col = np.broadcast_to(base, (hh, ww, 3)).copy()
        col *= (1.0 + 0.07 * low[..., None] + 0.05 * low2[..., None]) * (
            1.0 + 0.09 * streak[..., None] + 0.05 * grain
        )
        col[..., 1:] *= (1.0 + 0.03 * low[..., None]).astype(np.float32)  # faint straw tint
        gloss = 0.75 + 0.2 * streak + 0.08 * low
    col *= np.float32(rng.uniform(0.94, 1.06))
    # Leading edge polished by erosion, tip darkened by rub.
    edge = np.exp(-np.arange(ww, dtype=np.float32) / 3.0)[None, :, None]
    col = col * (1.0 + 0.15 * edge)
    tip = np.exp(-np.arange(hh, dtype=np.float32) / 4.0)[:, None, None]
    col = col * (1.0 - 0.35 * tip)
    gloss = np.broadcast_to(gloss, (hh, ww)).astype(np.float32).copy()
    col = np.ascontiguousarray(col, dtype=np.float32)
    for dfx in defects:
        _paint_defect(col, gloss, dfx, stage, finish, rng)
    out = np.empty((hh, ww, 4), dtype=np.uint8)
    out[..., :3] = np.clip(np.clip(col, 0.0, 1.0) ** (1 / 2.2) * 255.0, 0, 255).astype(np.uint8)
    out[..., 3] = np.clip(gloss * 255.0, 0, 255).astype(np.uint8)
    return out


def defect_pixel(dfx: Defect) -> tuple[float, float]:
    """(column, row) of a defect's centre in its blade tile."""
    return dfx.chord * (TILE_CHORD - 1), (1.0 - dfx.span) * (TILE_SPAN - 1)


def _paint_defect(
    col: np.ndarray,
    gloss: np.ndarray,
    dfx: Defect,
    st: Stage,
    finish: str,
    rng: np.random.Generator,
) -> None:
    sx = TILE_CHORD / st.chord_mm  # px per mm along the chord
    sy = TILE_SPAN / st.span_mm  # px per mm along the span
    cx, cy = defect_pixel(dfx)
    ax, ay = max(1.0, dfx.size_mm * sx), max(1.0, dfx.size_mm * sy)
    yy, xx = np.mgrid[0 : col.shape[0], 0 : col.shape[1]].astype(np.float32)
    r2 = ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2
    if dfx.kind == "nick":
        # Missing material: a notch that looks straight through to the dark engine behind.
        inside = r2 <= 1.0
        rim = (r2 > 1.0) & (r2 <= 1.6)
        col[inside] = 0.02
        gloss[inside] = 0.0
        col[rim] *= 1.35
        gloss[rim] = 1.0
    elif dfx.kind == "crack":
        mask = np.zeros(col.shape[:2], dtype=np.uint8)
        direction = 1.0 if dfx.chord < 0.5 else -1.0
        length_px = dfx.size_mm * sx
        pts = [(cx, cy)]
        ang = rng.uniform(-0.5, 0.5)
        steps = max(4, int(length_px / 3))
        for _ in range(steps):
            ang += rng.normal(0.0, 0.35)
            x, y = pts[-1]
            pts.append((x + direction * 3 * math.cos(ang), y + 3 * math.sin(ang)))
        poly = np.rint(np.array(pts) * 4).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(mask, [poly], False, 255, thickness=1, lineType=cv2.LINE_AA, shift=2)
        m = mask.astype(np.float32)[..., None] / 255.0
        col *= 1.0 - 0.9 * m
        gloss *= 1.0 - m[..., 0]
    elif dfx.kind == "burn":
        w = np.exp(-r2 * 1.5)[..., None]
        core = np.array([0.05, 0.07, 0.09], dtype=np.float32)
        halo = np.array([0.12, 0.25, 0.45], dtype=np.float32)
        hw = np.exp(-r2 * 0.35)[..., None]
        col[:] = col * (1 - hw) + halo * hw
        col[:] = col * (1 - w) + core * w
        gloss *= 1.0 - 0.9 * hw[..., 0]
    else:  # coating loss: irregular patch of exposed substrate with a dark outline
        rough = cv2.resize(
            rng.normal(0.0, 1.0, size=(6, 6)).astype(np.float32),
            (col.shape[1], col.shape[0]),
            interpolation=cv2.INTER_CUBIC,
        )
        inside = r2 <= 1.0 + 0.35 * rough
        ring = (r2 <= 1.25 + 0.35 * rough) & ~inside
        exposed = (
            np.array([0.34, 0.37, 0.40], dtype=np.float32)
            if finish == "nickel"
            else np.array([0.85, 0.84, 0.80], dtype=np.float32)
        )
        col[inside] = exposed
        gloss[inside] = 0.9 if finish != "nickel" else 0.6
        col[ring] *= 0.5


# --------------------------------------------------------------------------- frame source


class SimulatedCamera:
    """A 30 frames/s frame source in its own thread: renders the pose the provider returns.

    ``latest()`` returns the newest ``(frame, t, index)`` (frame read-only, ``t`` the
    ``time.perf_counter()`` when the pose was sampled, ``index`` the frame counter) or None
    before the first frame. A provider returning None (no pose yet) skips that frame. The last
    exception raised by the provider or renderer is kept in :attr:`error`; the thread goes on.
    """

    def __init__(
        self,
        renderer: EndoscopeRenderer,
        pose_provider: Callable[[], np.ndarray | None],
        *,
        fps: float = 30.0,
    ) -> None:
        if not 0.1 <= fps <= 240.0:
            raise ValueError(f"fps = {fps!r}: out of range, allowed [0.1, 240]")
        self.renderer = renderer
        self.pose_provider = pose_provider
        self.fps = float(fps)
        self.error: BaseException | None = None
        self.frames_rendered = 0
        self._lock = threading.Lock()
        self._latest: tuple[np.ndarray, float, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the thread; a no-op if it already runs."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="SimulatedCamera", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop and join the thread; idempotent."""
        self._stop.set()
        th = self._thread
        if th is not None:
            th.join(timeout)
            if th.is_alive():
                raise RuntimeError(f"SimulatedCamera thread did not stop within {timeout} s")
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def latest(self) -> tuple[np.ndarray, float, int] | None:
        with self._lock:
            return self._latest

    def _run(self) -> None:
        period = 1.0 / self.fps
        next_t = time.perf_counter()
        index = 0
        while not self._stop.is_set():
            try:
                pose = self.pose_provider()
                t = time.perf_counter()
                if pose is not None:
                    frame = self.renderer.render(pose, t, index=index)
                    frame.setflags(write=False)
                    with self._lock:
                        self._latest = (frame, t, index)
                    self.frames_rendered += 1
                index += 1
            except Exception as exc:  # keep running: a bad pose must not kill the video
                self.error = exc
            next_t += period
            delay = next_t - time.perf_counter()
            if delay < -period:  # fell behind (slow machine): do not try to catch up
                next_t = time.perf_counter()
                delay = 0.0
            self._stop.wait(max(0.0, delay))


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """Camera pose (4x4, base frame) at ``eye`` looking at ``target``; image up toward ``up``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    nz = np.linalg.norm(z)
    if nz == 0:
        raise ValueError("look_at: eye and target coincide")
    z /= nz
    up_v = np.array([0.0, 0.0, -1.0]) if up is None else np.asarray(up, dtype=float)
    x = np.cross(-up_v, z)  # image down (+y) is -up
    if np.linalg.norm(x) < 1e-9:
        x = np.cross([1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose

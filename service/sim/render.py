"""Ray-cast camera for the simulated robot.

Rooms are vertical textured faces on a flat floor under a flat ceiling, so a
level pinhole image is rendered one column at a time (the classic ray-casting
renderer): each image column's ray is cast in the floor plane against every
wall and obstacle face (numpy, columns x faces), the nearest front-facing hits
are kept, and each row of the column samples the hit face's texture at the
exact height z = h - y_n * s (s = depth along the optical axis), which is the
perspective-correct vertical mapping. Rows that see no face sample the floor
or ceiling where the row ray meets its plane. The per-pixel texture
coordinates go into one `cv2.remap` over a texture atlas (bilinear, with a
mip level chosen per column / row against aliasing; tiles repeat by modulo).

A real camera is pitched/rolled on its mount, rocks on an uneven
floor and has a distorting lens. Tilt is a pure rotation about the optical
centre, so the level image is rendered with enough margin and warped by one
more `cv2.remap` whose map takes every physical pixel through
`PinholeCamera.undistort_pixels` and `iRc` into the level render: the
simulator and the front end share one camera model.

Pixel convention: integer (u, v) is the pixel centre, as in `PinholeCamera`.
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from frontend.camera import PinholeCamera, tilt_rotation
from service.sim.textures import procedural_texture
from service.sim.world import CameraProfile, TextureSpec, World, WorldError

log = logging.getLogger(__name__)

MIP_LEVELS = 6
ATLAS_PAD_PX = 2
ATLAS_MAX_WIDTH_PX = 8192
MAX_FLOOR_DEPTH_M = 200.0
JITTER_MARGIN_SIGMAS = 4.0
CANVAS_MARGIN_PX = 3


# -------------------------------------------------------------------- atlas
class TextureAtlas:
    """All textures of a world with their mip levels in one image, with wrap borders for bilinear tiling.

    Per texture i and level l: `off_x[i, l]`, `off_y[i, l]` (atlas pixel of texel (0, 0)'s left/top edge),
    `w_px[i, l]`, `h_px[i, l]` (texels); `tile_m[i]` = (width, height) metres of one tile.
    """

    def __init__(self, textures: dict[str, TextureSpec]):
        self.names = list(textures)
        self.index = {n: i for i, n in enumerate(self.names)}
        n = len(self.names)
        self.off_x = np.zeros((n, MIP_LEVELS), np.float32)
        self.off_y = np.zeros((n, MIP_LEVELS), np.float32)
        self.w_px = np.zeros((n, MIP_LEVELS), np.float32)
        self.h_px = np.zeros((n, MIP_LEVELS), np.float32)
        self.tile_m = np.zeros((n, 2), np.float32)
        self.px_per_m = np.zeros(n, np.float32)
        rects = []  # (texture i, level l, padded image)
        for i, name in enumerate(self.names):
            spec = textures[name]
            img = _decode(spec)
            self.tile_m[i] = spec.size_m
            # geometric mean of both axes' resolution, for mip selection
            self.px_per_m[i] = math.sqrt(img.shape[1] / spec.size_m[0] * img.shape[0] / spec.size_m[1])
            lev = img
            for lvl in range(MIP_LEVELS):
                if lvl > 0:
                    w2, h2 = max(1, (lev.shape[1] + 1) // 2), max(1, (lev.shape[0] + 1) // 2)
                    lev = cv2.resize(lev, (w2, h2), interpolation=cv2.INTER_AREA)
                self.w_px[i, lvl], self.h_px[i, lvl] = lev.shape[1], lev.shape[0]
                rects.append((i, lvl, cv2.copyMakeBorder(lev, ATLAS_PAD_PX, ATLAS_PAD_PX, ATLAS_PAD_PX, ATLAS_PAD_PX,
                                                         cv2.BORDER_WRAP)))
        # shelf packing, tallest first
        width = min(ATLAS_MAX_WIDTH_PX, max(r[2].shape[1] for r in rects) * 2)
        rects.sort(key=lambda r: -r[2].shape[0])
        x = y = shelf_h = 0
        places = []
        for i, lvl, im in rects:
            h, w = im.shape[:2]
            if x + w > width:
                x, y, shelf_h = 0, y + shelf_h, 0
            places.append((i, lvl, im, x, y))
            x += w
            shelf_h = max(shelf_h, h)
        height = y + shelf_h
        if height > 32000 or width > 32000:
            raise ValueError(f"texture atlas too large ({width}x{height}); use smaller textures")
        self.color = np.zeros((height, width, 3), np.uint8)
        for i, lvl, im, px, py in places:
            self.color[py:py + im.shape[0], px:px + im.shape[1]] = im
            self.off_x[i, lvl] = px + ATLAS_PAD_PX
            self.off_y[i, lvl] = py + ATLAS_PAD_PX
        self.gray = cv2.cvtColor(self.color, cv2.COLOR_BGR2GRAY)
        log.debug("texture atlas %dx%d for %d textures", width, height, n)


def _decode(spec: TextureSpec) -> np.ndarray:
    if spec.file is not None:
        img = cv2.imread(str(spec.file), cv2.IMREAD_COLOR)
        if img is None:
            raise WorldError(spec.file, f"textures.{spec.name}.file", "could not decode the image (PNG/JPEG expected)")
        return img
    w = max(8, int(round(spec.size_m[0] * spec.px_per_m)))
    h = max(8, int(round(spec.size_m[1] * spec.px_per_m)))
    return procedural_texture(spec.procedural, spec.seed, w, h)


_ATLAS_CACHE: OrderedDict[tuple, TextureAtlas] = OrderedDict()


def atlas_for(world: World) -> TextureAtlas:
    """The (cached) atlas of a world's texture library."""
    key = tuple((n, s.key) for n, s in world.textures.items())
    if key not in _ATLAS_CACHE:
        _ATLAS_CACHE[key] = TextureAtlas(world.textures)
        while len(_ATLAS_CACHE) > 8:
            _ATLAS_CACHE.popitem(last=False)
    _ATLAS_CACHE.move_to_end(key)
    return _ATLAS_CACHE[key]


# ------------------------------------------------------------ column hits
@dataclass(frozen=True)
class ColumnHits:
    """Nearest front-facing face per canvas column: `depth_m` (W,) along the optical axis (inf: none), `face` (W,)."""

    depth_m: np.ndarray
    face: np.ndarray


_UNDISTORT_CACHE: OrderedDict[tuple, np.ndarray] = OrderedDict()


def _physical_normalized(camera: PinholeCamera) -> np.ndarray:
    """(H*W, 1, 2) float32 undistorted normalised coordinates of every physical pixel centre (cached per lens)."""
    key = (camera.width_px, camera.height_px, camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px,
           camera.dist_coeffs)
    if key not in _UNDISTORT_CACHE:
        u, v = np.meshgrid(np.arange(camera.width_px, dtype=np.float64), np.arange(camera.height_px, dtype=np.float64))
        xn = camera.undistort_pixels(np.stack([u.ravel(), v.ravel()], axis=1))
        _UNDISTORT_CACHE[key] = xn.astype(np.float32).reshape(-1, 1, 2)
        while len(_UNDISTORT_CACHE) > 4:
            _UNDISTORT_CACHE.popitem(last=False)
    return _UNDISTORT_CACHE[key]


# ------------------------------------------------------------------ renderer
class Renderer:
    """Renders a world through one camera.

    Args:
        world: the scene.
        camera: the TRUE physical camera (intrinsics, lens, mount tilt), or a `CameraProfile`
            (then its sensor noise / exposure settings are used when `render` gets an rng).
        atlas: share a texture atlas between renderers of the same texture library.
        jitter_sigma_rad: extra-tilt sigma the canvas must have margin for (default: the profile's).
        noise_seed: seeds the bank of sensor noise (per-image crops of it are drawn from `render`'s rng).
    """

    def __init__(self, world: World, camera: PinholeCamera | CameraProfile, atlas: TextureAtlas | None = None,
                 jitter_sigma_rad: float | None = None, noise_seed: int = 0):
        if isinstance(camera, CameraProfile):
            self.profile = camera
            camera = camera.camera
        else:
            self.profile = CameraProfile("custom", camera)
        self.world = world
        self.camera = camera
        self.atlas = atlas if atlas is not None else atlas_for(world)
        self.noise_sigma_dn = self.profile.noise_sigma_dn
        self.exposure_sigma = self.profile.exposure_sigma
        jit = self.profile.jitter_sigma_rad if jitter_sigma_rad is None else jitter_sigma_rad
        self._direct = not camera.is_distorted and not camera.is_tilted and jit == 0.0
        self.canvas = camera if self._direct else self._make_canvas(camera, jit)
        self._warp_cache: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._setup_faces()
        self._setup_canvas()
        self._noise_bank: tuple[np.ndarray, np.ndarray] | None = None
        self._noise_seed = int(noise_seed)

    # ---------------------------------------------------------------- setup
    @staticmethod
    def _make_canvas(camera: PinholeCamera, jitter_sigma_rad: float) -> PinholeCamera:
        """A level, undistorted pinhole camera whose image contains every physical pixel's ray."""
        w, h = camera.width_px, camera.height_px
        border = np.concatenate([
            np.stack([np.arange(w), np.zeros(w)], 1), np.stack([np.arange(w), np.full(w, h - 1)], 1),
            np.stack([np.zeros(h), np.arange(h)], 1), np.stack([np.full(h, w - 1), np.arange(h)], 1)]).astype(float)
        xn = camera.undistort_pixels(border)
        rays = np.concatenate([xn, np.ones((xn.shape[0], 1))], axis=1)
        m = JITTER_MARGIN_SIGMAS * jitter_sigma_rad
        pts = []
        for dp in (-m, 0.0, m):
            for dr in (-m, 0.0, m):
                ri = rays @ tilt_rotation(camera.pitch_rad + dp, camera.roll_rad + dr).T
                pts.append(ri[:, :2] / ri[:, 2:3])
        pts = np.concatenate(pts)
        x0, y0 = pts.min(axis=0)
        x1, y1 = pts.max(axis=0)
        fx, fy = camera.fx_px, camera.fy_px
        cx = float(-x0 * fx + CANVAS_MARGIN_PX)
        cy = float(-y0 * fy + CANVAS_MARGIN_PX)
        wc = int(math.ceil((x1 - x0) * fx)) + 2 * CANVAS_MARGIN_PX + 1
        hc = int(math.ceil((y1 - y0) * fy)) + 2 * CANVAS_MARGIN_PX + 1
        return PinholeCamera(width_px=wc, height_px=hc, fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy,
                             height_m=camera.height_m, forward_offset_m=camera.forward_offset_m)

    def _setup_faces(self) -> None:
        faces = self.world.faces()
        idx = self.atlas.index
        for f in faces:
            if f.texture not in idx:
                raise WorldError(self.world.path, f.owner, f"texture {f.texture!r} not in the atlas")
        self._fa = np.array([f.a for f in faces], np.float64).reshape(-1, 2)
        self._fb = np.array([f.b for f in faces], np.float64).reshape(-1, 2)
        self._fe = self._fb - self._fa
        self._flen = np.linalg.norm(self._fe, axis=1)
        self._fh = np.array([f.height_m for f in faces], np.float64)
        self._ftex = np.array([idx[f.texture] for f in faces], np.int64)
        self._fu0 = np.array([f.u0_m for f in faces], np.float64)
        self._layers = min(len(faces), 1 + len(self.world.obstacles))

    def _setup_canvas(self) -> None:
        c = self.canvas
        self._xn = ((np.arange(c.width_px) - c.cx_px) / c.fx_px).astype(np.float64)
        self._yn = ((np.arange(c.height_px) - c.cy_px) / c.fy_px).astype(np.float32)
        self._rows = np.arange(c.height_px, dtype=np.float32)[:, None]
        a = self.atlas
        hc = c.height_m
        # floor (yn > 0) and ceiling (yn < 0) depth per row, texture level per row
        yn = self._yn.astype(np.float64)
        with np.errstate(divide="ignore"):
            s_floor = np.where(yn > 1e-9, hc / np.maximum(yn, 1e-12), np.inf)
            s_ceil = np.where(yn < -1e-9, (hc - self.world.wall_height_m) / np.minimum(yn, -1e-12), np.inf)
        is_floor = yn >= 0
        s = np.minimum(np.where(is_floor, s_floor, s_ceil), MAX_FLOOR_DEPTH_M)
        plane_h = np.where(is_floor, hc, self.world.wall_height_m - hc)
        tex = np.where(is_floor, a.index[self.world.floor_texture], a.index[self.world.ceiling_texture])
        footprint = s / c.fy_px * a.px_per_m[tex] * np.sqrt(s / plane_h)
        lev = np.clip(np.round(np.log2(np.maximum(footprint, 1e-9))), 0, MIP_LEVELS - 1).astype(int)
        self._fc_s = s.astype(np.float32)[:, None]
        self._fc_sx = (s[:, None] * self._xn[None, :]).astype(np.float32)  # (H, W): s * x_n
        tw = a.tile_m[tex, 0].astype(np.float64)
        th = a.tile_m[tex, 1].astype(np.float64)
        self._fc_inv_tw = (1.0 / tw)[:, None].astype(np.float32)
        self._fc_inv_th = (1.0 / th)[:, None].astype(np.float32)
        self._fc_offx = (a.off_x[tex, lev] - 0.5)[:, None].astype(np.float32)
        self._fc_offy = (a.off_y[tex, lev] - 0.5)[:, None].astype(np.float32)
        self._fc_w = a.w_px[tex, lev][:, None].astype(np.float32)
        self._fc_h = a.h_px[tex, lev][:, None].astype(np.float32)
        self._fc_sx_tw = self._fc_sx * self._fc_inv_tw
        self._fc_sx_th = self._fc_sx * self._fc_inv_th

    # ------------------------------------------------------------ ray casting
    def cast_columns(self, wTb: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per canvas column: (depth (W, K) sorted nearest first, inf = none; face index (W, K);
        t along face (W, K))."""
        x, y, th = wTb
        c = self.canvas
        ct, st = math.cos(th), math.sin(th)
        ox, oy = x + c.forward_offset_m * ct, y + c.forward_offset_m * st
        dx = ct + self._xn * st  # forward + x_n * right, right = (sin, -cos)
        dy = st - self._xn * ct
        ex, ey = self._fe[:, 0], self._fe[:, 1]
        aox, aoy = self._fa[:, 0] - ox, self._fa[:, 1] - oy
        denom = dx[:, None] * ey[None, :] - dy[:, None] * ex[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / denom
            s = (aox * ey - aoy * ex)[None, :] * inv
            t = (aox[None, :] * dy[:, None] - aoy[None, :] * dx[:, None]) * inv
        ok = (denom < -1e-12) & (t >= -1e-9) & (t <= 1.0 + 1e-9) & (s > 1e-6)
        s = np.where(ok, s, np.inf)
        k = self._layers
        if k < s.shape[1]:
            order = np.argpartition(s, k - 1, axis=1)[:, :k]
            sk = np.take_along_axis(s, order, 1)
            o2 = np.argsort(sk, axis=1)
            order = np.take_along_axis(order, o2, 1)
        else:
            order = np.argsort(s, axis=1)
        sk = np.take_along_axis(s, order, 1)
        tk = np.clip(np.take_along_axis(t, order, 1), 0.0, 1.0)
        # nothing behind the first full-height face is visible
        full = self._fh[order] >= self.world.wall_height_m - 1e-9
        first_full = np.where(full.any(axis=1), np.argmax(full, axis=1), k)
        sk = np.where(np.arange(k)[None, :] > first_full[:, None], np.inf, sk)
        return sk, order, tk

    # ------------------------------------------------------------- maps
    def atlas_maps(self, wTb: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
        """(map_x, map_y) float32 (H, W) atlas coordinates of every canvas pixel at pose wTb."""
        x, y, th = wTb
        c, a = self.canvas, self.atlas
        ct, st = math.cos(th), math.sin(th)
        ox, oy = x + c.forward_offset_m * ct, y + c.forward_offset_m * st
        sk, fk, tk = self.cast_columns(wTb)
        # rows every column's first full-height face covers need no floor/ceiling coordinates
        hc = c.height_m
        full = self._fh[fk] >= self.world.wall_height_m - 1e-9
        s_full = np.where(full & np.isfinite(sk), sk, np.inf).min(axis=1)
        if np.all(np.isfinite(s_full)):
            s_far = float(s_full.max())
            r_ceil = min(c.height_px,
                         max(0, int(math.ceil(c.cy_px + c.fy_px * (hc - self.world.wall_height_m) / s_far))))
            r_floor = min(c.height_px, max(r_ceil, int(math.floor(c.cy_px + c.fy_px * hc / s_far)) + 1))
        else:
            r_ceil = r_floor = c.height_px
        map_x = np.empty((c.height_px, c.width_px), np.float32)
        map_y = np.empty((c.height_px, c.width_px), np.float32)
        for r0, r1 in ((0, r_ceil), (r_floor, c.height_px)):
            if r1 > r0:
                self._floor_ceiling_maps(map_x[r0:r1], map_y[r0:r1], r0, r1, ox, oy, ct, st)

        hc = c.height_m
        for k in range(sk.shape[1] - 1, -1, -1):
            s = sk[:, k]
            cols = np.nonzero(np.isfinite(s))[0]
            if cols.size == 0:
                continue
            s = s[cols]
            f = fk[cols, k]
            tex = self._ftex[f]
            tile_w = a.tile_m[tex, 0].astype(np.float64)
            tile_h = a.tile_m[tex, 1].astype(np.float64)
            # mip level from the texel footprint of one pixel (oblique faces are squeezed horizontally)
            dx = ct + self._xn[cols] * st
            dy = st - self._xn[cols] * ct
            e = self._fe[f]
            cos_inc = np.abs(dx * e[:, 1] - dy * e[:, 0]) / (np.hypot(dx, dy) * self._flen[f])
            footprint = s / c.fx_px * a.px_per_m[tex] / np.sqrt(np.maximum(cos_inc, 0.05))
            lev = np.clip(np.round(np.log2(np.maximum(footprint, 1e-9))), 0, MIP_LEVELS - 1).astype(int)
            u_m = self._fu0[f] + tk[cols, k] * self._flen[f]
            u = u_m / tile_w
            col_x = (a.off_x[tex, lev] + (u - np.floor(u)) * a.w_px[tex, lev] - 0.5).astype(np.float32)
            # rows covering z in [0, h]: v = cy + fy (hc - z) / s
            v_top = c.cy_px + c.fy_px * (hc - self._fh[f]) / s
            v_bot = c.cy_px + c.fy_px * hc / s
            r0 = max(0, int(math.floor(v_top.min())))
            r1 = min(c.height_px, int(math.ceil(v_bot.max())) + 1)
            if r1 <= r0:
                continue
            rows = self._rows[r0:r1]
            # v_tex = frac(-z / tile_h), z = hc - y_n s
            a_col = (s / tile_h).astype(np.float32)
            b_col = (hc / tile_h).astype(np.float32)
            vv = self._yn[r0:r1, None] * a_col[None, :]
            vv -= b_col[None, :]
            vv -= np.floor(vv)
            vv *= a.h_px[tex, lev].astype(np.float32)[None, :]
            vv += (a.off_y[tex, lev] - 0.5).astype(np.float32)[None, :]
            mask = (rows >= v_top.astype(np.float32)[None, :]) & (rows <= v_bot.astype(np.float32)[None, :])
            if cols.size == c.width_px:
                sub_x = map_x[r0:r1]
                sub_y = map_y[r0:r1]
                np.copyto(sub_x, np.broadcast_to(col_x[None, :], mask.shape), where=mask)
                np.copyto(sub_y, vv, where=mask)
            else:
                sub_x = map_x[r0:r1, cols]
                sub_y = map_y[r0:r1, cols]
                np.copyto(sub_x, np.broadcast_to(col_x[None, :], mask.shape), where=mask)
                np.copyto(sub_y, vv, where=mask)
                map_x[r0:r1, cols] = sub_x
                map_y[r0:r1, cols] = sub_y
        return map_x, map_y

    def _floor_ceiling_maps(self, mx, my, r0, r1, ox, oy, ct, st) -> None:
        """Fill rows r0:r1 of the maps with floor (below the horizon) / ceiling texture coordinates.

        World point of pixel (u, v) on the plane: o + s_v (f + x_n r), f = (cos, sin), r = (sin, -cos).
        """
        sl = slice(r0, r1)
        np.multiply(self._fc_sx_tw[sl], np.float32(st), out=mx)
        mx += (ox + self._fc_s[sl] * ct) * self._fc_inv_tw[sl]
        np.multiply(self._fc_sx_th[sl], np.float32(ct), out=my)
        my -= (oy + self._fc_s[sl] * st) * self._fc_inv_th[sl]  # texture v runs against world y
        mx -= np.floor(mx)
        mx *= self._fc_w[sl]
        mx += self._fc_offx[sl]
        my -= np.floor(my)
        my *= self._fc_h[sl]
        my += self._fc_offy[sl]

    def _warp_maps(self, pitch_rad: float, roll_rad: float) -> np.ndarray:
        """(H, W, 2) float32 map physical pixel -> canvas pixel for a total tilt (cached).

        Physical pixel -> `undistort_pixels` -> ray (x_n, y_n, 1) -> `iRc` -> level ray -> canvas K:
        the last two steps are one homography K_canvas iRc applied by `cv2.perspectiveTransform`.
        """
        key = (round(pitch_rad, 9), round(roll_rad, 9))
        hit = self._warp_cache.get(key)
        if hit is not None:
            self._warp_cache.move_to_end(key)
            return hit
        cam = self.camera.with_tilt(pitch_rad, roll_rad)
        H = self.canvas.K @ cam.iRc
        m = cv2.perspectiveTransform(_physical_normalized(cam), H).reshape(cam.height_px, cam.width_px, 2)
        self._warp_cache[key] = m
        while len(self._warp_cache) > 16:
            self._warp_cache.popitem(last=False)
        return m

    # --------------------------------------------------------------- render
    def _render(self, src: np.ndarray, wTb, rng, extra_tilt_rad) -> np.ndarray:
        map_x, map_y = self.atlas_maps(wTb)
        img = cv2.remap(src, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if not self._direct:
            m = self._warp_maps(self.camera.pitch_rad + extra_tilt_rad[0], self.camera.roll_rad + extra_tilt_rad[1])
            img = cv2.remap(img, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        gain, offset = self.world.lighting_gain, self.world.lighting_offset
        if rng is not None and self.exposure_sigma > 0:
            gain *= float(np.exp(rng.normal(0.0, self.exposure_sigma)))
        if gain != 1.0 or offset != 0.0:
            img = cv2.convertScaleAbs(img, alpha=gain, beta=offset)
        if rng is not None and self.noise_sigma_dn > 0:
            img = self._add_noise(img, rng)
        return img

    def _add_noise(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        h, w = img.shape[:2]
        if self._noise_bank is None:
            # a bank of seeded noise, cropped at a random offset per image: cheap and still seeded;
            # kept as positive and negative uint8 parts for saturating OpenCV add/subtract
            bank_rng = np.random.default_rng([self._noise_seed, 977])
            n = np.clip(np.round(bank_rng.normal(0.0, self.noise_sigma_dn, (h + 64, w + 64))), -255, 255)
            self._noise_bank = (np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8))
        oy, ox = int(rng.integers(0, 64)), int(rng.integers(0, 64))
        pos = self._noise_bank[0][oy:oy + h, ox:ox + w]
        neg = self._noise_bank[1][oy:oy + h, ox:ox + w]
        if img.ndim == 3:
            pos, neg = cv2.merge([pos] * 3), cv2.merge([neg] * 3)
        return cv2.subtract(cv2.add(img, pos), neg)

    def render(self, wTb: tuple[float, float, float], rng: np.random.Generator | None = None,
               extra_tilt_rad: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """Grayscale uint8 (H, W) image seen from robot pose wTb = (x, y, theta).

        `rng` enables the profile's sensor noise and exposure change (deterministic for a seeded rng);
        `extra_tilt_rad` = (pitch, roll) added to the mount tilt (floor unevenness).
        """
        return self._render(self.atlas.gray, wTb, rng, extra_tilt_rad)

    def render_color(self, wTb: tuple[float, float, float], rng: np.random.Generator | None = None,
                     extra_tilt_rad: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """BGR uint8 (H, W, 3) image seen from robot pose wTb."""
        return self._render(self.atlas.color, wTb, rng, extra_tilt_rad)

    def true_camera(self, extra_tilt_rad: tuple[float, float] = (0.0, 0.0)) -> PinholeCamera:
        """The physical camera including an extra tilt: `project_world` of it matches `render` pixels."""
        return self.camera.with_tilt(self.camera.pitch_rad + extra_tilt_rad[0],
                                     self.camera.roll_rad + extra_tilt_rad[1])

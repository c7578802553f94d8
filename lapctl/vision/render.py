"""A deterministic CPU renderer of the endoscope's view: OpenCV drawing of a 2.5-D scene.

Why OpenCV drawing (docs/vision.md section 7): the scene the detectors must be tested on is a
textured tissue surface and a few instrument shafts, each a cylinder seen from a few centimetres;
what matters is the image formation the detectors meet (the lens's distortion, blur over the
exposure, highlights, smoke, occlusion, a tip leaving the image) and exact ground truth, on two
shared CPU cores, bit-identical per seed. OpenCV is already the node's dependency, draws with
subpixel precision (``shift`` bits, anti-aliased), warps a plane's texture by its homography and
applies the lens with ``cv2.remap``; MuJoCo's or pyrender's offscreen rendering needs an OpenGL
context (EGL/OSMesa) that a headless CI machine may lack, and brings nothing the tests use.

Formation of one frame (:meth:`Renderer.render`), drawn straight into the distorted image:

1. the tissue: a procedurally generated texture (seeded: base colour, low-frequency mottling,
   vessels, wet glints when ``specular``) on a plane, sampled once per image pixel through the
   lens (each pixel's undistorted position, on a 4 px grid interpolated linearly, then the
   plane's homography), darker with distance (the light is at the scope);
2. the instruments, far to near (so a near shaft hides what is behind it): a shaded cylinder
   (shaft), the coloured marker band around the tool point, two jaws beyond it, and the specular
   line of the coaxial light along the cylinder's centre line; each strip's centre line is
   clipped to the undistorted field, its outline's edges cut every 16 px, distorted exactly
   (``cv2.projectPoints``) and filled anti-aliased;
3. motion blur: the instruments are drawn at ``blur_samples`` instants over the exposure,
   centred on the capture time, each on a copy of the tissue over their footprint only, and
   the instants averaged;
4. smoke: a seeded low-frequency haze blended in with ``smoke`` as its largest opacity;
5. a vignette and sensor noise (seeded per frame).

(Before, the scene was drawn on a pinhole canvas covering the whole undistorted field
and the lens applied by one ``cv2.remap`` of it: 1768 x 1416 px drawn and remapped per frame, per
blur sample for the drawing. ``tests/vision/test_render.py`` compares the two.)

Ground truth per tool: the tool point's pixel in ``[camera]`` (undistorted) and in the
distorted image, whether it is in the image, and the fraction of its marker band not hidden by
a nearer instrument.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lapctl.vision.lens import Lens

Array = NDArray[np.float64]
Image = NDArray[Any]  # uint8 BGR (H, W, 3); cv2 types its results loosely
_SHIFT = 4
_ONE = 1 << _SHIFT
_GRID_PX = 4     # the tissue's lens grid [px]
_EDGE_PX = 16.0  # an outline's edges are cut this often before the lens bends them [canvas px]
#: Marker colours (BGR at full light), by tool index; the marker detector's ranges in
#: ``lapctl:vision/sim.toml`` are these hues.
MARKER_BGR = ((40, 200, 30), (230, 120, 20), (20, 210, 230), (200, 40, 200))


@dataclass(frozen=True)
class Conditions:
    """What makes a frame hard. ``exposure_s`` > 0 blurs (samples over the exposure)."""

    exposure_s: float = 0.0
    blur_samples: int = 5
    specular: bool = True
    smoke: float = 0.0              # largest opacity of the haze, 0..0.9
    noise_std: float = 2.0          # sensor noise [DN]
    vignette: float = 0.35          # darkening at the image corner, 0..1
    tissue_depth_m: float = 0.11    # the tissue plane's distance at the start pose [m]

    @classmethod
    def named(cls, name: str) -> Conditions:
        """The benchmark's conditions: clean, blur, specular, smoke (occlusion and exit are
        scenes, not conditions)."""
        table = {
            "clean": cls(specular=False),
            "specular": cls(specular=True),
            "blur": cls(exposure_s=1.0 / 30.0, blur_samples=7),
            "smoke": cls(smoke=0.55),
        }
        if name not in table:
            raise ValueError(f"unknown condition {name!r}; one of {', '.join(table)}")
        return table[name]


@dataclass(frozen=True)
class ToolPose:
    """One instrument at one instant, in ``camera`` [m]: the tool point (the marker band's
    centre) and the shaft's unit direction from the tip toward the handle."""

    id: str
    point_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    colour: int = 0                 # index into MARKER_BGR


@dataclass(frozen=True)
class ToolTruth:
    """Ground truth of one tool in one frame."""

    px: tuple[float, float] | None          # tool point in [camera] pixels (undistorted)
    px_distorted: tuple[float, float] | None
    depth_m: float | None
    in_image: bool                          # in front of the camera and inside the sensor
    visible: float                          # fraction of the marker band not occluded, 0..1


@dataclass
class Rendered:
    """A frame (BGR, the source's size) and its ground truth by tool id."""

    image: Image
    truth: dict[str, ToolTruth] = field(default_factory=dict)


@dataclass(frozen=True)
class Plane:
    """The tissue plane in ``base``: a point, two unit axes spanning it [m]."""

    origin: Array
    e1: Array
    e2: Array


# Instrument geometry [m]
SHAFT_RADIUS_M = 0.0025
BAND_HALF_M = 0.0035
JAW_LENGTH_M = 0.009
NEAR_M = 0.008


def _canvas(lens: Lens, pad: int) -> tuple[tuple[int, int], tuple[int, int], Array]:
    """The pinhole canvas over the whole undistorted field (and ``pad`` px): the image's
    origin on it ``(x, y)``, its size ``(W, H)`` and its camera matrix (``lens.P`` shifted)."""
    w, h = lens.size
    u0, v0, u1, v1 = lens.field_bounds()
    off = (math.ceil(max(0.0, -u0)) + pad, math.ceil(max(0.0, -v0)) + pad)
    size = (int(math.ceil(max(u1, w)) + off[0] + pad), int(math.ceil(max(v1, h)) + off[1] + pad))
    Pc = lens.P.copy()
    Pc[0, 2] += off[0]
    Pc[1, 2] += off[1]
    return off, size, Pc


def exposure_times(cond: Conditions, t_s: float) -> list[float]:
    """The instants [s] a frame captured at ``t_s`` is drawn at (its exposure, centred)."""
    n = cond.blur_samples if cond.exposure_s > 0.0 else 1
    if n == 1:
        return [float(t_s)]
    return [float(t) for t in t_s + cond.exposure_s * (np.arange(n) / (n - 1) - 0.5)]


def _noise_field(rng: np.random.Generator, h: int, w: int, scales: tuple[int, ...]) -> Array:
    """Seeded smooth noise in [-1, 1] (h, w): blurred white noise at several scales."""
    acc = np.zeros((h, w), np.float32)
    for s in scales:
        g = rng.standard_normal((max(2, h // s + 2), max(2, w // s + 2))).astype(np.float32)
        acc += cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    acc -= acc.mean()
    m = float(np.abs(acc).max()) or 1.0
    return np.asarray(acc / m, dtype=np.float64)


def tissue_texture(seed: int, size_px: int = 1536, specular: bool = True) -> Image:
    """The tissue texture (BGR, size_px^2), deterministic per seed."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7101]))
    n1 = _noise_field(rng, size_px, size_px, (256, 96, 32))
    n2 = _noise_field(rng, size_px, size_px, (64, 16))
    base = np.array([70.0, 85.0, 175.0])        # pink-red (BGR)
    tex = base[None, None, :] * (1.0 + 0.22 * n1[..., None]) + 12.0 * n2[..., None]
    tex[..., 2] += 18.0 * n1                      # redder patches
    img = np.clip(tex, 0, 255).astype(np.uint8)
    for _ in range(40):                           # vessels: random walks, dark red
        p = rng.uniform(0, size_px, 2)
        ang = rng.uniform(0, 2 * math.pi)
        pts = [p.copy()]
        for _ in range(int(rng.integers(8, 30))):
            ang += rng.normal(0, 0.35)
            p = p + 18.0 * np.array([math.cos(ang), math.sin(ang)])
            pts.append(p.copy())
        poly = np.round(np.array(pts) * _ONE).astype(np.int32)
        width = int(rng.integers(1, 4))
        cv2.polylines(img, [poly], False, (40, 30, 120), width, cv2.LINE_AA, _SHIFT)
    if specular:                                  # wet glints
        for _ in range(140):
            c = rng.uniform(0, size_px, 2)
            ax = rng.uniform(1.5, 7.0, 2)
            cv2.ellipse(img, (int(c[0] * _ONE), int(c[1] * _ONE)),
                        (int(ax[0] * _ONE), int(ax[1] * _ONE)), float(rng.uniform(0, 180)),
                        0, 360, (250, 250, 255), -1, cv2.LINE_AA, _SHIFT)
        img = cv2.GaussianBlur(img, (3, 3), 0)
    return np.asarray(img)


class Renderer:
    """Renders frames of ``lens`` (the distorted source, with ``lens.P`` the pinhole camera).

    ``seed`` fixes the texture, the haze and the noise; frame ``k`` 's noise is drawn from
    ``(seed, k)``, so a frame is the same whatever was rendered before it.
    """

    def __init__(self, lens: Lens, conditions: Conditions, seed: int,
                 plane: Plane | None = None, tex_m_per_px: float = 0.0002) -> None:
        self.lens = lens
        self.cond = conditions
        self.seed = int(seed)
        self.plane = plane
        w, h = lens.size
        self.off, self.canvas_size, self.Pc = _canvas(lens, 6)
        self.camera = lens.pinhole  # [camera]: the truth's pixels
        # Where each image pixel's ray lies on the canvas, on the grid cv2.resize interpolates
        # from (sample i at pixel (i + 0.5) * W / gw - 0.5): the tissue's sampling positions.
        gw, gh = -(-w // _GRID_PX), -(-h // _GRID_PX)
        gx = (np.arange(gw) + 0.5) * (w / gw) - 0.5
        gy = (np.arange(gh) + 0.5) * (h / gh) - 0.5
        pts = np.c_[np.tile(gx, gh), np.repeat(gy, gw)]
        und = lens.undistort(pts) + np.asarray(self.off, float)
        self._grid_x = und[:, 0].reshape(gh, gw)
        self._grid_y = und[:, 1].reshape(gh, gw)
        self.texture = tissue_texture(self.seed, specular=conditions.specular)
        self.tex_m_per_px = tex_m_per_px
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7102]))
        self._haze: tuple[NDArray[np.uint8], NDArray[np.uint8]] | None = None
        if conditions.smoke > 0.0:
            hz = conditions.smoke * np.clip(0.5 + 0.5 * _noise_field(rng, h, w, (300, 110)),
                                            0.0, 1.0)
            a3 = np.repeat(hz[..., None], 3, axis=2)
            # 8-bit weights (within 1 DN of the float blend, several times faster).
            self._haze = (np.ascontiguousarray(np.rint(255.0 * (1.0 - a3)).astype(np.uint8)),
                          np.ascontiguousarray(np.rint(215.0 * a3).astype(np.uint8)))
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xs - w / 2) ** 2 + (ys - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        vig = np.clip(255.0 * (1.0 - conditions.vignette * r2 ** 1.5), 0, 255).astype(np.uint8)
        self._vignette = np.ascontiguousarray(np.repeat(vig[..., None], 3, axis=2))
        # Sensor noise: a bank of seeded frames, one picked per frame from (seed, frame).
        self._noise: list[NDArray[np.int16]] = []
        if conditions.noise_std > 0.0:
            for k in range(4):
                g = np.random.default_rng(np.random.SeedSequence([self.seed, 7103, k]))
                self._noise.append(np.round(g.standard_normal((h, w, 3), dtype=np.float32)
                                            * conditions.noise_std).astype(np.int16))

    # ------------------------------------------------------------------ geometry

    def _canvas_px(self, p: Array) -> Array:
        q = np.asarray(p, dtype=float).reshape(-1, 3) @ self.Pc.T
        return np.asarray(q[:, :2] / q[:, 2:3])

    def _segment(self, a: Array, b: Array) -> tuple[Array, Array] | None:
        """The part of segment a-b in front of the near plane, or None."""
        za, zb = a[2], b[2]
        if za < NEAR_M and zb < NEAR_M:
            return None
        if za < NEAR_M:
            a = a + (b - a) * (NEAR_M - za) / (zb - za)
        if zb < NEAR_M:
            b = b + (a - b) * (NEAR_M - zb) / (za - zb)
        return a, b

    def _quad_pts(self, a: Array, b: Array, radius_m: float, frac0: float = -1.0,
                  frac1: float = 1.0) -> Array | None:
        """(4, 2) the projected outline [canvas px] of the cylinder a-b between the lateral
        fractions ``frac0`` and ``frac1`` of its radius, or None when behind."""
        seg = self._segment(a, b)
        if seg is None:
            return None
        a, b = seg
        pa, pb = self._canvas_px(np.vstack([a, b]))
        d = pb - pa
        n = float(np.hypot(d[0], d[1]))
        if n < 1e-6:
            return None
        perp = np.array([-d[1], d[0]]) / n
        fa = self.Pc[0, 0] * radius_m / a[2]
        fb = self.Pc[0, 0] * radius_m / b[2]
        pts = np.array([pa + perp * fa * frac0, pa + perp * fa * frac1,
                        pb + perp * fb * frac1, pb + perp * fb * frac0])
        if not np.all(np.isfinite(pts)) or np.abs(pts).max() > 1e5:
            return None
        return pts

    def _quad(self, a: Array, b: Array, radius_m: float, frac0: float = -1.0,
              frac1: float = 1.0) -> NDArray[np.int32] | None:
        """:meth:`_quad_pts` as shifted int32 points for a cv2 fill on the canvas."""
        pts = self._quad_pts(a, b, radius_m, frac0, frac1)
        return None if pts is None else np.round(pts * _ONE).astype(np.int32)

    def _to_image(self, prims: list[tuple[Array, Array, float, float, float, tuple[float, ...]]]
                  ) -> list[tuple[NDArray[np.int32], tuple[float, ...]]]:
        """Cylinder strips ``(a, b, radius_m, frac0, frac1, bgr)`` (as :meth:`_quad_pts`) ->
        shifted int32 outlines in the distorted image, all at once: the centre line clipped to
        the near plane and to the canvas (the undistorted field, where the lens model holds;
        the width, linear in 1/z, linear along it on screen), the edges cut every
        ``_EDGE_PX``, distorted exactly in one ``cv2.projectPoints`` call."""
        if not prims:
            return []
        A = np.array([p[0] for p in prims], float)
        B = np.array([p[1] for p in prims], float)
        rad = np.array([p[2] for p in prims], float)
        f0 = np.array([p[3] for p in prims], float)
        f1 = np.array([p[4] for p in prims], float)
        za, zb = A[:, 2], B[:, 2]
        ok = (za >= NEAR_M) | (zb >= NEAR_M)
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = np.where(za < NEAR_M, (NEAR_M - za) / (zb - za), 0.0)
            tb = np.where(zb < NEAR_M, (NEAR_M - zb) / (za - zb), 0.0)
        A2 = A + (B - A) * ta[:, None]
        B2 = B + (A - B) * tb[:, None]
        A, B = np.where(ok[:, None], A2, A), np.where(ok[:, None], B2, B)
        qa, qb = A @ self.Pc.T, B @ self.Pc.T
        with np.errstate(divide="ignore", invalid="ignore"):
            pa, pb = qa[:, :2] / qa[:, 2:3], qb[:, :2] / qb[:, 2:3]
            wa = self.Pc[0, 0] * rad / A[:, 2]
            wb = self.Pc[0, 0] * rad / B[:, 2]
        d = pb - pa
        n = np.hypot(d[:, 0], d[:, 1])
        ok &= np.isfinite(n) & (n > 1e-6) & np.isfinite(wa) & np.isfinite(wb)
        # Liang-Barsky: the part of pa + s d inside the canvas widened by the strip's width.
        cw, ch = self.canvas_size
        m = np.maximum(wa, wb)
        s0, s1 = np.zeros(len(A)), np.ones(len(A))
        for dk, pk, lo, hi in ((d[:, 0], pa[:, 0], -m, cw + m), (d[:, 1], pa[:, 1], -m, ch + m)):
            with np.errstate(divide="ignore", invalid="ignore"):
                t_lo, t_hi = (lo - pk) / dk, (hi - pk) / dk
            inside = (pk >= lo) & (pk <= hi)
            par = np.abs(dk) < 1e-12
            ok &= ~par | inside
            e0 = np.where(par, -np.inf, np.minimum(t_lo, t_hi))
            e1 = np.where(par, np.inf, np.maximum(t_lo, t_hi))
            s0, s1 = np.maximum(s0, e0), np.minimum(s1, e1)
        ok &= s1 > s0
        idx = np.nonzero(ok)[0]
        if len(idx) == 0:
            return []
        perp = np.c_[-d[idx, 1], d[idx, 0]] / n[idx, None]
        ea = pa[idx] + s0[idx, None] * d[idx]
        eb = pa[idx] + s1[idx, None] * d[idx]
        va = (wa[idx] + s0[idx] * (wb[idx] - wa[idx]))[:, None]
        vb = (wa[idx] + s1[idx] * (wb[idx] - wa[idx]))[:, None]
        corners = np.stack([ea + perp * va * f0[idx, None], ea + perp * va * f1[idx, None],
                            eb + perp * vb * f1[idx, None], eb + perp * vb * f0[idx, None]],
                           axis=1)                                   # (K, 4, 2)
        P = corners.reshape(-1, 2)
        Q = np.roll(corners, -1, axis=1).reshape(-1, 2)
        segs = np.maximum(1, np.ceil(np.hypot(*(Q - P).T) / _EDGE_PX)).astype(int)
        e = np.repeat(np.arange(len(P)), segs)
        local = np.arange(len(e)) - np.repeat(np.cumsum(segs) - segs, segs)
        dense = P[e] + (Q - P)[e] * (local / segs[e])[:, None]
        dist = self.lens.distort(dense - np.asarray(self.off, float))
        q = np.round(dist * _ONE).astype(np.int32)
        per_quad = segs.reshape(-1, 4).sum(axis=1)
        parts = np.split(q, np.cumsum(per_quad)[:-1])
        return [(part, prims[i][5]) for part, i in zip(parts, idx, strict=True)]

    def _light(self, z_m: float) -> float:
        """Brightness of a surface at depth z (the light is at the scope), 1 at 8 cm."""
        return float(np.clip((0.08 / max(z_m, 1e-3)) ** 1.2, 0.35, 1.6))

    def _tool_prims(self, tool: ToolPose
                    ) -> list[tuple[Array, Array, float, float, float, tuple[float, ...]]]:
        """The instrument as cylinder strips ``(a, b, radius_m, frac0, frac1, bgr)``, in
        drawing order (see :meth:`_quad_pts`)."""
        p = np.asarray(tool.point_m, dtype=float)
        ax = np.asarray(tool.axis, dtype=float)
        ax = ax / np.linalg.norm(ax)
        far = p + ax * 0.40                       # the shaft toward the port (clipped)
        band0, band1 = p - ax * BAND_HALF_M, p + ax * BAND_HALF_M
        lum = self._light(p[2])
        out: list[tuple[Array, Array, float, float, float, tuple[float, ...]]] = []
        # Shaft: dark grey, shaded in strips (a cylinder lit from the camera).
        strips = 6
        for i in range(strips):
            f0, f1 = -1.0 + 2.0 * i / strips, -1.0 + 2.0 * (i + 1) / strips
            shade = math.sqrt(max(0.0, 1.0 - (0.5 * (f0 + f1)) ** 2))
            g = (25.0 + 60.0 * shade) * lum
            out.append((band1, far, SHAFT_RADIUS_M, f0, f1, (g, g, g * 1.05)))
        # Marker band, shaded the same way, in its colour.
        col = np.array(MARKER_BGR[tool.colour % len(MARKER_BGR)], dtype=float)
        for i in range(strips):
            f0, f1 = -1.0 + 2.0 * i / strips, -1.0 + 2.0 * (i + 1) / strips
            shade = 0.55 + 0.45 * math.sqrt(max(0.0, 1.0 - (0.5 * (f0 + f1)) ** 2))
            out.append((band0, band1, SHAFT_RADIUS_M * 1.02, f0, f1,
                        tuple(float(c) for c in np.clip(col * shade * lum, 0, 255))))
        # Jaws: two tapered metal blades beyond the band.
        tip = p - ax * (BAND_HALF_M + JAW_LENGTH_M)
        side = np.cross(ax, np.array([0.0, 0.0, 1.0]))
        ns = float(np.linalg.norm(side))
        side = side / ns if ns > 1e-9 else np.array([1.0, 0.0, 0.0])
        for sgn in (-1.0, 1.0):
            root = band0 - ax * 0.0008 + side * sgn * SHAFT_RADIUS_M * 0.5
            end = tip + side * sgn * SHAFT_RADIUS_M * 1.6
            g = 150.0 * lum
            out.append((root, end, SHAFT_RADIUS_M * 0.45, -1.0, 1.0, (g, g, g * 1.02)))
        if self.cond.specular:
            # The coaxial light's specular line along the cylinder's centre, shaft and band.
            out.append((band0, far, SHAFT_RADIUS_M, -0.12, 0.12, (245.0, 245.0, 250.0)))
        return out

    def _image_polys(self, tools: list[ToolPose]
                     ) -> list[tuple[NDArray[np.int32], tuple[float, ...]]]:
        """The instruments' outlines in the distorted image, far to near (drawing order)."""
        prims: list[tuple[Array, Array, float, float, float, tuple[float, ...]]] = []
        for tool in self._far_to_near(tools):
            prims += self._tool_prims(tool)
        return self._to_image(prims)

    @staticmethod
    def _fill_polys(img: Image, polys: list[tuple[NDArray[np.int32], tuple[float, ...]]],
                    offset: tuple[int, int] = (0, 0)) -> None:
        """Fill ``polys`` into ``img``, ``offset`` the image's origin in the frame [px]."""
        sh = np.array(offset, np.int32) * _ONE
        for q, col in polys:
            cv2.fillPoly(img, [q - sh], col, cv2.LINE_AA, _SHIFT)

    def _footprint(self, polys: list[tuple[NDArray[np.int32], tuple[float, ...]]]
                   ) -> tuple[int, int, int, int] | None:
        """``(x0, y0, x1, y1)`` of ``polys`` in the distorted image (2 px margin), or None."""
        if not polys:
            return None
        allp = np.concatenate([p for p, _ in polys]).astype(float) / _ONE
        w, h = self.lens.size
        x0, y0 = np.floor(allp.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(allp.max(axis=0)).astype(int) + 3
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        return None if x1 <= x0 or y1 <= y0 else (int(x0), int(y0), int(x1), int(y1))

    def _tissue(self, T_camera_in_base: Array | None) -> Image:
        """The lit tissue plane as the lens sees it (distorted image, BGR)."""
        pl = self.plane
        if pl is None or T_camera_in_base is None:
            # A fronto-parallel plane at tissue_depth_m centred on the axis.
            R, o = np.eye(3), np.zeros(3)
            pl = Plane(np.array([0.0, 0.0, self.cond.tissue_depth_m]), np.array([1.0, 0, 0]),
                       np.array([0.0, 1.0, 0]))
        else:
            R, o = T_camera_in_base[:3, :3], T_camera_in_base[:3, 3]
        Hp = self.Pc @ np.column_stack([R.T @ pl.e1, R.T @ pl.e2, R.T @ (pl.origin - o)])
        m = self.tex_m_per_px
        c = self.texture.shape[0] / 2.0
        S = np.array([[m, 0.0, -c * m], [0.0, m, -c * m], [0.0, 0.0, 1.0]])
        G = np.linalg.inv(Hp @ S)                 # canvas px -> texture px
        gx, gy = self._grid_x, self._grid_y
        z = G[2, 0] * gx + G[2, 1] * gy + G[2, 2]
        tx = ((G[0, 0] * gx + G[0, 1] * gy + G[0, 2]) / z).astype(np.float32)
        ty = ((G[1, 0] * gx + G[1, 1] * gy + G[1, 2]) / z).astype(np.float32)
        w, h = self.lens.size
        mx = cv2.resize(tx, (w, h), interpolation=cv2.INTER_LINEAR)
        my = cv2.resize(ty, (w, h), interpolation=cv2.INTER_LINEAR)
        img = cv2.remap(self.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        depth = float((R.T @ (pl.origin - o))[2])
        return np.asarray(cv2.convertScaleAbs(img, alpha=self._light(depth)))

    def render(self, tools_at: Callable[[float], list[ToolPose]], t_s: float,
               frame_index: int, T_camera_in_base: Array | None = None) -> Rendered:
        """The frame captured at ``t_s`` (exposure centred on it). ``tools_at(t)`` gives the
        instruments at an instant; ``T_camera_in_base`` places the tissue plane (None: a
        fronto-parallel plane at ``tissue_depth_m``)."""
        out = self._tissue(T_camera_in_base)
        times = exposure_times(self.cond, t_s)
        n = len(times)
        at_capture = tools_at(t_s)  # drawn (the exposure's middle instant) and the truth
        if n == 1:
            self._fill_polys(out, self._image_polys(at_capture))
        else:
            samples = [self._image_polys(at_capture if t == t_s else tools_at(t))
                       for t in times]
            boxes = [b for b in (self._footprint(q) for q in samples) if b is not None]
            if boxes:
                # Only the instruments' footprint changes over the exposure: each instant is
                # drawn on a copy of the tissue there, and the instants averaged.
                x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
                x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
                roi = out[y0:y1, x0:x1]
                acc = np.zeros(roi.shape, np.float32)
                for q in samples:
                    layer = roi.copy()
                    self._fill_polys(layer, q, offset=(x0, y0))
                    cv2.accumulate(layer, acc)
                out[y0:y1, x0:x1] = cv2.convertScaleAbs(acc, alpha=1.0 / n)
        if self._haze is not None:
            keep, add = self._haze
            out = cv2.add(cv2.multiply(out, keep, scale=1.0 / 255.0), add)
        out = cv2.multiply(out, self._vignette, scale=1.0 / 255.0)
        if self._noise:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7104, int(frame_index)]))
            bank = self._noise[int(rng.integers(len(self._noise)))]
            out = cv2.add(out, bank, dtype=cv2.CV_8U)
        return Rendered(np.asarray(out), self.truth(at_capture))

    @staticmethod
    def _far_to_near(tools: list[ToolPose]) -> list[ToolPose]:
        return sorted(tools, key=lambda t: -t.point_m[2])

    # ------------------------------------------------------------------ truth

    def truth(self, tools: list[ToolPose]) -> dict[str, ToolTruth]:
        """Ground truth of ``tools`` (see :class:`ToolTruth`)."""
        out: dict[str, ToolTruth] = {}
        w, h = self.lens.size
        for tool in tools:
            p = np.asarray(tool.point_m, dtype=float)
            if p[2] <= NEAR_M:
                out[tool.id] = ToolTruth(None, None, None, False, 0.0)
                continue
            px = self.camera.project(p)
            pd = self.lens.project(p)[0]
            inside = bool(0.0 <= pd[0] < w and 0.0 <= pd[1] < h)
            vis = self._visible_fraction(tool, tools)
            out[tool.id] = ToolTruth((float(px[0]), float(px[1])), (float(pd[0]), float(pd[1])),
                                     float(p[2]), inside, vis)
        return out

    def _visible_fraction(self, tool: ToolPose, tools: list[ToolPose]) -> float:
        """Fraction of the band's outline area not covered by a nearer tool (on the canvas)."""
        p = np.asarray(tool.point_m, dtype=float)
        ax = np.asarray(tool.axis, dtype=float)
        ax = ax / np.linalg.norm(ax)
        band = self._quad(p - ax * BAND_HALF_M, p + ax * BAND_HALF_M, SHAFT_RADIUS_M)
        if band is None:
            return 0.0
        pts = band.astype(np.float64) / _ONE
        x0, y0 = np.floor(pts.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(pts.max(axis=0)).astype(int) + 2
        if x1 - x0 > 4000 or y1 - y0 > 4000:
            return 1.0
        shift = np.array([x0, y0]) * _ONE
        m_band = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(m_band, band - shift, 255, cv2.LINE_8, _SHIFT)
        area = int(np.count_nonzero(m_band))
        if area == 0:
            return 0.0
        occ = np.zeros_like(m_band)
        for other in tools:
            if other.id == tool.id or other.point_m[2] >= tool.point_m[2]:
                continue
            q = np.asarray(other.point_m, dtype=float)
            oa = np.asarray(other.axis, dtype=float)
            oa = oa / np.linalg.norm(oa)
            quad = self._quad(q - oa * (BAND_HALF_M + JAW_LENGTH_M), q + oa * 0.40,
                              SHAFT_RADIUS_M * 1.3)
            if quad is not None:
                cv2.fillConvexPoly(occ, quad - shift, 255, cv2.LINE_8, _SHIFT)
        hidden = int(np.count_nonzero(cv2.bitwise_and(m_band, occ)))
        return 1.0 - hidden / area


def render_plane_view(lens: Lens, texture: Image, m_per_px: float, T_target_in_camera: Array,
                      background: int = 90, noise_std: float = 1.5, seed: int = 0) -> Image:
    """The distorted view of a planar ``texture`` (pixel (0, 0) at the target frame's origin,
    x along its columns, y along its rows, ``m_per_px`` [m]) at pose ``T_target_in_camera``."""
    off, (cw, ch), Pc = _canvas(lens, 4)
    R, t = T_target_in_camera[:3, :3], T_target_in_camera[:3, 3]
    H = Pc @ np.column_stack([R[:, 0], R[:, 1], t]) @ np.diag([m_per_px, m_per_px, 1.0])
    canvas = cv2.warpPerspective(texture, H, (cw, ch), flags=cv2.INTER_AREA | cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT,
                                 borderValue=(background, background, background))
    mx, my = lens.undistort_maps()
    out = cv2.remap(canvas, mx + off[0], my + off[1], cv2.INTER_LINEAR).astype(np.float32)
    if noise_std > 0:
        rng = np.random.default_rng(seed)
        out += rng.standard_normal(out.shape, dtype=np.float32) * np.float32(noise_std)
    return np.clip(out, 0, 255).astype(np.uint8)


__all__ = [
    "MARKER_BGR",
    "Conditions",
    "Plane",
    "Rendered",
    "Renderer",
    "ToolPose",
    "ToolTruth",
    "exposure_times",
    "render_plane_view",
    "tissue_texture",
]

"""Top-down RGB rendering of a planar world for Gymnasium's ``render_mode="rgb_array"``.

The renderer rasterizes the static obstacles of a :class:`~envs.world_map.WorldMap` once into a
background image; each :meth:`TopDownRenderer.render` call copies it (or a window of it) and draws
the per-step layers on top. Everything is plain numpy: no OpenCV, PIL or matplotlib, so that a
render costs about a millisecond and adds no dependency.

Pixel conventions (shared by all primitives):

* an image is a ``(H, W, 3)`` ``uint8`` array, indexed ``img[row, col]``;
* a pixel position is a float pair ``(x_px, y_px) = (col, row)`` in continuous coordinates: pixel
  ``(row, col)`` covers ``[col, col + 1) x [row, row + 1)`` and its centre is ``(col + 0.5, row + 0.5)``;
* filled shapes cover exactly the pixels whose centres lie inside them;
* world x points right and world y points up, so image row 0 shows the largest y of the view.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from envs.world_map import WorldMap

Color = tuple[int, int, int]


# --------------------------------------------------------------------------------------------
# Primitives
# --------------------------------------------------------------------------------------------


def _color_array(color: Sequence[int]) -> np.ndarray:
    c = np.asarray(color, dtype=float).reshape(-1)
    if c.shape != (3,):
        raise ValueError(f"color must be an RGB triple, got {color!r}")
    return np.clip(np.rint(c), 0, 255).astype(np.uint8)


def _paint(region: np.ndarray, mask: np.ndarray, color: Sequence[int], alpha: float) -> None:
    """Paint ``color`` over the ``mask`` pixels of ``region`` (a view into the image), alpha-blended."""
    c = _color_array(color)
    where = mask[:, :, None]
    if alpha >= 1.0:
        np.copyto(region, c, where=where)
    elif alpha > 0.0:
        # Blend the whole block in float and round (deterministic, unbiased), then keep it only under
        # the mask: cheaper than gathering and scattering the masked pixels of a strided view.
        mixed = region.astype(np.float32) * np.float32(1.0 - alpha) + c.astype(np.float32) * np.float32(alpha)
        np.copyto(region, np.rint(mixed).astype(np.uint8), where=where)


def _check_image(img: np.ndarray) -> None:
    if not (isinstance(img, np.ndarray) and img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8):
        raise ValueError("img must be a (H, W, 3) uint8 array")


def _points_px(name: str, points: np.ndarray, min_rows: int = 1) -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < min_rows:
        raise ValueError(f"{name} must have shape (N, 2) with N >= {min_rows}, got {P.shape}")
    return P


def polygon_mask(vertices_px: np.ndarray, shape: tuple[int, int]) -> tuple[int, int, np.ndarray] | None:
    """Pixels of an image of ``shape`` whose centres lie inside a polygon (even-odd rule).

    The polygon is evaluated only over its bounding box clipped to the image, by a vectorized
    scanline: for every pixel row, each edge crossing the row's centre line toggles the inside
    state of all pixels to its right; a cumulative sum of the toggles gives the parity. The cost is
    ``O(rows * cols + rows * edges)`` of the bounding box, and the even-odd rule handles convex and
    non-convex simple polygons (and, as holes, self-overlapping ones).

    Args:
        vertices_px: ``(V, 2)`` vertices in pixel coordinates ``(x_px, y_px)``, open (the last
            vertex connects to the first), in either orientation.
        shape: ``(H, W)`` of the image.

    Returns:
        ``(row0, col0, mask)`` with ``mask`` a boolean ``(rows, cols)`` array for the image block
        starting at ``(row0, col0)``, or ``None`` if no pixel is covered (including polygons with
        fewer than 3 vertices, non-finite vertices, or entirely off the image).
    """
    V = _points_px("vertices_px", vertices_px)
    H, W = int(shape[0]), int(shape[1])
    if len(V) < 3 or not np.all(np.isfinite(V)):
        return None
    x, y = V[:, 0], V[:, 1]
    # Rows/cols whose pixel centres (k + 0.5) fall within the polygon's extent, clipped to the image.
    r0 = max(0, int(np.ceil(y.min() - 0.5)))
    r1 = min(H, int(np.floor(y.max() - 0.5)) + 1)
    c0 = max(0, int(np.ceil(x.min() - 0.5)))
    c1 = min(W, int(np.floor(x.max() - 0.5)) + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    n_rows, n_cols = r1 - r0, c1 - c0
    yc = np.arange(r0, r1, dtype=float) + 0.5
    x0, y0 = x, y
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    # Half-open test (y0 <= yc) != (y1 <= yc): a vertex exactly on a centre line is counted once,
    # and horizontal edges never cross (so the division below is safe).
    below0 = y0[None, :] <= yc[:, None]
    below1 = y1[None, :] <= yc[:, None]
    ri, ei = np.nonzero(below0 != below1)
    if len(ri) == 0:
        return None
    xc = x0[ei] + (yc[ri] - y0[ei]) * (x1[ei] - x0[ei]) / (y1[ei] - y0[ei])
    # First column whose centre is strictly right of the crossing; crossings left of the box toggle
    # from column 0, those right of it land in the spare last slot and are ignored.
    start = np.clip(np.floor(xc - 0.5) + 1 - c0, 0, n_cols).astype(np.intp)
    toggles = np.bincount(ri * (n_cols + 1) + start, minlength=n_rows * (n_cols + 1))
    toggles = toggles.reshape(n_rows, n_cols + 1)[:, :n_cols]
    mask = (np.cumsum(toggles, axis=1) & 1).astype(bool)
    return r0, c0, mask


def fill_polygon(img: np.ndarray, vertices_px: np.ndarray, color: Sequence[int], alpha: float = 1.0) -> None:
    """Fill a simple polygon (convex or not) in place, covering the pixels whose centres are inside.

    Args:
        img: ``(H, W, 3)`` ``uint8`` image, modified in place.
        vertices_px: ``(V, 2)`` vertices ``(x_px, y_px)``; parts off the image are clipped.
        color: RGB triple.
        alpha: opacity in ``[0, 1]``; below 1 the colour is blended with what is already there.
    """
    _check_image(img)
    hit = polygon_mask(vertices_px, img.shape[:2])
    if hit is None:
        return
    r0, c0, mask = hit
    _paint(img[r0 : r0 + mask.shape[0], c0 : c0 + mask.shape[1]], mask, color, float(np.clip(alpha, 0.0, 1.0)))


def fill_circle(
    img: np.ndarray, center_px: Sequence[float], radius_px: float, color: Sequence[int], alpha: float = 1.0
) -> None:
    """Fill a disk in place, covering the pixels whose centres are within ``radius_px`` of ``center_px``.

    Args:
        img: ``(H, W, 3)`` ``uint8`` image, modified in place.
        center_px: ``(x_px, y_px)`` centre; the disk may lie partly or fully off the image.
        radius_px: radius in pixels (a non-positive or non-finite radius draws nothing).
        color: RGB triple.
        alpha: opacity in ``[0, 1]``.
    """
    _check_image(img)
    cx, cy = (float(v) for v in np.asarray(center_px, dtype=float).reshape(2))
    r = float(radius_px)
    if not (np.isfinite(cx) and np.isfinite(cy) and np.isfinite(r) and r > 0):
        return
    H, W = img.shape[:2]
    r0 = max(0, int(np.ceil(cy - r - 0.5)))
    r1 = min(H, int(np.floor(cy + r - 0.5)) + 1)
    c0 = max(0, int(np.ceil(cx - r - 0.5)))
    c1 = min(W, int(np.floor(cx + r - 0.5)) + 1)
    if r0 >= r1 or c0 >= c1:
        return
    dy = (np.arange(r0, r1) + 0.5 - cy)[:, None]
    dx = (np.arange(c0, c1) + 0.5 - cx)[None, :]
    mask = dx * dx + dy * dy <= r * r
    _paint(img[r0:r1, c0:c1], mask, color, float(np.clip(alpha, 0.0, 1.0)))


def _clip_segments(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Liang-Barsky clipping of segments ``a -> b`` (``(N, 2)``) to the box ``[lo, hi]``.

    Returns the clipped endpoints of the segments that intersect the box. Clipping first keeps the
    number of samples proportional to what is visible, even for segments kilometres long.
    """
    d = b - a
    t0 = np.zeros(len(a))
    t1 = np.ones(len(a))
    keep = np.ones(len(a), dtype=bool)
    for axis in range(2):
        for p, q in ((-d[:, axis], a[:, axis] - lo[axis]), (d[:, axis], hi[axis] - a[:, axis])):
            parallel = p == 0
            keep &= ~(parallel & (q < 0))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
            t0 = np.where(~parallel & (p < 0), np.maximum(t0, t), t0)
            t1 = np.where(~parallel & (p > 0), np.minimum(t1, t), t1)
    keep &= t0 <= t1
    a, d, t0, t1 = a[keep], d[keep], t0[keep], t1[keep]
    return a + d * t0[:, None], a + d * t1[:, None]


def draw_segments(
    img: np.ndarray, starts_px: np.ndarray, ends_px: np.ndarray, color: Sequence[int], width: int = 1
) -> None:
    """Draw independent line segments ``starts_px[i] -> ends_px[i]`` in place.

    Each segment is sampled at most 0.5 px apart and a ``width x width`` square of pixels is stamped
    at every sample (centred on it), so a line is ``width`` pixels thick across its direction
    (up to ``width * sqrt(2)`` for diagonals). Segments are clipped to the image first; segments with
    a non-finite endpoint are skipped.

    Args:
        img: ``(H, W, 3)`` ``uint8`` image, modified in place.
        starts_px: ``(N, 2)`` segment starts ``(x_px, y_px)``.
        ends_px: ``(N, 2)`` segment ends.
        color: RGB triple.
        width: line thickness in pixels (at least 1).
    """
    _check_image(img)
    a = _points_px("starts_px", starts_px, 0)
    b = _points_px("ends_px", ends_px, 0)
    if a.shape != b.shape:
        raise ValueError(f"starts_px and ends_px must have the same shape, got {a.shape} and {b.shape}")
    finite = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    a, b = a[finite], b[finite]
    if len(a) == 0:
        return
    H, W = img.shape[:2]
    w = max(1, int(width))
    margin = w + 1.0
    a, b = _clip_segments(a, b, np.array([-margin, -margin]), np.array([W + margin, H + margin]))
    if len(a) == 0:
        return
    lengths = np.linalg.norm(b - a, axis=1)
    n = np.ceil(lengths / 0.5).astype(np.intp) + 1  # samples per segment, both endpoints included
    seg = np.repeat(np.arange(len(a)), n)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    t = k / np.maximum(n[seg] - 1, 1)
    d = b - a
    # A w x w square centred on the sample: for w = 1 the pixel containing it, for w = 2 the two
    # nearest pixel centres on each axis, and so on. Per-axis 1-D arrays: cheaper than (S, 2) gathers.
    half = (w - 1) / 2.0
    bx = np.floor(a[seg, 0] + d[seg, 0] * t - half).astype(np.intp)
    by = np.floor(a[seg, 1] + d[seg, 1] * t - half).astype(np.intp)
    # Samples 0.5 px apart mostly repeat the previous one's pixel; dropping those halves the stamps.
    fresh = np.ones(len(bx), dtype=bool)
    fresh[1:] = (bx[1:] != bx[:-1]) | (by[1:] != by[:-1])
    bx, by = bx[fresh], by[fresh]
    if w > 1:
        offs = np.arange(w)
        cols = np.broadcast_to((bx[:, None] + offs[None, :])[:, None, :], (len(bx), w, w)).ravel()
        rows = np.broadcast_to((by[:, None] + offs[None, :])[:, :, None], (len(by), w, w)).ravel()
    else:
        cols, rows = bx, by
    inside = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
    c = _color_array(color)
    if img.flags.c_contiguous:
        # One flat index per pixel is cheaper than a (row, col) pair of index arrays.
        img.reshape(-1, 3)[rows[inside] * W + cols[inside]] = c
    else:
        img[rows[inside], cols[inside]] = c


def draw_polyline(
    img: np.ndarray, points_px: np.ndarray, color: Sequence[int], width: int = 1, closed: bool = False
) -> None:
    """Draw a polyline through ``points_px`` in place (see :func:`draw_segments` for the stroke).

    Args:
        img: ``(H, W, 3)`` ``uint8`` image, modified in place.
        points_px: ``(P, 2)`` vertices ``(x_px, y_px)``; a single point draws one stamp.
        color: RGB triple.
        width: line thickness in pixels.
        closed: also join the last point to the first (a polygon outline).
    """
    P = _points_px("points_px", points_px, 0)
    if len(P) == 0:
        return
    if len(P) == 1:
        draw_segments(img, P, P, color, width)
        return
    ends = np.roll(P, -1, axis=0) if closed else P[1:]
    starts = P if closed else P[:-1]
    draw_segments(img, starts, ends, color, width)


# --------------------------------------------------------------------------------------------
# Renderer
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RenderStyle:
    """Colours (RGB) and sizes (pixels) of the rendered layers."""

    outside: Color = (200, 200, 200)
    floor: Color = (255, 255, 255)
    obstacle: Color = (70, 70, 70)
    border: Color = (40, 40, 40)
    border_px: int = 2
    free_region: Color = (120, 220, 120)
    free_region_alpha: float = 0.35
    free_region_outline: Color = (40, 150, 40)
    path: Color = (40, 90, 230)
    path_width: int = 2
    trajectory: Color = (245, 140, 20)
    trajectory_width: int = 2
    footprint: Color = (160, 160, 160)
    robot: Color = (220, 40, 40)
    robot_outline: Color = (120, 10, 10)
    robot_outline_width: int = 2
    reference: Color = (220, 0, 220)
    reference_radius_px: float = 4.0
    goal: Color = (0, 170, 0)
    goal_radius_px: float = 6.0
    heading_tick_px: float = 14.0
    heading_tick_width: int = 2


class TopDownRenderer:
    """Top-down RGB view of a :class:`WorldMap` with per-step overlays.

    Two rectangles define what is shown:

    * ``view`` (default: the world's bounds) is the part of the world rasterized into the static
      background, at ``pixels_per_metre`` (reduced so that its longer side is at most ``max_pixels``).
      Area outside the world's bounds is drawn in ``style.outside``.
    * ``view_size = (w_m, h_m)`` (default: none) turns on a follow camera: every frame is a window of
      that size cut from the background, centred on ``render(view_center=...)`` (on the view's centre
      if not given) and shifted, never shrunk, to stay inside ``view``. A window larger than ``view``
      along an axis is clamped to the view along that axis. Without ``view_size`` the whole view is
      returned and ``view_center`` is ignored.

    Either way every frame of one renderer has the same shape, :attr:`frame_shape`, as video
    recorders expect.

    Attributes:
        world: the rendered world.
        style: colours and pixel sizes.
        view: ``(x_min, x_max, y_min, y_max)`` of the background in metres.
        pixels_per_metre: effective scale (the mean of the two axis scales, which differ only by the
            rounding of the image size to whole pixels).
        background: ``(H, W, 3)`` read-only background of the whole view.
    """

    def __init__(
        self,
        world: WorldMap,
        pixels_per_metre: float = 40.0,
        view: tuple[float, float, float, float] | None = None,
        max_pixels: int = 1600,
        view_size: tuple[float, float] | None = None,
        style: RenderStyle | None = None,
    ) -> None:
        """Rasterize the static background.

        Args:
            world: obstacles and area bounds.
            pixels_per_metre: requested scale; lowered if the view would exceed ``max_pixels``.
            view: ``(x_min, x_max, y_min, y_max)`` in metres; default ``world.bounds``.
            max_pixels: cap on the longer side of the background, in pixels.
            view_size: ``(width, height)`` in metres of the follow-camera window, or ``None``.
            style: colours and sizes; default :class:`RenderStyle`.

        Raises:
            ValueError: on a non-positive scale or cap, an empty or non-finite view, or a
                non-positive view size.
        """
        self.world = world
        self.style = style if style is not None else RenderStyle()
        v = tuple(float(c) for c in (world.bounds if view is None else view))
        if len(v) != 4 or not all(np.isfinite(v)) or v[1] <= v[0] or v[3] <= v[2]:
            raise ValueError(f"view must be (x_min, x_max, y_min, y_max) with min < max, got {view!r}")
        if not (pixels_per_metre > 0 and np.isfinite(pixels_per_metre)) or int(max_pixels) < 1:
            raise ValueError("pixels_per_metre and max_pixels must be positive")
        self.view = v
        w_m, h_m = v[1] - v[0], v[3] - v[2]
        scale = min(float(pixels_per_metre), int(max_pixels) / max(w_m, h_m))
        self._W = max(1, min(int(max_pixels), int(round(w_m * scale))))
        self._H = max(1, min(int(max_pixels), int(round(h_m * scale))))
        # Per-axis scales make the view map exactly onto the whole-pixel image.
        self._sx, self._sy = self._W / w_m, self._H / h_m
        self.pixels_per_metre = float(np.sqrt(self._sx * self._sy))

        if view_size is None:
            self._win = (self._H, self._W)
        else:
            vw, vh = (float(c) for c in view_size)
            if not (vw > 0 and vh > 0 and np.isfinite(vw) and np.isfinite(vh)):
                raise ValueError(f"view_size must be positive (width, height), got {view_size!r}")
            self._win = (
                max(1, min(self._H, int(round(vh * self._sy)))),
                max(1, min(self._W, int(round(vw * self._sx)))),
            )
        self._follow = view_size is not None and self._win != (self._H, self._W)

        self.background = self._draw_background()
        self.background.setflags(write=False)

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        """``(H, W, 3)`` of the frames :meth:`render` returns."""
        return (self._win[0], self._win[1], 3)

    def world_to_pixel(self, points: np.ndarray) -> np.ndarray:
        """Map world points ``(..., 2)`` to background pixel coordinates ``(x_px, y_px)``."""
        P = np.asarray(points, dtype=float)
        out = np.empty(P.shape, dtype=float)
        out[..., 0] = (P[..., 0] - self.view[0]) * self._sx
        out[..., 1] = (self.view[3] - P[..., 1]) * self._sy
        return out

    def _draw_background(self) -> np.ndarray:
        st = self.style
        img = np.empty((self._H, self._W, 3), dtype=np.uint8)
        img[:] = _color_array(st.outside)
        x0, x1, y0, y1 = self.world.bounds
        area = self.world_to_pixel(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
        fill_polygon(img, area, st.floor)
        s = self.pixels_per_metre
        # One small bounding-box fill per obstacle: the loop is over shapes, never over pixels.
        for cx, cy, r in self.world.circles:
            fill_circle(img, self.world_to_pixel(np.array([cx, cy])), r * s, st.obstacle)
        for corners in self.world.box_corners():
            fill_polygon(img, self.world_to_pixel(corners), st.obstacle)
        # The border is a band just inside each edge of the area, so it stays visible when the area
        # coincides with the image edge and vanishes with the edge when the view excludes it.
        (left, bottom), (right, _), (_, top) = area[0], area[1], area[2]
        t = float(max(1, st.border_px))
        bands = [
            [(left, top), (left + t, top), (left + t, bottom), (left, bottom)],
            [(right - t, top), (right, top), (right, bottom), (right - t, bottom)],
            [(left, top), (right, top), (right, top + t), (left, top + t)],
            [(left, bottom - t), (right, bottom - t), (right, bottom), (left, bottom)],
        ]
        for band in bands:
            fill_polygon(img, np.array(band), st.border)
        return img

    def _window_origin(self, view_center: Sequence[float] | None) -> tuple[int, int]:
        """Top-left ``(row, col)`` of the frame inside the background."""
        if not self._follow:
            return 0, 0
        h, w = self._win
        if view_center is None:
            c = np.array([(self._W) / 2.0, (self._H) / 2.0])
        else:
            c = self.world_to_pixel(np.asarray(view_center, dtype=float).reshape(2))
            if not np.all(np.isfinite(c)):
                c = np.array([(self._W) / 2.0, (self._H) / 2.0])
        col = int(np.clip(np.rint(c[0] - w / 2.0), 0, self._W - w))
        row = int(np.clip(np.rint(c[1] - h / 2.0), 0, self._H - h))
        return row, col

    def render(
        self,
        *,
        robot_polygon: np.ndarray | None = None,
        free_region: np.ndarray | None = None,
        path: np.ndarray | None = None,
        trajectory: np.ndarray | None = None,
        reference: Sequence[float] | None = None,
        goal: Sequence[float] | None = None,
        footprints: Sequence[np.ndarray] | None = None,
        view_center: Sequence[float] | None = None,
    ) -> np.ndarray:
        """Draw one frame.

        Layers, bottom to top: background, free region (translucent fill and outline), path,
        trajectory, old footprints (thin outlines), robot (filled, outlined), reference, goal.
        All geometry is in world coordinates (metres); ``None`` skips a layer.

        Args:
            robot_polygon: ``(K, 2)`` robot footprint vertices.
            free_region: ``(V, 2)`` vertices of the certified free region.
            path: ``(P, 2)`` planned path polyline.
            trajectory: ``(T, 2)`` travelled positions.
            reference: ``(x, y, yaw)`` of the tracked reference; drawn as a dot with a heading tick.
            goal: ``(x, y, yaw)`` of the goal; drawn as a dot with a heading tick.
            footprints: earlier ``(K, 2)`` robot footprints.
            view_center: ``(x, y)`` the follow camera centres on (see the class docstring).

        Returns:
            A new ``(H, W, 3)`` ``uint8`` array of shape :attr:`frame_shape`.

        Raises:
            ValueError: if an array argument has the wrong shape.
        """
        st = self.style
        r0, c0 = self._window_origin(view_center)
        h, w = self._win
        img = self.background[r0 : r0 + h, c0 : c0 + w].copy()
        shift = np.array([c0, r0], dtype=float)

        def px(points: np.ndarray, name: str, min_rows: int) -> np.ndarray:
            return self.world_to_pixel(_points_px(name, points, min_rows)) - shift

        if free_region is not None:
            poly = px(free_region, "free_region", 3)
            fill_polygon(img, poly, st.free_region, st.free_region_alpha)
            draw_polyline(img, poly, st.free_region_outline, 1, closed=True)
        if path is not None:
            draw_polyline(img, px(path, "path", 0), st.path, st.path_width)
        if trajectory is not None:
            draw_polyline(img, px(trajectory, "trajectory", 0), st.trajectory, st.trajectory_width)
        if footprints:
            # All outlines in one call: the segments of every closed footprint, concatenated.
            polys = [px(f, "footprints[i]", 2) for f in footprints]
            starts = np.concatenate(polys)
            ends = np.concatenate([np.roll(p, -1, axis=0) for p in polys])
            draw_segments(img, starts, ends, st.footprint, 1)
        if robot_polygon is not None:
            poly = px(robot_polygon, "robot_polygon", 3)
            fill_polygon(img, poly, st.robot)
            draw_polyline(img, poly, st.robot_outline, st.robot_outline_width, closed=True)
        for pose, color, radius in (
            (reference, st.reference, st.reference_radius_px),
            (goal, st.goal, st.goal_radius_px),
        ):
            if pose is not None:
                self._draw_pose(img, pose, shift, color, radius)
        return img

    def _draw_pose(
        self, img: np.ndarray, pose: Sequence[float], shift: np.ndarray, color: Color, radius: float
    ) -> None:
        p = np.asarray(pose, dtype=float).reshape(-1)
        if p.shape != (3,):
            raise ValueError(f"a pose must be (x, y, yaw), got shape {p.shape}")
        c = self.world_to_pixel(p[:2]) - shift
        fill_circle(img, c, radius, color)
        # Image y points down, so a heading yaw maps to (cos yaw, -sin yaw) in pixels.
        tip = c + self.style.heading_tick_px * np.array([np.cos(p[2]), -np.sin(p[2])])
        draw_segments(img, c[None, :], tip[None, :], color, self.style.heading_tick_width)

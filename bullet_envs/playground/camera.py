"""The PlayGround robot camera: TinyRenderer for the bodies, the floor filled in exactly.

Of a 64 x 64 TinyRenderer frame of the arena, the floor cost about 60% (measured): its two
30 x 30 m triangles reach behind the camera, so they are clipped against the near plane and
rasterised over bounding boxes of most of the image. With the floor, now and then a whole
frame came out black (3 of 1,408 frames of two random rollouts; without it, none). The
floor is flat and lit by a directional light, so TinyRenderer gives every floor pixel the
same colour. The camera therefore renders with the floor's visual made transparent
(TinyRenderer skips objects of zero alpha) and paints the floor colour, measured once by a
tiny render of a bare floor spot, into every background pixel whose ray meets the floor's
top (z = 0) inside the floor (|x|, |y| <= ``floor_half``) and nearer than the far plane.
The rays sample TinyRenderer's pixel positions (pixel corners, image flipped vertically),
so the frames equal a render with the floor pixel for pixel (tested), except the black
ones and single pixels at the foot of an object that the floor hid by z-fighting. The
robot's own visuals lie behind the camera and are made transparent as well.
``visuals_shown()`` restores all of them, for overview renders. Only colours change: the
physics never sees visuals.

The floor test is made only where it can change a pixel (issue 23): rows that no floor
pixel can reach (the sky of an upright camera) are skipped, and rows whose every pixel
passes it need only TinyRenderer's depth (nothing drawn there); the matrix product is left
for the rows in between, which the robot camera upright in the arena almost never has
(``RobotCamera._floor_rows``). The frames stay bit for bit those of the test over every
pixel.
"""
from __future__ import annotations

import bisect
import contextlib
import math
from typing import Dict, List, Sequence, Tuple

import numpy as np
import pybullet

_FLOOR_RGB: Dict[Tuple[float, ...], np.ndarray] = {}  # floor rgba -> its rendered colour


def floor_colour(client: int, floor_rgba: Sequence[float], floor_half: float) -> np.ndarray:
    """The uint8 RGB that TinyRenderer gives the lit floor top, rendered once per colour.

    Call it while the floor is visible and nothing else stands near the floor's corner
    ``(-floor_half + 2, -floor_half + 2)``, which a 4 x 4 camera looks straight down at."""
    key = tuple(float(v) for v in floor_rgba)
    if key not in _FLOOR_RGB:
        x = y = -floor_half + 2.0
        view = pybullet.computeViewMatrix([x, y, 1.0], [x, y, 0.0], [1.0, 0.0, 0.0],
                                          physicsClientId=client)
        proj = pybullet.computeProjectionMatrixFOV(10.0, 1.0, 0.1, 5.0, physicsClientId=client)
        _, _, rgba, _, _ = pybullet.getCameraImage(
            4, 4, viewMatrix=view, projectionMatrix=proj, renderer=pybullet.ER_TINY_RENDERER,
            shadow=0, flags=pybullet.ER_NO_SEGMENTATION_MASK, physicsClientId=client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(16, 4)[:, :3]
        if not (rgb == rgb[0]).all():
            raise RuntimeError(f"the floor test render is not uniform: {np.unique(rgb, axis=0)}")
        _FLOOR_RGB[key] = rgb[0].copy()
    return _FLOOR_RGB[key]


class RobotCamera:
    """A square pinhole camera that renders ``size`` x ``size`` RGB frames (uint8).

    Args:
        client: PyBullet client id.
        size: image side in pixels.
        fov_deg: field of view (horizontal = vertical).
        near, far: clipping planes (metres).
        floor_half: half side of the square floor (metres), its top at z = 0.
    """

    def __init__(self, client: int, size: int, fov_deg: float, near: float, far: float,
                 floor_half: float):
        self.client = client
        self.size = int(size)
        self.far = float(far)
        self.floor_half = float(floor_half)
        self.projection = pybullet.computeProjectionMatrixFOV(
            fov=fov_deg, aspect=1.0, nearVal=near, farVal=far, physicsClientId=client)
        # The ray of pixel (row, col) in world coordinates is a right + b up + forward
        # (depth 1 along the view axis), (a, b, 1) = column row * side + col of _rays.
        # TinyRenderer samples pixel corners: x = col, y = side - 1 - row (it flips the
        # image), ndc = 2 x / side - 1, a = ndc_x tan(fov / 2), b = ndc_y tan(fov / 2).
        side = self.size
        tan = math.tan(math.radians(fov_deg) / 2.0)
        k = np.arange(side, dtype=np.float64)
        a = (2.0 * k / side - 1.0) * tan
        b = (2.0 * (side - 1 - k) / side - 1.0) * tan
        self._rays = np.stack([np.tile(a, side), np.repeat(b, side), np.ones(side * side)])
        # for the rows that can hold floor pixels (_floor_rows): the same floats as _rays
        self._tan = tan
        self._a_first, self._a_last = float(a[0]), float(a[-1])
        self._b = [float(v) for v in b]
        self._neg_b = [-v for v in self._b]
        self._hidden: List[Tuple[int, int, int, Tuple[float, ...]]] = []
        self.floor_rgb = np.zeros(3, np.uint8)
        self._floor_rgba32 = np.zeros(1, np.uint32)
        self._floor_image = np.zeros((self.size, self.size, 3), np.uint8)

    # ------------------------------------------------------------ the world
    def attach(self, floor_body: int, robot_body: int) -> None:
        """Take a freshly built world: measure the floor colour, hide the floor's visual
        and the robot's (call once after every world build)."""
        cid = self.client
        shapes = pybullet.getVisualShapeData(floor_body, physicsClientId=cid)
        floor = [s for s in shapes if s[1] == -1]
        if len(floor) != 1:
            raise ValueError(f"body {floor_body} has {len(floor)} base visuals, expected 1")
        self.floor_rgb = floor_colour(cid, floor[0][7], self.floor_half)
        self._floor_rgba32 = np.append(self.floor_rgb, np.uint8(255)).view(np.uint32)
        self._floor_image = np.empty((self.size, self.size, 3), np.uint8)
        self._floor_image[:] = self.floor_rgb
        self._hidden = []
        for body, shapes in ((floor_body, floor),
                             (robot_body, pybullet.getVisualShapeData(robot_body,
                                                                      physicsClientId=cid))):
            index: Dict[int, int] = {}
            for s in shapes:  # (body, link, ..., rgba at 7); shape index within its link
                link = s[1]
                index[link] = index.get(link, -1) + 1
                self._hidden.append((body, link, index[link], tuple(s[7])))
        self._set_alpha(False)

    def _set_alpha(self, shown: bool) -> None:
        for body, link, shape, rgba in self._hidden:
            pybullet.changeVisualShape(body, link, shapeIndex=shape,
                                       rgbaColor=list(rgba if shown else rgba[:3] + (0.0,)),
                                       physicsClientId=self.client)

    @contextlib.contextmanager
    def visuals_shown(self):
        """Show the floor and the robot while the block runs (for overview renders)."""
        self._set_alpha(True)
        try:
            yield
        finally:
            self._set_alpha(False)

    # ------------------------------------------------------------- rendering
    def render(self, eye: Sequence[float], forward: Sequence[float],
               up: Sequence[float]) -> np.ndarray:
        """Frame (size, size, 3) of a camera at ``eye`` looking along the unit vector
        ``forward``, ``up`` a unit vector orthogonal to it."""
        side, cid = self.size, self.client
        ex, ey, ez = eye
        fx, fy, fz = forward
        ux, uy, uz = up
        view = pybullet.computeViewMatrix([ex, ey, ez], [ex + fx, ey + fy, ez + fz],
                                          [ux, uy, uz], physicsClientId=cid)
        _, _, rgba, depth, _ = pybullet.getCameraImage(
            side, side, viewMatrix=view, projectionMatrix=self.projection,
            renderer=pybullet.ER_TINY_RENDERER, shadow=0,
            flags=pybullet.ER_NO_SEGMENTATION_MASK, physicsClientId=cid)
        if type(rgba) is not np.ndarray:  # PyBullet built without numpy: tuples
            rgba = np.asarray(rgba, dtype=np.uint8).reshape(side, side, 4)
            depth = np.asarray(depth, dtype=np.float32).reshape(side, side)
        cv2 = _CV2 or _cv2()
        rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)  # ~20x faster than a numpy copy
        if ez > 0.0:
            coeffs = self._floor_coefficients(ex, ey, ez, fx, fy, fz, ux, uy, uz)
            start, stop, mix_start, mix_stop = self._floor_rows(coeffs)
            if start < stop:  # rows [start, stop) may hold floor pixels, the others cannot
                # 255 where nothing is drawn (TinyRenderer's depth 1: the far plane)
                floor = cv2.compare(depth[start:stop], 1.0, cv2.CMP_GE)
                if mix_start < mix_stop:  # rows where the five tests must be made
                    tests = np.logical_and.reduce(
                        np.array(coeffs) @ self._rays[:, mix_start * side:mix_stop * side]
                        <= 0.0, axis=0)
                    floor[mix_start - start:mix_stop - start][~tests.reshape(-1, side)] = 0
                rgb[start:stop] = cv2.copyTo(self._floor_image[start:stop], floor,
                                             rgb[start:stop])
        return rgb

    def _floor_coefficients(self, ex, ey, ez, fx, fy, fz, ux, uy, uz):
        """Floor pixels: the ray d (see __init__) goes down, dz <= -ez / far (hit depth
        -ez / dz within the far plane), and hits inside the floor, |ex - ez dx / dz| <= L
        (and the same for y), i.e. +-(ez dx - ex dz) + L dz <= 0 as dz < 0. All five are
        linear in (a, b, 1): rows w of world coefficients, times [r u f]; a pixel is floor
        where all five (rows of the result) are <= 0."""
        rx, ry, rz = fy * uz - fz * uy, fz * ux - fx * uz, fx * uy - fy * ux
        half = self.floor_half
        coeffs = []
        for w1, w2, w3, c in ((0.0, 0.0, 1.0, ez / self.far),
                              (ez, 0.0, half - ex, 0.0), (-ez, 0.0, half + ex, 0.0),
                              (0.0, ez, half - ey, 0.0), (0.0, -ez, half + ey, 0.0)):
            coeffs.append((w1 * rx + w2 * ry + w3 * rz, w1 * ux + w2 * uy + w3 * uz,
                           w1 * fx + w2 * fy + w3 * fz + c))
        return coeffs

    def _floor_rows(self, coeffs) -> Tuple[int, int, int, int]:
        """Which image rows need the floor tests: ``(start, stop, mix_start, mix_stop)``.
        No pixel outside rows ``[start, stop)`` is floor; inside, the pixels of the rows
        outside ``[mix_start, mix_stop)`` pass all five tests (they are floor wherever
        nothing is drawn), and only the rows ``[mix_start, mix_stop)`` need the matrix
        product. For an upright camera: the sky above the horizon, a band of rows at the
        horizon (the far plane, the floor's edges), and the floor below it.

        A test ``p a + q b + r <= 0`` (a along the row, b the row's) has, over a row, the
        least value ``q b + r + min(p a_first, p a_last)`` and the largest ``q b + r +
        max(...)``. A row is skipped where the least value of some test exceeds a margin
        (1e-9 of the test's scale, ~10^6 times the product's rounding error) and called
        "all pass" where the largest value of every test is below minus the margin, so
        the product gives the same answer there. Both are monotone in the row (b falls
        row by row): per test a prefix or a suffix of the rows, found by bisection and
        checked at its boundary row. The product over a band of rows gives the same bits
        as over the whole image (OpenBLAS computes each element alike; checked on 3,000
        random coefficient sets). Frames are bit-identical to the test over every pixel
        (``floor_mask_full``; tests/test_playground_camera_rows.py)."""
        side, a0, a1, tan = self.size, self._a_first, self._a_last, self._tan
        b, neg_b = self._b, self._neg_b  # b descending, -b ascending
        left, right = bisect.bisect_left, bisect.bisect_right
        start, stop = 0, side            # rows that may hold floor pixels
        all_lo, all_hi = 0, side         # rows whose every pixel passes every test
        for p, q, r in coeffs:  # (plain comparisons: abs/min/max calls cost more here)
            tol = 1e-9 * ((p if p >= 0.0 else -p) * tan + (q if q >= 0.0 else -q) * tan
                          + (r if r >= 0.0 else -r))
            half = 0.5 * tol
            pa0, pa1 = p * a0, p * a1
            if pa0 <= pa1:
                least, most = r + pa0, r + pa1
            else:
                least, most = r + pa1, r + pa0
            if q > 0.0:  # values fall row by row
                k = left(neg_b, (least - tol) / q)  # the rows b > (tol - least) / q
                while k > 0 and not q * b[k - 1] + least > half:
                    k -= 1
                if k > start:
                    start = k                        # a prefix of rows fails this test
                k = right(neg_b, (most + tol) / q)  # the rows b < (-tol - most) / q
                while k < side and not q * b[k] + most < -half:
                    k += 1
                if k > all_lo:
                    all_lo = k                       # a suffix passes it everywhere
            elif q < 0.0:  # values rise row by row
                k = right(neg_b, (least - tol) / q)  # the rows b < (tol - least) / q
                while k < side and not q * b[k] + least > half:
                    k += 1
                if k < stop:
                    stop = k                         # a suffix fails
                k = left(neg_b, (most + tol) / q)   # the rows b > (-tol - most) / q
                while k > 0 and not q * b[k - 1] + most < -half:
                    k -= 1
                if k < all_hi:
                    all_hi = k                       # a prefix passes
            else:  # the same in every row
                if least > half:
                    stop = 0
                if not most < -half:
                    all_hi = 0
        if start >= stop:
            return 0, 0, 0, 0
        lo, hi = max(all_lo, start), min(all_hi, stop)  # the all-pass rows that may be floor
        if lo >= hi:
            return start, stop, start, stop
        if lo == start:
            return start, stop, hi, stop
        if hi == stop:
            return start, stop, start, lo
        return start, stop, start, stop  # all-pass rows in the middle: test every row

    def floor_mask_full(self, eye, forward, up, depth) -> np.ndarray:
        """The floor test over every pixel, as the camera did before it skipped rows
        (the reference for the tests): bool (size, size)."""
        (ex, ey, ez), (fx, fy, fz), (ux, uy, uz) = eye, forward, up
        if not ez > 0.0:
            return np.zeros((self.size, self.size), bool)
        coeffs = self._floor_coefficients(ex, ey, ez, fx, fy, fz, ux, uy, uz)
        floor = np.logical_and.reduce(np.array(coeffs) @ self._rays <= 0.0, axis=0)
        floor &= np.asarray(depth).reshape(-1) >= 1.0
        return floor.reshape(self.size, self.size)


_CV2 = None


def _cv2():
    """OpenCV, imported on first use (importing it takes 0.3-2 s; state envs never need
    it)."""
    global _CV2
    if _CV2 is None:
        import cv2
        _CV2 = cv2
    return _CV2

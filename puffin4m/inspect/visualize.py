"""Pictures for people: camera-map previews (latitude colours, up-vector arrows, horizon), and a
view's camera drawn over it: its horizon, its vertical vanishing point and a camera-map inset."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from puffin4m.geometry.camera import corner_distortion, distort, focal_from_vfov, gravity_in_camera
from puffin4m.geometry.perspective_fields import camera_map, horizon_polylines, split_camera_map

HORIZON_COLOUR = (255, 210, 0)
VERTICAL_COLOUR = (0, 225, 255)
OUTLINE_COLOUR = (0, 0, 0)


def camera_map_preview(cmap: np.ndarray, arrow_spacing: int = 32) -> np.ndarray:
    """(h, w, 3) uint8 RGB: latitude as a colour map (blue -90 deg .. red +90 deg), the horizon
    (latitude 0) in white, and the up vector as arrows on a grid."""
    up, lat = split_camera_map(cmap)
    levels = np.clip((lat / np.pi + 0.5) * 255.0, 0, 255).astype(np.uint8)
    image = cv2.cvtColor(cv2.applyColorMap(levels, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    image[np.abs(np.diff(np.sign(lat), axis=0, prepend=np.sign(lat[:1]))) > 0] = 255
    h, w = lat.shape
    length = 0.4 * arrow_spacing
    for y in range(arrow_spacing // 2, h, arrow_spacing):
        for x in range(arrow_spacing // 2, w, arrow_spacing):
            tip = (int(round(x + length * up[y, x, 0])), int(round(y + length * up[y, x, 1])))
            cv2.arrowedLine(image, (x, y), tip, (0, 0, 0), 1, cv2.LINE_AA, tipLength=0.3)
    return image


@dataclass(frozen=True)
class VerticalVanishingPoint:
    """Where vertical scene lines meet in a view: the point the up-vector field converges to (the
    zenith, pitch > 0) or spreads from (the nadir, pitch < 0)."""

    point: np.ndarray | None  # (x, y) pixels; None at infinity (pitch 0)
    direction: np.ndarray  # unit (x, y) from the principal point towards it
    kind: str  # "zenith" or "nadir"

    def inside(self, width: int, height: int) -> bool:
        """Whether the point lies in the image (pixel edges at -0.5 and size - 0.5)."""
        return self.point is not None and bool(
            np.all((self.point >= -0.5) & (self.point <= (width - 0.5, height - 0.5)))
        )


def vertical_vanishing_point(
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    lens: str = "pinhole",
    k1: float = 0.0,
) -> VerticalVanishingPoint:
    """The vertical vanishing point of a view: the zero of its up field (g_x - g_z u,
    g_y - g_z v), at (u, v) = (g_x, g_y) / g_z, distorted through the lens (a radial map keeps
    its direction from the principal point). Through a lens, a point whose ray lies beyond the
    image corner's is outside the image: it is put ten image diagonals out in its direction."""
    g = gravity_in_camera(roll, pitch)
    toward = g[:2] if g[2] >= 0 else -g[:2]
    direction = toward / max(float(np.linalg.norm(toward)), 1e-12)
    point = None
    if abs(g[2]) > 1e-12:
        focal = float(focal_from_vfov(vfov, height))
        point = np.array([width / 2.0, height / 2.0]) + focal * g[:2] / g[2]
        if lens != "pinhole":
            ray, corner = g[:2] / g[2], np.hypot(width / 2.0, height / 2.0) / focal
            reach = corner / (1.0 + corner_distortion(lens, k1, width, height, focal))
            ray = (
                distort(ray, lens, k1) if np.linalg.norm(ray) <= reach else 10 * corner * direction
            )
            point = np.array([width / 2.0, height / 2.0]) + focal * ray
    return VerticalVanishingPoint(point, direction, "zenith" if g[2] >= 0 else "nadir")


def draw_text(
    image: np.ndarray,
    text: str,
    origin: tuple[int, int],
    colour,
    scale: float = 0.4,
    outline: bool = True,
) -> None:
    """Write one line of text in place (origin: its baseline's left end), outlined in black so
    that it reads on any picture."""
    if outline:
        cv2.putText(
            image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, OUTLINE_COLOUR, 3, cv2.LINE_AA
        )
    cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _to_display(points: np.ndarray, scale: float) -> np.ndarray:
    """Pixel coordinates of a width x height view in a copy resized by `scale` (pixel centres)."""
    return (np.asarray(points, float) + 0.5) * scale - 0.5


def camera_overlay(
    display: np.ndarray,
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    lens: str = "pinhole",
    k1: float = 0.0,
) -> np.ndarray:
    """A copy of a view resized for display (h', w', 3 uint8 RGB, from the width x height crop the
    camera describes) with its horizon, its vertical vanishing point (a mark, or an arrow towards
    it when it lies outside) and a camera-map inset in the top-right corner."""
    image = np.ascontiguousarray(display, dtype=np.uint8).copy()
    shown_h, shown_w = image.shape[:2]
    scale = shown_w / width
    lines = horizon_polylines(roll, pitch, vfov, width, height, lens, k1)
    if lines:
        points = [  # 4 fractional bits
            np.round(_to_display(line, scale) * 16).astype(np.int32) for line in lines
        ]
        for colour, thickness in ((OUTLINE_COLOUR, 4), (HORIZON_COLOUR, 2)):
            cv2.polylines(image, points, False, colour, thickness, cv2.LINE_AA, shift=4)
    vanishing = vertical_vanishing_point(roll, pitch, vfov, width, height, lens, k1)
    if vanishing.inside(width, height):
        tip = tuple(int(v) for v in np.round(_to_display(vanishing.point, scale)))
        cv2.circle(image, tip, 6, OUTLINE_COLOUR, 4, cv2.LINE_AA)
        cv2.circle(image, tip, 6, VERTICAL_COLOUR, 2, cv2.LINE_AA)
    else:
        centre = np.array([shown_w / 2.0, shown_h / 2.0])
        end = centre + 0.3 * min(shown_w, shown_h) * vanishing.direction
        tail, tip = (tuple(int(v) for v in np.round(p)) for p in (centre, end))
        for colour, thickness in ((OUTLINE_COLOUR, 4), (VERTICAL_COLOUR, 2)):
            cv2.arrowedLine(image, tail, tip, colour, thickness, cv2.LINE_AA, tipLength=0.2)
    draw_text(image, vanishing.kind, (tip[0] + 8, tip[1] + 4), VERTICAL_COLOUR)
    _paste_inset(image, roll, pitch, vfov, width, height, lens, k1)
    return image


def _paste_inset(
    image: np.ndarray,
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    lens: str = "pinhole",
    k1: float = 0.0,
    fraction: float = 0.25,
    margin: int = 4,
) -> None:
    """The view's camera map preview, a quarter of the image wide, framed in white, top right
    (through the lens: k1 is focal-normalised, so it holds at any scale of the view)."""
    inset_w = max(8, int(image.shape[1] * fraction))
    inset_h = max(8, int(round(inset_w * height / width)))
    inset = camera_map_preview(
        camera_map(roll, pitch, vfov, inset_w, inset_h, lens=lens, k1=k1),
        arrow_spacing=max(8, inset_w // 4),
    )
    x0 = image.shape[1] - inset_w - margin
    image[margin : margin + inset_h, x0 : x0 + inset_w] = inset
    cv2.rectangle(image, (x0 - 1, margin - 1), (x0 + inset_w, margin + inset_h), (255, 255, 255), 1)

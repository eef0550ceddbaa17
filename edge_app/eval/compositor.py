"""The benchmark scenes' compositor: sprites placed on the ground plane and painted far to
near onto a background (vtest.avi's empty plate or a floor cast from the camera pose), with
synthetic depth from the same geometry."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from edge_app.eval.sim import CameraPose, project
from edge_app.eval.scenes_settings import ScenesSettings
from edge_app.eval.sprites import Sprite


@dataclass
class Placed:
    """A person's sprite placed in the image: integer rectangle (unclipped) and depth."""

    pid: int
    rect: tuple          # x1, y1, x2, y2 (ints, x2/y2 exclusive)
    depth: float         # camera z of the body centre (m)
    sprite: Sprite


def place_person(pid: int, ground_xy, pose: CameraPose, sprite: Sprite, s: ScenesSettings) -> Optional[Placed]:
    """Where a ``person_height_m`` person at ``ground_xy`` appears: the sprite's foreground is
    scaled to the projected height and stands on the projected foot point."""
    g = np.asarray(ground_xy, np.float64)
    pts = np.array([[g[0], g[1], 0.0], [g[0], g[1], s.person_height_m], [g[0], g[1], s.person_height_m / 2]])
    cam = pose.world_to_camera(pts)
    if np.any(cam[:2, 2] <= s.near_clip_m):
        return None
    uv = project(cam[:2], s.focal_px, s.image_width / 2.0, s.image_height / 2.0)
    (u_foot, v_foot), (_, v_head) = uv
    height = v_foot - v_head
    sh, sw = sprite.mask.shape
    width = height * sw / sh
    x1, y1 = int(round(u_foot - width / 2)), int(round(v_head))
    w, h = max(1, int(round(width))), max(1, int(round(height)))
    if x1 >= s.image_width or x1 + w <= 0 or y1 >= s.image_height or y1 + h <= 0:
        return None
    return Placed(pid, (x1, y1, x1 + w, y1 + h), float(cam[2, 2]), sprite)


def _sprite_in_image(p: Placed, W: int, H: int):
    """(bgr, alpha in [0, 1], image slice, full mask area) of the clipped, scaled sprite."""
    x1, y1, x2, y2 = p.rect
    w, h = x2 - x1, y2 - y1
    sh, sw = p.sprite.mask.shape
    cx1, cy1, cx2, cy2 = max(x1, 0), max(y1, 0), min(x2, W), min(y2, H)
    if w * h <= 4 * W * H:
        interp = cv2.INTER_AREA if h < sh else cv2.INTER_LINEAR
        bgr = cv2.resize(p.sprite.bgr, (w, h), interpolation=interp)
        alpha = cv2.resize(p.sprite.mask, (w, h), interpolation=interp)
        full_area = float(np.count_nonzero(alpha >= 128))
        sl = (slice(cy1 - y1, cy2 - y1), slice(cx1 - x1, cx2 - x1))
        bgr, alpha = bgr[sl], alpha[sl]
    else:  # a person right in front of the lens: scale only the part inside the image
        m = np.array([[w / sw, 0.0, x1 - cx1], [0.0, h / sh, y1 - cy1]])
        size = (cx2 - cx1, cy2 - cy1)
        bgr = cv2.warpAffine(p.sprite.bgr, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        alpha = cv2.warpAffine(p.sprite.mask, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        full_area = float(np.count_nonzero(p.sprite.mask >= 128)) * (w / sw) * (h / sh)
    return bgr, alpha.astype(np.float32) / 255.0, (slice(cy1, cy2), slice(cx1, cx2)), full_area


@dataclass
class Rendered:
    bgr: np.ndarray
    depth: np.ndarray          # float32 metres, NaN = no reading
    labels: np.ndarray         # int32 index into ``placed`` of the visible person, -1 background
    placed: list               # list[Placed], in the order given
    visible: np.ndarray        # [N] share of each person's foreground that is seen
    in_image: np.ndarray       # [N] share of each person's foreground inside the image
    boxes: np.ndarray          # [N, 4] sprite extents clipped to the image (x1 y1 x2 y2)


def render(background: np.ndarray, bg_depth: np.ndarray, placed: list, s: ScenesSettings) -> Rendered:
    """Paint ``placed`` far to near (painter's algorithm) onto copies of the background."""
    H, W = background.shape[:2]
    img = background.astype(np.float32).copy()
    depth = bg_depth.astype(np.float32).copy()
    labels = np.full((H, W), -1, np.int32)
    full = np.zeros(len(placed))
    inside = np.zeros(len(placed))
    for i in sorted(range(len(placed)), key=lambda k: (-placed[k].depth, placed[k].pid)):
        bgr, a, sl, full_area = _sprite_in_image(placed[i], W, H)
        full[i] = full_area
        inside[i] = float(np.count_nonzero(a >= 0.5))
        img[sl] = img[sl] * (1.0 - a[..., None]) + bgr.astype(np.float32) * a[..., None]
        solid = a >= 0.5
        labels[sl][solid] = i
        depth[sl][solid] = placed[i].depth
    counts = np.bincount(labels.ravel() + 1, minlength=len(placed) + 1)[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        visible = np.where(full > 0, counts / np.maximum(full, 1e-9), 0.0)
        in_image = np.where(full > 0, inside / np.maximum(full, 1e-9), 0.0)
    boxes = np.array([[max(p.rect[0], 0), max(p.rect[1], 0), min(p.rect[2], W), min(p.rect[3], H)]
                      for p in placed], dtype=np.float64).reshape(-1, 4)
    out = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return Rendered(out, depth, labels, placed, np.minimum(visible, 1.0), np.minimum(in_image, 1.0), boxes)


def camera_rays(s: ScenesSettings) -> np.ndarray:
    """[H, W, 3] camera-frame rays with z = 1 through each pixel centre."""
    u = (np.arange(s.image_width) + 0.5 - s.image_width / 2.0) / s.focal_px
    v = (np.arange(s.image_height) + 0.5 - s.image_height / 2.0) / s.focal_px
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, np.ones_like(uu)], axis=-1)


def ground_depth(pose: CameraPose, s: ScenesSettings, rays: Optional[np.ndarray] = None):
    """Per pixel: camera z of the ground point it sees (NaN above the horizon or beyond
    ``max_depth_m``) and that point's world x, y."""
    rays = camera_rays(s) if rays is None else rays
    d_world = rays @ pose.rotation()           # camera axes -> world directions
    down = d_world[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(down < -1e-9, -pose.height / down, np.nan)
    gx, gy = pose.x + t * d_world[..., 0], pose.y + t * d_world[..., 1]
    depth = np.where(t <= s.max_depth_m, t, np.nan).astype(np.float32)
    return depth, t, gx, gy


def floor_background(pose: CameraPose, s: ScenesSettings, rays=None) -> tuple[np.ndarray, np.ndarray]:
    """A tiled floor cast from the camera pose (it moves with the camera) under a plain wall."""
    depth, t, gx, gy = ground_depth(pose, s, rays)
    H = s.image_height
    ok = np.isfinite(t)
    tile_x = np.where(ok, gx, 0.0).astype(np.float32) / np.float32(s.floor_tile_m)
    tile_y = np.where(ok, gy, 0.0).astype(np.float32) / np.float32(s.floor_tile_m)
    ix, iy = np.floor(tile_x), np.floor(tile_y)
    fx, fy = tile_x - ix, tile_y - iy
    ix, iy = ix.astype(np.int32), iy.astype(np.int32)
    # Two-tone tiles, each with its own small tint; grout lines between them.
    shade = 110.0 + 40.0 * ((ix + iy) & 1) + 2.5 * ((ix * 7 + iy * 13) % 11)
    grout = (np.minimum(fx, 1 - fx) < 0.03) | (np.minimum(fy, 1 - fy) < 0.03)
    shade = np.where(grout, np.float32(70.0), shade).astype(np.float32)
    wall = np.broadcast_to(np.linspace(200.0, 160.0, H, dtype=np.float32)[:, None], shade.shape)
    # Far tiles fade into the wall colour (no aliasing stripes near the horizon).
    fade = np.clip((np.where(ok, t, np.inf).astype(np.float32) - 0.5 * s.max_depth_m) / (1.5 * s.max_depth_m),
                   0.0, 1.0)
    grey = np.where(ok, shade * (1 - fade) + wall * fade, wall)
    img = cv2.merge([grey * np.float32(0.85), grey * np.float32(0.95), grey])
    return np.clip(np.round(img), 0, 255).astype(np.uint8), depth


def vtest_plate_name(s: ScenesSettings) -> str:
    """The plate's file name in the bank folder (cached there by ``cli_scenes.cached_vtest_plate``)."""
    return f"vtest_plate_{s.image_width}x{s.image_height}.png"


def vtest_plate(vtest_video: str, s: ScenesSettings) -> np.ndarray:
    """vtest.avi without its walkers: the per-pixel median of ``plate_frames`` frames."""
    cap = cv2.VideoCapture(str(vtest_video))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    want = set(np.linspace(0, max(n - 1, 0), s.plate_frames).round().astype(int).tolist())
    frames, k = [], 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if k in want:
            frames.append(img)
        k += 1
    cap.release()
    if not frames:
        raise FileNotFoundError("vtest.avi: no frames read for the background plate")
    plate = np.median(np.stack(frames), axis=0).astype(np.uint8)
    return cv2.resize(plate, (s.image_width, s.image_height), interpolation=cv2.INTER_AREA)

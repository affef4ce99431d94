"""A recording written by hand in the shared format, independent of lanebench.world.

A straight-then-curved two-lane road is drawn into a map image with OpenCV; each onboard frame
is the map seen through a pinhole camera (ground-plane ray casting written out here with plain
numpy), so a reader that follows the spec must localize on it.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

RES = 0.005
ORIGIN = (-1.0, -1.5)
W, H = 1200, 600  # map pixels: 6 m x 3 m
LANE = 0.30
CAM = {"width": 320, "height": 240, "fx": 200.0, "fy": 200.0, "cx": 160.0, "cy": 120.0}
MOUNT = {"x": 0.1, "y": 0.0, "z": 0.2, "pitch_deg": 25.0, "yaw_deg": 0.0, "roll_deg": 0.0}


def world_to_px(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (x - ORIGIN[0]) / RES - 0.5, H - (y - ORIGIN[1]) / RES - 0.5


def centreline() -> np.ndarray:
    """A road along +x that bends left after x = 2 m (radius 2 m)."""
    s = np.linspace(0, 6.0, 1200)
    pts = []
    for si in s:
        if si < 2.0:
            pts.append((si, 0.0))
        else:
            a = (si - 2.0) / 2.0
            pts.append((2.0 + 2.0 * np.sin(a), 2.0 - 2.0 * np.cos(a)))
    return np.array(pts)


def draw_map() -> np.ndarray:
    img = np.full((H, W, 3), 70, np.uint8)
    c = centreline()
    tangent = np.gradient(c, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    for off in (-LANE, LANE):
        u, v = world_to_px(c[:, 0] + off * normal[:, 0], c[:, 1] + off * normal[:, 1])
        cv2.polylines(img, [np.column_stack([u, v]).round().astype(np.int32)], False, (235, 235, 235), 5)
    s = np.arange(len(c)) * (6.0 / (len(c) - 1))
    u, v = world_to_px(c[:, 0], c[:, 1])
    for k in range(0, 40):
        sel = (s >= k * 0.3) & (s < k * 0.3 + 0.15)
        if sel.sum() > 1:
            cv2.polylines(img, [np.column_stack([u[sel], v[sel]]).round().astype(np.int32)], False, (235, 235, 235), 5)
    return img


def render(map_img: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Camera image of the flat map at a vehicle pose (x fwd, y left; camera u -> -y, v -> -z)."""
    p = np.radians(MOUNT["pitch_deg"])
    u, v = np.meshgrid(np.arange(CAM["width"]), np.arange(CAM["height"]))
    xn = (u - CAM["cx"]) / CAM["fx"]
    yn = (v - CAM["cy"]) / CAM["fy"]
    # optical (right, down, fwd) -> body (fwd, left, up), then pitch down about body y
    d_body = np.stack([np.ones_like(xn), -xn, -yn], axis=-1)
    rot = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    d = d_body @ rot.T
    t = np.where(d[..., 2] < -1e-6, -MOUNT["z"] / np.minimum(d[..., 2], -1e-6), 1e6)
    gx = MOUNT["x"] + t * d[..., 0]
    gy = t * d[..., 1]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    wx = pose[0] + c * gx - s * gy
    wy = pose[1] + s * gx + c * gy
    mu, mv = world_to_px(wx, wy)
    far = t > 5.0
    mu[far], mv[far] = -100, -100
    out = cv2.remap(map_img, mu.astype(np.float32), mv.astype(np.float32), cv2.INTER_LINEAR, borderValue=(120, 110, 100))
    return out


def poses(n: int) -> np.ndarray:
    """Vehicle in the right lane (offset -LANE/2), 0.05 m per frame along the straight."""
    x = 0.2 + 0.05 * np.arange(n)
    return np.column_stack([x, np.full(n, -LANE / 2), np.zeros(n)])


def write_handmade_recording(root: Path, n_frames: int = 12) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "frames").mkdir(exist_ok=True)
    map_img = draw_map()
    cv2.imwrite(str(root / "map.png"), map_img)
    (root / "map.yaml").write_text(f"image: map.png\nresolution: {RES}\norigin: [{ORIGIN[0]}, {ORIGIN[1]}, 0.0]\n")
    (root / "camera.yaml").write_text(yaml.safe_dump({**CAM, "distortion": [0, 0, 0, 0, 0], "mount": MOUNT}))
    gt = poses(n_frames)
    lines_f, lines_g = ["frame,timestamp"], ["frame,timestamp,x,y,yaw"]
    for i, p in enumerate(gt):
        cv2.imwrite(str(root / "frames" / f"{i:06d}.jpg"), render(map_img, p))
        lines_f.append(f"{i},{i * 0.1:.3f}")
        lines_g.append(f"{i},{i * 0.1:.3f},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}")
    (root / "frames.csv").write_text("\n".join(lines_f) + "\n")
    (root / "groundtruth.csv").write_text("\n".join(lines_g) + "\n")
    (root / "dataset.yaml").write_text(
        "name: handmade\nmap: map.yaml\ncamera: camera.yaml\nframes: frames\nframe_index: frames.csv\n"
        f"groundtruth: groundtruth.csv\ninitial_pose: [{gt[0, 0] + 0.03}, {gt[0, 1] - 0.02}, 0.03]\nlane_width: {LANE}\n"
    )
    return root

"""The previous renderer (issue 5, first session), kept unchanged as a baseline for
``benchmarks/synthetic.py`` and as an independent reference for the new renderer's depth in the tests.
Not used by the generator.

Exact, vectorised ray casting of procedural scenes made of textured primitives.

A :class:`Scene` lives in its own "scene frame" (metres, z up) placed in the world by
``world_from_scene``. Primitives (all in the scene frame):

- ``rooms``: axis-aligned boxes seen from the inside (walls, floor, ceiling);
- ``boxes``: axis-aligned solid boxes;
- ``spheres``;
- ``cylinders``: vertical (z-axis) solid cylinders with caps;
- ``grounds``: infinite horizontal planes ``z = h`` seen from above.

Every ray goes through an integer pixel index ``(u, v)`` with direction ``K^-1 [u, v, 1]`` (z = 1 in
the camera), so the ray parameter of the first hit *is* the z-depth: the ground truth is exact by
construction, in the same pixel convention as :mod:`amb3r.geometry.camera`.

Colour is a solid (3-D) cell-noise texture at two scales times a view-independent Lambert shade, so
the same surface point has the same colour in every view and matching is possible.
"""

from __future__ import annotations

import numpy as np
import torch

# the scene description, constants and branch-free helpers are shared with the current renderer
from .render import (  # noqa: F401
    _BIG,
    _EDGES,
    _EPS,
    _MISS,
    SCENE_TYPES,
    T_BOX,
    T_CYL,
    T_GROUND,
    T_ROOM,
    T_SPHERE,
    Scene,
    _miss,
    _step,
)


class _Packed:
    """The scene's primitives as float32 tensors, with bounding spheres for culling."""

    def __init__(self, scene: Scene):
        f = torch.float32
        self.scene = scene
        nr, nb, ns, nc, ng = (
            len(scene.rooms),
            len(scene.boxes),
            len(scene.spheres),
            len(scene.cylinders),
            len(scene.grounds),
        )
        if len(scene.materials) != nr + nb + ns + nc + ng:
            raise ValueError(
                f"scene has {nr + nb + ns + nc + ng} primitives but {len(scene.materials)} materials"
            )
        self.offsets = np.cumsum([0, nr, nb, ns, nc])  # first global id of each type
        self.room_lo = torch.tensor(np.array([r[0] for r in scene.rooms]).reshape(-1, 3), dtype=f)
        self.room_hi = torch.tensor(np.array([r[1] for r in scene.rooms]).reshape(-1, 3), dtype=f)
        self.box_lo = torch.tensor(np.array([b[0] for b in scene.boxes]).reshape(-1, 3), dtype=f)
        self.box_hi = torch.tensor(np.array([b[1] for b in scene.boxes]).reshape(-1, 3), dtype=f)
        self.sph_c = torch.tensor(np.array([s[0] for s in scene.spheres]).reshape(-1, 3), dtype=f)
        self.sph_r = torch.tensor(np.array([s[1] for s in scene.spheres]).reshape(-1), dtype=f)
        self.cyl = torch.tensor(np.array(scene.cylinders).reshape(-1, 5), dtype=f)
        self.ground_h = torch.tensor(np.array(scene.grounds).reshape(-1), dtype=f)
        # per global primitive: type, colour, cell size, seed, centre and half-size (for normals)
        types = [T_ROOM] * nr + [T_BOX] * nb + [T_SPHERE] * ns + [T_CYL] * nc + [T_GROUND] * ng
        centre = np.zeros((len(types), 3))
        half = np.ones((len(types), 3))
        for i, (lo, hi) in enumerate(scene.rooms + scene.boxes):
            centre[i], half[i] = (np.asarray(lo) + hi) / 2, np.maximum((np.asarray(hi) - lo) / 2, 1e-6)
        for j, (c, r) in enumerate(scene.spheres):
            centre[nr + nb + j], half[nr + nb + j] = c, r
        for j, (cx, cy, r, z0, z1) in enumerate(scene.cylinders):
            centre[nr + nb + ns + j] = (cx, cy, (z0 + z1) / 2)
            half[nr + nb + ns + j] = (r, r, (z1 - z0) / 2)
        mats = scene.materials
        color = np.array([m[0] for m in mats]).reshape(-1, 3)
        inv_cell = np.array([1.0 / m[1] for m in mats]).reshape(-1, 1)
        seed = np.array([int(m[2]) % (1 << 20) for m in mats]).reshape(-1, 1)  # exact in float32
        props = np.hstack([centre, half, color, inv_cell, np.array(types).reshape(-1, 1), seed])
        sky_row = np.array([[0, 0, 0, 1, 1, 1, 0, 0, 0, 1, -1, 0]])
        # row 0 = no hit (sky), row k = primitive k - 1
        self.props = torch.tensor(np.vstack([sky_row, props]), dtype=f)
        # bounding spheres for culling (rooms and grounds are never culled)
        self.box_bc = (self.box_lo + self.box_hi) / 2
        self.box_br = ((self.box_hi - self.box_lo) / 2).norm(dim=-1)
        self.cyl_bc = torch.stack([self.cyl[:, 0], self.cyl[:, 1], (self.cyl[:, 3] + self.cyl[:, 4]) / 2], -1)
        self.cyl_br = torch.sqrt(self.cyl[:, 2] ** 2 + ((self.cyl[:, 4] - self.cyl[:, 3]) / 2) ** 2)
        light = np.asarray(scene.light, dtype=np.float64)
        self.light = torch.tensor(light / np.linalg.norm(light), dtype=f)
        self.sky = torch.tensor(scene.sky, dtype=f)


def _keep(bc: torch.Tensor, br: torch.Tensor, o: torch.Tensor, planes: torch.Tensor, max_range: float):
    """Indices of bounding spheres ``(P, 3), (P,)`` that touch the view frustum and lie within range."""
    if bc.shape[0] == 0:
        return None
    rel = bc - o
    ok = (rel.norm(dim=-1) - br) < max_range
    ok &= ((rel @ planes.T) > -br[:, None]).all(dim=-1)  # inside (or touching) all 4 side planes
    return torch.nonzero(ok).squeeze(1)


def _hash3(q: torch.Tensor, seed: torch.Tensor) -> torch.Tensor:
    """Integer hash of lattice cells ``(R, 3) int32`` and seeds ``(R,)`` -> int32 ``(R,)`` (wrapping
    arithmetic; only the low 24 bits are used)."""
    h = (q[:, 0] * 73856093) ^ (q[:, 1] * 19349663) ^ (q[:, 2] * 83492791) ^ (seed * 1640531527)
    h = (h ^ (h >> 15)) * 739982445
    h = (h ^ (h >> 13)) * 1274126177
    return h ^ (h >> 16)


class Renderer:
    """Ray-casts one :class:`Scene` at a fixed image size and intrinsics.

    Args:
        scene: the scene.
        K: ``(3, 3)`` intrinsics in pixels (integer pixel centres).
        width, height: image size.
    """

    def __init__(self, scene: Scene, K: np.ndarray, width: int, height: int, cull: bool = True):
        self.scene, self.width, self.height = scene, int(width), int(height)
        self.cull = cull  # False: test every primitive on every pixel (a reference for the culling)
        self.K = np.asarray(K, dtype=np.float64)
        self.p = _Packed(scene)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        v, u = torch.meshgrid(
            torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64), indexing="ij"
        )
        self.dirs_cam = torch.stack([(u - cx) / fx, (v - cy) / fy, torch.ones_like(u)], -1).reshape(-1, 3)
        # inward normals of the frustum's side planes in camera coordinates (through the corner rays)
        corners = torch.tensor(
            [
                [(-0.5 - cx) / fx, (-0.5 - cy) / fy, 1],
                [(width - 0.5 - cx) / fx, (-0.5 - cy) / fy, 1],
                [(width - 0.5 - cx) / fx, (height - 0.5 - cy) / fy, 1],
                [(-0.5 - cx) / fx, (height - 0.5 - cy) / fy, 1],
            ],
            dtype=torch.float64,
        )
        self.planes_cam = torch.stack(
            [torch.linalg.cross(corners[i], corners[(i + 1) % 4]) for i in range(4)]
        )
        self.planes_cam = self.planes_cam / self.planes_cam.norm(dim=-1, keepdim=True)
        self.scene_from_world = np.linalg.inv(scene.world_from_scene)
        # plain Python floats: numpy scalars in tensor arithmetic cost a tensor conversion each
        self._rooms = [(tuple(map(float, lo)), tuple(map(float, hi))) for lo, hi in scene.rooms]
        self._boxes = [(tuple(map(float, lo)), tuple(map(float, hi))) for lo, hi in scene.boxes]
        self._spheres = [(tuple(map(float, c)), float(r)) for c, r in scene.spheres]
        self._cyls = [tuple(map(float, c)) for c in scene.cylinders]
        self._grounds = [float(h) for h in scene.grounds]
        self._props_t = self.p.props.T.contiguous()
        self._box_corners = [
            np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            for lo, hi in self._boxes
        ]  # (12, N + 1): one gather gives contiguous rows
        self.dir_norm = self.dirs_cam.norm(dim=-1).to(torch.float32)  # rotation-invariant
        self.dd = (self.dir_norm**2).reshape(height, width).contiguous()
        self._ez = torch.tensor([0.0, 0.0, 1.0])

    def _window(self, c_cam: np.ndarray, r: float) -> tuple[int, int, int, int] | None:
        """Conservative pixel window ``(u0, u1, v0, v1)`` (exclusive ends) of a bounding sphere with centre
        ``c_cam (3,)`` in camera coordinates; None when it lies outside the image."""
        x, y, z = c_cam
        W, H = self.width, self.height
        if not self.cull:
            return 0, W, 0, H
        if z - r <= 1e-3:  # reaches behind the image plane: no tight bound
            return 0, W, 0, H
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        near, far = z - r, z + r
        u_hi = fx * (x + r) / (near if x + r > 0 else far) + cx
        u_lo = fx * (x - r) / (far if x - r > 0 else near) + cx
        v_hi = fy * (y + r) / (near if y + r > 0 else far) + cy
        v_lo = fy * (y - r) / (far if y - r > 0 else near) + cy
        u0, u1 = max(int(np.floor(u_lo)), 0), min(int(np.ceil(u_hi)) + 1, W)
        v0, v1 = max(int(np.floor(v_lo)), 0), min(int(np.ceil(v_hi)) + 1, H)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1

    def _corner_window(self, corners: np.ndarray, cam_from_scene: np.ndarray, max_range: float):
        """Pixel window of a box: the bounding rectangle of its part in front of the camera (corners in
        front plus the points where its edges cross the near plane). Tighter than a bounding sphere for
        tall or long boxes such as buildings beside the road. None when not visible or too far."""
        if not self.cull:
            return 0, self.width, 0, self.height
        c = corners @ cam_from_scene[:3, :3].T + cam_from_scene[:3, 3]
        if np.linalg.norm(c.mean(0)) - np.linalg.norm(corners[0] - corners[7]) / 2 > max_range:
            return None
        zn = 1e-3
        z = c[:, 2]
        if z.max() <= zn:
            return None
        pts = c[z > zn]
        if len(pts) < 8:
            a, b = c[_EDGES[:, 0]], c[_EDGES[:, 1]]
            cross = (a[:, 2] - zn) * (b[:, 2] - zn) < 0
            if cross.any():
                a, b = a[cross], b[cross]
                w = (zn - a[:, 2]) / (b[:, 2] - a[:, 2])
                pts = np.vstack([pts, a + w[:, None] * (b - a)])
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        u, v = fx * pts[:, 0] / pts[:, 2] + cx, fy * pts[:, 1] / pts[:, 2] + cy
        u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, self.width)
        v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, self.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return u0, u1, v0, v1

    @torch.no_grad()
    def render(self, pose_c2w: np.ndarray) -> dict[str, np.ndarray]:
        """Render one view at camera-to-world ``pose_c2w (4, 4)`` (world frame).

        Returns ``rgb (H, W, 3) uint8``, ``depth (H, W) float32`` z-depth in metres (0 = sky / no hit),
        ``sky (H, W) bool``.
        """
        # Speed on CPU: each object is tested only on the pixels of its projected bounding sphere; rays are
        # kept as separate contiguous x / y / z planes; and there are no comparisons, bool masks or
        # where() in the hot path (each costs 10-70x a float multiply here): a condition "a < b" becomes
        # the step _step(b - a) = clamp((b - a) * 1e30, 0, 1), and misses are pushed out by adding _BIG.
        H, W = self.height, self.width
        T = self.scene_from_world @ np.asarray(pose_c2w, dtype=np.float64)  # scene-from-camera
        Rsc = torch.tensor(T[:3, :3], dtype=torch.float64)
        d = (self.dirs_cam @ Rsc.T).to(torch.float32)  # not normalised: the ray parameter is z-depth
        dx, dy, dz = (d[:, k].reshape(H, W).contiguous() for k in range(3))
        ox, oy, oz = (float(v) for v in T[:3, 3])
        # 1/d without division by zero: an exactly axis-parallel component becomes +1e-12 (also for the
        # direction steps below, so that both agree on its sign)
        sx, sy, sz = (c + 1e-12 * (1.0 - (c.abs() * 1e30).clamp_(0, 1)) for c in (dx, dy, dz))
        ix, iy, iz = 1.0 / sx, 1.0 / sy, 1.0 / sz
        dd = self.dd  # |d|^2 is rotation-invariant
        t_best = torch.full((H, W), _BIG)
        ids = torch.zeros((H, W))  # 0 = sky, k = primitive k - 1 (float: arithmetic updates)
        scn = self.scene
        cam_from_scene = np.linalg.inv(T)

        def take(win, t: torch.Tensor, gid: int) -> None:
            if win is None:
                tb, ib = t_best, ids
            else:
                u0, u1, v0, v1 = win
                tb, ib = t_best[v0:v1, u0:u1], ids[v0:v1, u0:u1]
            ib.add_(_step(tb - t) * (gid - ib))
            tb.copy_(torch.minimum(tb, t))

        def win_of(center: np.ndarray, radius: float):
            c_cam = cam_from_scene[:3, :3] @ center + cam_from_scene[:3, 3]
            if self.cull and np.linalg.norm(c_cam) - radius > scn.max_range:
                return None
            return self._window(c_cam, radius)

        gid = 1
        if scn.rooms:
            px, py, pz = (_step(c) for c in (sx, sy, sz))  # 1 where the ray goes towards +axis
        for lo, hi in self._rooms:  # exit distance of a box that contains the camera
            tx = ((lo[0] - ox) + px * (hi[0] - lo[0])) * ix
            ty = ((lo[1] - oy) + py * (hi[1] - lo[1])) * iy
            tz = ((lo[2] - oz) + pz * (hi[2] - lo[2])) * iz
            take(None, torch.minimum(torch.minimum(tx, ty), tz), gid)
            gid += 1
        for (lo, hi), corners in zip(self._boxes, self._box_corners):  # slab test
            win = self._corner_window(corners, cam_from_scene, scn.max_range)
            if win is not None:
                u0, u1, v0, v1 = win
                near, far = None, None
                for k, (inv, o) in enumerate(((ix, ox), (iy, oy), (iz, oz))):
                    iv = inv[v0:v1, u0:u1]
                    t0, t1 = (lo[k] - o) * iv, (hi[k] - o) * iv
                    n, f = torch.minimum(t0, t1), torch.maximum(t0, t1)
                    near = n if near is None else torch.maximum(near, n)
                    far = f if far is None else torch.minimum(far, f)
                take(win, near + _miss(near - far) + _miss(_EPS - near), gid)
            gid += 1
        for c, r in self._spheres:
            win = win_of(np.asarray(c), r)
            if win is not None:
                u0, u1, v0, v1 = win
                cx_, cy_, cz_ = ox - c[0], oy - c[1], oz - c[2]
                b = dx[v0:v1, u0:u1] * cx_ + dy[v0:v1, u0:u1] * cy_ + dz[v0:v1, u0:u1] * cz_
                a = dd[v0:v1, u0:u1]
                disc = b * b - a * (cx_ * cx_ + cy_ * cy_ + cz_ * cz_ - r * r)
                t = (-b - torch.sqrt(disc.clamp(min=0))) / a
                take(win, t + _miss(-disc) + _miss(_EPS - t), gid)
            gid += 1
        for cx_, cy_, r, z0, z1 in self._cyls:  # vertical: side, plus the cap that faces the camera
            win = win_of(np.array([cx_, cy_, (z0 + z1) / 2]), float(np.hypot(r, (z1 - z0) / 2)))
            if win is not None:
                u0, u1, v0, v1 = win
                wx, wy, wz = dx[v0:v1, u0:u1], dy[v0:v1, u0:u1], dz[v0:v1, u0:u1]
                px_, py_ = ox - cx_, oy - cy_
                a = (wx * wx + wy * wy).clamp(min=1e-12)
                b = wx * px_ + wy * py_
                disc = b * b - a * (px_ * px_ + py_ * py_ - r * r)
                ts = (-b - torch.sqrt(disc.clamp(min=0))) / a
                z = oz + ts * wz
                t = ts + _miss(-disc) + _miss(_EPS - ts) + _miss(z0 - z) + _miss(z - z1)
                if oz > z1 or oz < z0:
                    cap = z1 if oz > z1 else z0
                    tc = (cap - oz) * iz[v0:v1, u0:u1]
                    qx, qy = px_ + tc * wx, py_ + tc * wy
                    t = torch.minimum(t, tc + _miss(_EPS - tc) + _miss(qx * qx + qy * qy - r * r))
                take(win, t, gid)
            gid += 1
        for h in self._grounds:  # seen from above
            if oz > h:
                t = (h - oz) * iz
                take(None, t + _miss(_EPS - t), gid)
            gid += 1

        t_best = t_best.reshape(-1)
        hitf = 1.0 - _step(t_best - _BIG / 2)  # 1 where something was hit
        t_best = t_best * hitf
        ids = (ids.reshape(-1) * hitf + 0.5).long()
        o = torch.tensor([ox, oy, oz], dtype=torch.float32)
        rgb = self._shade(o, d, t_best, ids, hitf)
        return {
            "rgb": rgb.reshape(H, W, 3).numpy(),
            "depth": t_best.reshape(H, W).numpy().astype(np.float32),
            "sky": (hitf < 0.5).reshape(H, W).numpy(),
        }

    def _shade(
        self, o: torch.Tensor, d: torch.Tensor, t: torch.Tensor, ids: torch.Tensor, hitf: torch.Tensor
    ) -> torch.Tensor:
        x = o + t[:, None] * d  # hit points in the scene frame (R, 3)
        props = self._props_t.index_select(1, ids)  # rows: centre 3, half 3, colour 3, 1/cell, type, seed
        typ = props[10]
        is_sph = 1.0 - _step((typ - T_SPHERE) ** 2)  # exact small integers: 1 iff typ == T_SPHERE
        is_cyl = 1.0 - _step((typ - T_CYL) ** 2)
        is_gnd = 1.0 - _step((typ - T_GROUND) ** 2)
        rel = [(x[:, k] - props[k]).contiguous() for k in range(3)]
        q = [(rel[k] / props[3 + k]).abs() for k in range(3)]
        m = torch.maximum(torch.maximum(q[0], q[1]), q[2])
        n_box = [1.0 - _step(m - qk) for qk in q]  # 1 on the dominant axis (box faces)
        side = is_cyl * _step((1 - 1e-3) - q[2])  # cylinder side (not cap)
        curved = is_sph + side
        inv_r = 1.0 / props[3]
        n_cur = [rel[0] * inv_r, rel[1] * inv_r, rel[2] * inv_r * is_sph]
        n = [n_box[k] + curved * (n_cur[k] - n_box[k]) for k in range(3)]
        n = [n[0] * (1 - is_gnd), n[1] * (1 - is_gnd), n[2] + is_gnd * (1 - n[2])]
        L = self.p.light
        shade = 0.45 + 0.55 * (n[0] * float(L[0]) + n[1] * float(L[1]) + n[2] * float(L[2])).abs()
        # two-scale solid cell noise, one hash per scale
        inv, seed = props[9][:, None], props[11].to(torch.int32)
        h1 = _hash3(torch.floor(x * inv + 0.31).to(torch.int32), seed)
        h2 = _hash3(torch.floor(x * (inv * 4.0) + 0.17).to(torch.int32), seed + 7)
        v1 = (h1 & 255).to(torch.float32) * (1 / 255.0)
        g = (0.45 + 0.55 * v1) * shade
        el = (d[:, 2] / self.dir_norm).clamp(0, 1)  # sky: vertical gradient by the ray's elevation
        out = torch.empty((x.shape[0], 3), dtype=torch.uint8)
        for k in range(3):
            chan = ((h2 >> (8 * k)) & 255).to(torch.float32) * (0.3 / 255.0) + 0.7
            col = props[6 + k] * g * chan
            sky = float(self.p.sky[0, k]) + el * float(self.p.sky[1, k] - self.p.sky[0, k])
            out[:, k] = ((sky + hitf * (col - sky)).clamp(0, 1) * 255 + 0.5).to(torch.uint8)
        return out

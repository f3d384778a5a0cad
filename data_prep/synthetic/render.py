"""Exact, vectorised ray casting of procedural scenes made of textured primitives.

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

Colour is a solid (3-D) cell-noise texture at two scales (looked up in precomputed random tables)
times a view-independent Lambert shade, so the same surface point has the same colour in every view
and matching is possible.

Speed (CPU, one thread): per frame, the bounding boxes of all primitives are transformed, clipped to
the near plane and projected at once (numpy), so primitives behind the camera, outside the image or
beyond ``max_range`` cost nothing and the others are intersected only on the pixels of their
projected bounding rectangle. The depth test and the primitive id are one ``minimum`` on int64 keys
(the float32 ray parameter widened to float64, whose low mantissa bits then hold the id).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from amb3r.data.shards import SCENE_TYPES  # noqa: F401  (re-exported: the types the generator makes)

_BIG = 1e10
_MISS = 1e20
_EPS = 1e-4
_ID_BITS = 16  # low mantissa bits of the float64 key that hold the primitive id (float32 leaves 29 free)
_ID_MASK = (1 << _ID_BITS) - 1
_TABLE = 1 << 16  # entries of the texture noise tables

# primitive type codes
T_ROOM, T_BOX, T_SPHERE, T_CYL, T_GROUND = 0, 1, 2, 3, 4

# the 12 edges of a box whose corners are ordered x-major, then y, then z (index = 4 ix + 2 iy + iz)
_EDGES = np.array([(i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit])


@dataclass
class Scene:
    """Primitives + materials in the scene frame. Arrays are float64 numpy; see module docstring."""

    scene_type: str
    world_from_scene: np.ndarray = field(default_factory=lambda: np.eye(4))
    rooms: list = field(default_factory=list)  # (lo (3,), hi (3,))
    boxes: list = field(default_factory=list)  # (lo (3,), hi (3,))
    spheres: list = field(default_factory=list)  # (center (3,), radius)
    cylinders: list = field(default_factory=list)  # (cx, cy, radius, zmin, zmax)
    grounds: list = field(default_factory=list)  # h
    # one material per primitive, in the order rooms, boxes, spheres, cylinders, grounds
    materials: list = field(default_factory=list)  # (rgb (3,) in [0,1], cell size m, seed int)
    light: np.ndarray = field(default_factory=lambda: np.array([0.4, 0.3, 0.87]))
    sky: tuple = ((0.62, 0.75, 0.92), (0.35, 0.5, 0.8))  # horizon, zenith
    max_range: float = 1e9  # primitives farther than this from the camera are skipped

    def n_primitives(self) -> int:
        return len(self.rooms) + len(self.boxes) + len(self.spheres) + len(self.cylinders) + len(self.grounds)


def _noise_tables(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random texture tables: brightness ``0.45 + 0.55 U`` (coarse cells) and per-channel tint
    ``0.7 + 0.3 U`` (fine cells), ``(TABLE,)`` and ``(3, TABLE)`` float32."""
    rng = np.random.default_rng(seed)
    coarse = 0.45 + 0.55 * rng.random(_TABLE, dtype=np.float32)
    fine = 0.7 + 0.3 * rng.random((3, _TABLE), dtype=np.float32)
    return coarse, fine


_COARSE, _FINE = _noise_tables(20240611)  # shared by all scenes; the per-material seed varies the cells
_PRIMES = tuple(np.int32(p) for p in (73856093, 19349663, 83492791))


class _Packed:
    """Per-primitive shading table and bounding boxes (scene frame) for the culling."""

    def __init__(self, scene: Scene):
        nr, nb, ns, nc, ng = (
            len(scene.rooms),
            len(scene.boxes),
            len(scene.spheres),
            len(scene.cylinders),
            len(scene.grounds),
        )
        n = nr + nb + ns + nc + ng
        if len(scene.materials) != n:
            raise ValueError(f"scene has {n} primitives but {len(scene.materials)} materials")
        if n >= _ID_MASK:
            raise ValueError(f"scene has {n} primitives; at most {_ID_MASK - 1} are supported")
        # shading rows (one column per primitive id; id 0 = sky): centre (3), 1/half-size (3), is_sphere,
        # is_cylinder, 4/cell (fine texture frequency), seed, colour (3). The "half-size" makes the hit
        # point's largest |rel / half| component the face axis of a box, room, cylinder cap or ground.
        centre = np.zeros((n, 3))
        inv_half = np.ones((n, 3))
        is_sph, is_cyl = np.zeros(n), np.zeros(n)
        for i, (lo, hi) in enumerate(scene.rooms + scene.boxes):
            lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
            centre[i], inv_half[i] = (lo + hi) / 2, 1.0 / np.maximum((hi - lo) / 2, 1e-6)
        for j, (c, r) in enumerate(scene.spheres):
            centre[nr + nb + j], inv_half[nr + nb + j] = c, 1.0 / r
            is_sph[nr + nb + j] = 1
        for j, (cx, cy, r, z0, z1) in enumerate(scene.cylinders):
            k = nr + nb + ns + j
            centre[k], inv_half[k] = (cx, cy, (z0 + z1) / 2), (1 / r, 1 / r, 2 / max(z1 - z0, 1e-6))
            is_cyl[k] = 1
        for j, h in enumerate(scene.grounds):  # the top face of a slab [h - 2, h]: |rel_z / 1| = 1
            k = nr + nb + ns + nc + j
            centre[k], inv_half[k] = (0, 0, h - 1), (0, 0, 1)
        mats = scene.materials
        color = np.array([m[0] for m in mats]).reshape(-1, 3)
        freq = np.array([4.0 / m[1] for m in mats])
        seed = np.array([int(m[2]) % (1 << 20) for m in mats], dtype=np.float64)  # exact in float32
        rows = np.vstack([centre.T, inv_half.T, is_sph, is_cyl, freq, seed, color.T])  # (13, n)
        self.table = torch.tensor(np.hstack([np.zeros((13, 1)), rows]), dtype=torch.float32)  # (13, n + 1)
        # bounding boxes of the primitives intersected in windows (boxes, spheres, cylinders): corners
        # (P, 8, 3), x-major then y then z, and each one's global id
        lohi = [(np.asarray(lo, np.float64), np.asarray(hi, np.float64)) for lo, hi in scene.boxes]
        lohi += [(np.asarray(c, np.float64) - r, np.asarray(c, np.float64) + r) for c, r in scene.spheres]
        lohi += [(np.array([cx - r, cy - r, z0]), np.array([cx + r, cy + r, z1])) for cx, cy, r, z0, z1 in
                 scene.cylinders]  # fmt: skip
        if lohi:
            lo, hi = np.stack([a for a, _ in lohi]), np.stack([b for _, b in lohi])
            sel = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])  # (8, 3)
            self.corners = np.where(sel[None] == 0, lo[:, None], hi[:, None])
        else:
            self.corners = np.zeros((0, 8, 3))
        self.bb_centre = self.corners.mean(1)  # (P, 3)
        self.bb_radius = np.linalg.norm(self.corners[:, 7] - self.corners[:, 0], axis=-1) / 2
        light = np.asarray(scene.light, dtype=np.float64)
        light = light / np.linalg.norm(light)
        self.light, self.light_abs = [float(v) for v in light], [float(abs(v)) for v in light]
        sky = np.asarray(scene.sky, dtype=np.float64)
        self.sky = ([float(v) for v in sky[0]], [float(v) for v in sky[1] - sky[0]])


class Renderer:
    """Ray-casts one :class:`Scene` at a fixed image size and intrinsics.

    Args:
        scene: the scene.
        K: ``(3, 3)`` intrinsics in pixels (integer pixel centres).
        width, height: image size.
        cull: False tests every primitive on every pixel (a reference for the culling in the tests).
    """

    def __init__(self, scene: Scene, K: np.ndarray, width: int, height: int, cull: bool = True):
        self.scene, self.width, self.height = scene, int(width), int(height)
        self.cull = cull
        self.K = np.asarray(K, dtype=np.float64)
        self.p = _Packed(scene)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        # camera-frame ray directions are separable: (xn(u), yn(v), 1)
        self._xn = (np.arange(width, dtype=np.float64) - cx) / fx
        self._yn = (np.arange(height, dtype=np.float64) - cy) / fy
        dn = np.sqrt(self._xn[None, :] ** 2 + self._yn[:, None] ** 2 + 1.0)
        self.dir_norm = torch.from_numpy(dn.astype(np.float32))  # |d| is rotation-invariant
        self.dd = self.dir_norm**2
        self.scene_from_world = np.linalg.inv(scene.world_from_scene)
        # plain Python floats: numpy scalars in tensor arithmetic cost a tensor conversion each
        self._rooms = [(tuple(map(float, lo)), tuple(map(float, hi))) for lo, hi in scene.rooms]
        self._boxes = [(tuple(map(float, lo)), tuple(map(float, hi))) for lo, hi in scene.boxes]
        self._spheres = [(tuple(map(float, c)), float(r)) for c, r in scene.spheres]
        self._cyls = [tuple(map(float, c)) for c in scene.cylinders]
        self._grounds = [float(h) for h in scene.grounds]
        # windowed primitives in the order of _Packed.corners: (kind, params, global id)
        kinds = [("box", b) for b in self._boxes] + [("sphere", s) for s in self._spheres]
        kinds += [("cyl", c) for c in self._cyls]
        self._windowed = [(k, prm, len(self._rooms) + 1 + i) for i, (k, prm) in enumerate(kinds)]
        self._sky_key = int(np.array(_BIG, np.float64).view(np.int64))

    def _windows(self, cam_from_scene: np.ndarray) -> np.ndarray:
        """Pixel windows ``(P, 4)`` int ``(u0, u1, v0, v1)`` (exclusive ends; ``u0 >= u1`` = not visible)
        of all windowed primitives' bounding boxes for a camera ``cam_from_scene (4, 4)``.

        The window is the bounding rectangle of the projection of the box's part in front of the near
        plane ``z = _EPS`` (its corners in front plus the points where its edges cross that plane):
        every hit (which has ``z = t > _EPS``) projects inside it. All boxes at once.
        """
        W, H = self.width, self.height
        P = len(self.p.corners)
        if not self.cull:
            return np.tile(np.array([0, W, 0, H]), (P, 1))
        R, t = cam_from_scene[:3, :3], cam_from_scene[:3, 3]
        win = np.zeros((P, 4), np.int64)
        # beyond max_range (long drives have hundreds of buildings): dropped before any other work
        near = np.flatnonzero(
            np.linalg.norm(self.p.bb_centre @ R.T + t, axis=-1) - self.p.bb_radius <= self.scene.max_range
        )
        if len(near) == 0:
            return win
        c = self.p.corners[near] @ R.T + t  # (P', 8, 3) camera frame
        z = c[..., 2]
        zn = _EPS
        a, b = c[:, _EDGES[:, 0]], c[:, _EDGES[:, 1]]  # (P, 12, 3)
        za, zb = a[..., 2] - zn, b[..., 2] - zn
        cross = za * zb < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(cross, za / np.where(cross, za - zb, 1.0), 0.0)
        e = a + w[..., None] * (b - a)  # on the near plane where cross
        pts = np.concatenate([c, e], 1)  # (P, 20, 3)
        ok = np.concatenate([z > zn, cross], 1)
        zs = np.where(ok, np.maximum(pts[..., 2], zn), 1.0)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        u, v = fx * pts[..., 0] / zs + cx, fy * pts[..., 1] / zs + cy
        inf = np.inf
        u_lo, u_hi = np.where(ok, u, inf).min(1), np.where(ok, u, -inf).max(1)
        v_lo, v_hi = np.where(ok, v, inf).min(1), np.where(ok, v, -inf).max(1)
        big = 4.0 * (W + H)
        u0 = np.clip(np.floor(np.clip(u_lo, -big, big)) - 1, 0, W)
        u1 = np.clip(np.ceil(np.clip(u_hi, -big, big)) + 2, 0, W)
        v0 = np.clip(np.floor(np.clip(v_lo, -big, big)) - 1, 0, H)
        v1 = np.clip(np.ceil(np.clip(v_hi, -big, big)) + 2, 0, H)
        visible = ok.any(1)
        win[near[visible]] = np.stack([u0, u1, v0, v1], -1).astype(np.int64)[visible]
        return win

    @torch.no_grad()
    def render(self, pose_c2w: np.ndarray) -> dict[str, np.ndarray]:
        """Render one view at camera-to-world ``pose_c2w (4, 4)`` (world frame).

        Returns ``rgb (H, W, 3) uint8``, ``depth (H, W) float32`` z-depth in metres (0 = sky / no hit),
        ``sky (H, W) bool``.
        """
        # No comparisons, bool masks or where() in the per-pixel path (each costs 10-70x a float multiply
        # in torch here): a miss condition "a > 0" adds _miss(a) = clamp(a * 1e30, 0, _MISS).
        H, W = self.height, self.width
        T = self.scene_from_world @ np.asarray(pose_c2w, dtype=np.float64)  # scene-from-camera
        R = T[:3, :3]
        # d = R (xn, yn, 1): not normalised, so the ray parameter is the z-depth
        dn = [(R[k, 0] * self._xn[None, :] + (R[k, 1] * self._yn + R[k, 2])[:, None]).astype(np.float32)
              for k in range(3)]  # fmt: skip
        dx, dy, dz = (torch.from_numpy(c) for c in dn)
        ox, oy, oz = (float(v) for v in T[:3, 3])
        # 1/d without division by zero: an exactly axis-parallel component (|d| < 1e-30) becomes +1e-12
        inv = []
        for c in dn:
            s = c.copy()
            s[np.abs(s) < 1e-30] = 1e-12
            inv.append(torch.from_numpy(np.reciprocal(s, out=s)))
        ix, iy, iz = inv
        dd = self.dd
        keys = torch.full((H, W), self._sky_key, dtype=torch.int64)  # t (float64 bits) | primitive id

        def take(win, t: torch.Tensor, gid: int) -> None:
            kb = keys if win is None else keys[win[2] : win[3], win[0] : win[1]]
            torch.minimum(kb, t.double().view(torch.int64) | gid, out=kb)

        gid = 1
        for lo, hi in self._rooms:  # exit distance of a box that contains the camera: per axis the
            # larger of the two plane distances (the camera lies between them)
            t = None
            for inv, o, a, b in ((ix, ox, lo[0], hi[0]), (iy, oy, lo[1], hi[1]), (iz, oz, lo[2], hi[2])):
                tk = torch.maximum((a - o) * inv, (b - o) * inv)
                t = tk if t is None else torch.minimum(t, tk)
            take(None, t, gid)
            gid += 1
        wins = self._windows(np.linalg.inv(T))
        o3 = (ox, oy, oz)
        shown = np.flatnonzero((wins[:, 0] < wins[:, 1]) & (wins[:, 2] < wins[:, 3]))
        for j, (u0, u1, v0, v1) in zip(shown.tolist(), wins[shown].tolist()):
            kind, prm, gid = self._windowed[j]
            win = (u0, u1, v0, v1)
            if kind == "box":  # slab test; per axis the entry plane is known from the camera's side
                lo, hi = prm
                near, far = None, None
                for k, inv in enumerate((ix, iy, iz)):
                    iv, o = inv[v0:v1, u0:u1], o3[k]
                    if o < lo[k]:
                        n, f = (lo[k] - o) * iv, (hi[k] - o) * iv
                    elif o > hi[k]:
                        n, f = (hi[k] - o) * iv, (lo[k] - o) * iv
                    else:  # inside the slab: entry <= 0 never decides a hit in front of the camera
                        n, f = None, torch.maximum((lo[k] - o) * iv, (hi[k] - o) * iv)
                    if n is not None:
                        near = n if near is None else torch.maximum(near, n)
                    far = f if far is None else torch.minimum(far, f)
                if near is None:  # the camera is inside a solid box: nothing of it is visible
                    continue
                take(win, near + _miss(near - far) + _miss(_EPS - near), gid)
            elif kind == "sphere":
                c, r = prm
                cx_, cy_, cz_ = ox - c[0], oy - c[1], oz - c[2]
                b = dx[v0:v1, u0:u1] * cx_ + dy[v0:v1, u0:u1] * cy_ + dz[v0:v1, u0:u1] * cz_
                a = dd[v0:v1, u0:u1]
                disc = b * b - a * (cx_ * cx_ + cy_ * cy_ + cz_ * cz_ - r * r)
                t = (-b - torch.sqrt(disc.clamp(min=0))) / a
                take(win, t + _miss(-disc) + _miss(_EPS - t), gid)
            else:  # vertical cylinder: side, plus the cap that faces the camera
                cx_, cy_, r, z0, z1 = prm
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
        gid = 1 + len(self._rooms) + len(self._windowed)
        for h in self._grounds:  # seen from above
            if oz > h:
                t = (h - oz) * iz
                take(None, t + _miss(_EPS - t), gid)
            gid += 1

        ids = keys & _ID_MASK
        t64 = (keys & ~_ID_MASK).view(torch.float64)
        hitf = 1.0 - _step(t64.float() - _BIG / 2)  # 1 where something was hit
        ids = ids * hitf.long()
        depth = t64.float() * hitf  # exact: the float32 ray parameter survives the widening
        rgb = self._shade((ox, oy, oz), (dx, dy, dz), depth, ids, hitf)
        return {"rgb": rgb, "depth": depth.numpy(), "sky": (hitf < 0.5).numpy()}

    def _shade(
        self,
        o: tuple[float, float, float],
        d: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
        t: torch.Tensor,
        ids: torch.Tensor,
        hitf: torch.Tensor,
    ) -> np.ndarray:
        """Colour ``(H, W, 3) uint8`` of hit points ``o + t d`` (scene frame) on primitives ``ids`` (0 = sky).

        numpy on contiguous (pixels,) planes: its comparisons are fast, and its per-call overhead low.
        """
        H, W = t.shape
        n = H * W
        tt = t.numpy().reshape(n)
        dk = [c.numpy().reshape(n) for c in d]
        x = [o[k] + tt * dk[k] for k in range(3)]  # hit points (sky: the camera centre; masked below)
        pr = self.p.table.index_select(1, ids.reshape(n)).numpy()  # (13, n)
        rel = [x[k] - pr[k] for k in range(3)]
        q0, q1, q2 = (np.abs(rel[k] * pr[3 + k]) for k in range(3))
        # planar faces (rooms, boxes, cylinder caps, grounds): the normal is the axis of the largest q
        a0 = (q0 >= q1) & (q0 >= q2)
        a1 = (q1 >= q2) & ~a0
        la = self.p.light_abs
        planar = la[2] + a0 * np.float32(la[0] - la[2]) + a1 * np.float32(la[1] - la[2])
        # curved: sphere normal rel / r; cylinder side (not on a cap) (rel_x, rel_y, 0) / r
        is_sph = pr[6]
        curved = (is_sph > 0.5) | ((pr[7] > 0.5) & (q2 < 1 - 1e-3))
        L = self.p.light
        cdot = np.abs(rel[0] * L[0] + rel[1] * L[1] + rel[2] * is_sph * L[2]) * pr[3]
        shade = 0.45 + 0.55 * (planar + curved * (cdot - planar))
        # two-scale solid cell noise: fine cells of 1/4 the material's cell size, coarse = fine >> 2
        f = [np.floor(x[k] * pr[8] + 0.17).astype(np.int32) for k in range(3)]
        seed = pr[9].astype(np.int32) * np.int32(1640531527)
        g = _COARSE.take(_cell_index([fk >> 2 for fk in f], seed)) * shade
        fi = _cell_index(f, seed ^ np.int32(0x5BD1E995))
        # sky (where no hit; the table's colour is 0 there): vertical gradient by the ray's elevation
        w = 1.0 - hitf.numpy().reshape(n)
        e = np.clip(dk[2] / self.dir_norm.numpy().reshape(n), 0, 1) * w
        sky0, dsky = self.p.sky
        out = np.empty((3, n), np.float32)
        for k in range(3):
            ok = out[k]
            np.multiply(pr[10 + k], g, out=ok)
            ok *= _FINE[k].take(fi)
            ok += sky0[k] * w
            ok += dsky[k] * e
        out *= 255
        out += 0.5
        rgb = np.clip(out, 0, 255, out=out).astype(np.uint8)
        return np.ascontiguousarray(rgb.T).reshape(H, W, 3)


def _cell_index(q: list[np.ndarray], seed: np.ndarray) -> np.ndarray:
    """Noise-table index of integer lattice cells ``q`` (3 planes, int32) of materials ``seed`` (int32;
    wrapping arithmetic)."""
    h = (q[0] * _PRIMES[0]) ^ (q[1] * _PRIMES[1]) ^ (q[2] * _PRIMES[2]) ^ seed
    return (h ^ (h >> 16)) & (_TABLE - 1)


def _step(x: torch.Tensor) -> torch.Tensor:
    """1 where ``x > 0`` (beyond 1e-30), else 0, as float, without a comparison."""
    return (x * 1e30).clamp(0, 1)


def _miss(x: torch.Tensor) -> torch.Tensor:
    """``_MISS`` where ``x > 0`` (a miss condition), else 0. ``_MISS`` dwarfs any ray parameter (even the
    ±1e12 of rays parallel to a plane), so a candidate with a miss is never nearer than ``_BIG``, and
    every candidate key is positive."""
    return (x * 1e30).clamp(0, _MISS)

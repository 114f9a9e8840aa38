"""Vectorised ray casting of the apartment's axis-aligned boxes (numpy, CPU).

Per frame: the floor and the ceiling are planes (z = 0, z = wall height); walls and furniture
parts are boxes. Boxes are culled per frame by room-to-room portal visibility (a box in another
room can only be seen through the chain of door openings that leads there, so only the screen
rectangle of that chain is tested) and by the screen rectangle of the box's own projection;
each remaining box runs a slab test on the pixels of its rectangle only.

Output per frame: RGB uint8 (Lambertian shading, one directional light + a fill light + ambient,
mild distance falloff, no shadows), z-depth float32 (metres along the optical axis, 0 = missing),
instance ids int32 (0 for walls, floor, ceiling).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import cast

import numpy as np

from topofield.scan.camera import Intrinsics
from topofield.scan.frame import Frame
from topofield.scan.synthetic.apartment import Apartment
from topofield.scan.synthetic.config import SyntheticConfig
from topofield.scan.synthetic.looks import (
    CEILING_LOOK,
    DEFAULT_LOOK,
    FLOOR_LOOKS,
    WALL_LOOKS,
    Look,
    WallLook,
    albedo,
    wall_albedo,
)

__all__ = ["Renderer", "camera_intrinsics", "render_frames"]

_LIGHT = np.array([0.35, 0.55, 0.76], dtype=np.float32) / np.float32(
    np.linalg.norm([0.35, 0.55, 0.76])
)
_FILL = np.array([-0.6, -0.3, 0.5], dtype=np.float32) / np.float32(
    np.linalg.norm([-0.6, -0.3, 0.5])
)
_AMBIENT, _DIFFUSE, _FILL_W = 0.5, 0.45, 0.15
_FALLOFF = 0.012
"""Brightness factor 1 / (1 + _FALLOFF * distance²), distance in metres."""

_FLOOR, _CEILING, _MISS = -1, -2, -3
_WALL, _STRUCTURE = -1, -4
"""Box materials below 0: a wall (its faces look like the room they face) and a slab, stairs
or railing (top faces like the floor, bottom faces like the ceiling, sides like walls)."""


def camera_intrinsics(config: SyntheticConfig) -> Intrinsics:
    """Pinhole camera of the synthetic scan: square pixels, principal point at the centre."""
    f = (config.width / 2) / np.tan(np.radians(config.hfov_deg) / 2)
    return Intrinsics(
        fx=float(f), fy=float(f), cx=(config.width - 1) / 2, cy=(config.height - 1) / 2,
        width=config.width, height=config.height,
    )  # fmt: skip


class Renderer:
    """Renders an :class:`Apartment` from camera-to-world poses (OpenCV axes)."""

    def __init__(
        self,
        apartment: Apartment,
        intrinsics: Intrinsics,
        max_depth: float = 10.0,
        cull: bool = True,
    ) -> None:
        cfg = apartment.config
        self.cull = cull
        """False tests every box against every pixel (slow; to check that culling is exact)."""
        self.apartment = apartment
        self.intr = intrinsics
        self.max_depth = float(max_depth)
        self.ceiling = apartment.ceiling_z
        self.n_floors = apartment.floors
        self.storey = float(cfg.storey_height)
        self.stairs = list(apartment.stairs)
        half_slab = (cfg.storey_height - cfg.wall_height) / 2
        self.floor_bounds = np.array(
            [k * cfg.storey_height - half_slab for k in range(1, self.n_floors)]
        )  # heights where one storey's band ends and the next one's begins
        w, h = intrinsics.width, intrinsics.height
        vs, us = np.mgrid[0:h, 0:w].astype(np.float64)
        self.rays_cam = np.stack(
            [
                (us - intrinsics.cx) / intrinsics.fx,
                (vs - intrinsics.cy) / intrinsics.fy,
                np.ones_like(us),
            ],
            axis=-1,
        ).astype(np.float32)  # (H, W, 3); z = 1 so the ray parameter t is the z-depth

        # boxes: walls first, then furniture parts
        lo, hi, owners, inst, mat = [], [], [], [], []
        self.looks: list[Look] = []
        for wall in apartment.walls:
            lo.append(wall.lo)
            hi.append(wall.hi)
            owners.append(wall.rooms)
            inst.append(0)
            mat.append(_WALL if wall.material == "wall" else _STRUCTURE)
        for obj in apartment.objects:
            for plo, phi, part in obj.parts:
                lo.append(plo)
                hi.append(phi)
                owners.append((obj.room_id,))
                inst.append(obj.instance_id)
                mat.append(len(self.looks))
                self.looks.append(obj.look(part))
        self.lo = np.asarray(lo, dtype=np.float32)  # (B, 3)
        self.hi = np.asarray(hi, dtype=np.float32)  # (B, 3)
        self.box_instance = np.asarray(inst, dtype=np.int32)
        self.box_material = np.asarray(mat, dtype=np.int64)
        n_rooms = len(apartment.rooms)
        self.owner_mask = np.zeros((len(lo), n_rooms), dtype=bool)
        for b, rooms in enumerate(owners):
            self.owner_mask[b, list(rooms)] = True
        corners = np.array(
            [[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64
        )
        self._corner_sel = corners  # (8, 3) 0 -> lo, 1 -> hi
        self.box_corners = self._corners(
            self.lo.astype(np.float64), self.hi.astype(np.float64)
        )  # (B, 8, 3)
        # portals
        t = cfg.wall_thickness
        self.portals = {
            d.id: self._corners(*[np.asarray(a, np.float64)[None] for a in d.opening_box(t)])[0]
            for d in apartment.doors
        }
        self.neigh = {
            r.id: [(d.id, q) for d, q in apartment.neighbours(r.id)] for r in apartment.rooms
        }
        for st in self.stairs:  # the hole in the slab: a portal between two storeys
            x0s, y0s, x1s, y1s = st.rect
            key = -1 - st.id
            self.portals[key] = self._corners(
                np.array([[x0s, y0s, st.z_low + cfg.wall_height]]),
                np.array([[x1s, y1s, st.z_high]]),
            )[0]
            self.neigh[st.rooms[0]].append((key, st.rooms[1]))
            self.neigh[st.rooms[1]].append((key, st.rooms[0]))
        self.room_boxes = np.array([r.rect for r in apartment.rooms], dtype=np.float64)
        self.room_floor = np.array([r.floor for r in apartment.rooms], dtype=np.int64)
        self.half_t = t / 2
        # room lookup grid for surface looks (cell centres; -1 outside)
        x0, y0, x1, y1 = apartment.outer
        self.grid_res = 0.025
        self.grid_origin = np.array([x0 - 1.0, y0 - 1.0])
        gw = int(np.ceil((x1 - x0 + 2.0) / self.grid_res))
        gh = int(np.ceil((y1 - y0 + 2.0) / self.grid_res))
        gx = self.grid_origin[0] + (np.arange(gw) + 0.5) * self.grid_res
        gy = self.grid_origin[1] + (np.arange(gh) + 0.5) * self.grid_res
        pts = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
        self.room_grids = [
            apartment.room_of(pts, floor=k).reshape(gh, gw).astype(np.int64)
            for k in range(self.n_floors)
        ]
        self._grid_stack = np.stack(self.room_grids)  # (floors, gh, gw)
        # material keys: [0, L) object looks, then floors, walls, ceiling, default
        n_looks = len(self.looks)
        self.floor_key0 = n_looks
        self.wall_key0 = n_looks + n_rooms
        self.ceiling_key = n_looks + 2 * n_rooms
        self.default_key = self.ceiling_key + 1
        self.surface: list[Look | WallLook] = list(self.looks)
        self.surface += [FLOOR_LOOKS.get(r.label, DEFAULT_LOOK) for r in apartment.rooms]
        self.surface += [WALL_LOOKS.get(r.label, WallLook(DEFAULT_LOOK)) for r in apartment.rooms]
        self.surface += [CEILING_LOOK, DEFAULT_LOOK]

    def _corners(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        sel = self._corner_sel[None]  # (1, 8, 3)
        return cast(np.ndarray, lo[:, None, :] * (1 - sel) + hi[:, None, :] * sel)

    # --- visibility ---------------------------------------------------------------------------
    def _project_rects(self, corners: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Screen rectangles (N, 4) = (u0, v0, u1, v1), end exclusive, of boxes given by their
        corners (N, 8, 3); (0, 0, 0, 0) for boxes wholly behind the camera, the full image for
        boxes that cross the camera plane."""
        w, h = self.intr.width, self.intr.height
        r, o = pose[:3, :3], pose[:3, 3]
        cam = (corners - o) @ r  # (N, 8, 3)
        z = cam[..., 2]
        behind = np.all(z <= 1e-6, axis=1)
        cross = np.any(z <= 1e-3, axis=1) & ~behind
        zs = np.where(z > 1e-3, z, 1.0)
        u = self.intr.fx * cam[..., 0] / zs + self.intr.cx
        v = self.intr.fy * cam[..., 1] / zs + self.intr.cy
        rect = np.stack(
            [
                np.floor(u.min(axis=1)),
                np.floor(v.min(axis=1)),
                np.ceil(u.max(axis=1)) + 1,
                np.ceil(v.max(axis=1)) + 1,
            ],
            axis=1,
        )
        rect = np.clip(rect, 0, [w, h, w, h])
        rect[cross] = (0, 0, w, h)
        rect[behind] = 0
        return cast(np.ndarray, rect.astype(np.int64))

    def room_rects(self, pose: np.ndarray) -> dict[int, tuple[int, int, int, int]]:
        """Room id -> screen rectangle through which the room can be seen (portal culling)."""
        w, h = self.intr.width, self.intr.height
        cx, cy = float(pose[0, 3]), float(pose[1, 3])
        e = self.half_t + 0.02
        rr = self.room_boxes
        here = np.flatnonzero(
            (cx >= rr[:, 0] - e)
            & (cx <= rr[:, 2] + e)
            & (cy >= rr[:, 1] - e)
            & (cy <= rr[:, 3] + e)
        )
        if self.n_floors > 1:
            here = self._here_in_building(here, pose)
        if len(here) == 0:  # outside the apartment: no culling
            return {int(i): (0, 0, w, h) for i in range(len(rr))}
        rects: dict[int, tuple[int, int, int, int]] = {int(i): (0, 0, w, h) for i in here}
        door_ids = sorted(self.portals)
        prj: np.ndarray | list[np.ndarray] = (
            self._project_rects(np.stack([self.portals[d] for d in door_ids]), pose)
            if door_ids
            else []
        )
        portal_rect = {d: tuple(int(v) for v in prj[k]) for k, d in enumerate(door_ids)}
        queue = deque(rects)
        while queue:
            room = queue.popleft()
            ru0, rv0, ru1, rv1 = rects[room]
            for door, other in self.neigh[room]:
                pu0, pv0, pu1, pv1 = portal_rect[door]
                u0, v0, u1, v1 = max(ru0, pu0), max(rv0, pv0), min(ru1, pu1), min(rv1, pv1)
                if u0 >= u1 or v0 >= v1:
                    continue
                old = rects.get(other)
                new = (
                    (u0, v0, u1, v1)
                    if old is None
                    else (min(old[0], u0), min(old[1], v0), max(old[2], u1), max(old[3], v1))
                )
                if new != old:
                    rects[other] = new
                    queue.append(other)
        return rects

    def _here_in_building(self, here: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Of the rooms whose rectangle holds the camera, those of its storey; both rooms a
        flight of stairs joins when the camera is on or beside the flight."""
        cx, cy, cz = (float(v) for v in pose[:3, 3])
        k = int(np.clip(np.floor(cz / self.storey), 0, self.n_floors - 1))
        out = {int(i) for i in here if self.room_floor[i] == k}
        for st in self.stairs:
            x0, y0, x1, y1 = st.rect
            near = x0 - 0.5 <= cx <= x1 + 0.5 and y0 - 0.5 <= cy <= y1 + 0.5
            if near and st.z_low <= cz <= st.z_high + self.storey:
                out |= set(st.rooms)
        return np.array(sorted(out), dtype=np.int64)

    def _floor_of(self, z: np.ndarray) -> np.ndarray | None:
        """Storey of each world height (None in a one-floor apartment)."""
        if self.n_floors == 1:
            return None
        return cast(np.ndarray, np.searchsorted(self.floor_bounds, z, side="right"))

    # --- rendering ----------------------------------------------------------------------------
    def render(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render one view. ``pose``: (4, 4) camera-to-world, OpenCV axes.

        Returns rgb (H, W, 3) uint8, depth (H, W) float32 z-depth in metres (0 = missing),
        instances (H, W) int32.
        """
        pose = np.asarray(pose, dtype=np.float64)
        h, w = self.intr.height, self.intr.width
        rot = pose[:3, :3].astype(np.float32)
        o = pose[:3, 3].astype(np.float32)
        d = self.rays_cam @ rot.T  # (H, W, 3) world directions with unit camera-z component
        dx, dy, dz = (np.ascontiguousarray(d[..., k]) for k in range(3))
        with np.errstate(divide="ignore"):
            inv = [1.0 / np.where(np.abs(c) < 1e-12, np.float32(1e-12), c) for c in (dx, dy, dz)]

        # floor and ceiling planes
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = (0.0 - o[2]) / dz
            t_ceil = (self.ceiling - o[2]) / dz
        tbest = np.where(dz < 0, t_floor, np.where(dz > 0, t_ceil, np.inf)).astype(np.float32)
        bid = np.where(dz < 0, _FLOOR, np.where(dz > 0, _CEILING, _MISS)).astype(np.int32)

        # boxes, culled by portals and their own screen rectangle
        rooms = self.room_rects(pose)
        box_rect = self._project_rects(self.box_corners, pose)  # (B, 4)
        room_rect = np.zeros((len(self.room_boxes), 4), dtype=np.int64)
        room_rect[:, 0:2] = 1 << 30  # empty: u0 > u1
        for r, rect in rooms.items():
            room_rect[r] = rect
        # per box: union over its visible owner rooms of (box rect ∩ room rect)
        big = 1 << 30
        u0 = np.where(self.owner_mask, np.maximum(box_rect[:, None, 0], room_rect[None, :, 0]), big)
        v0 = np.where(self.owner_mask, np.maximum(box_rect[:, None, 1], room_rect[None, :, 1]), big)
        u1 = np.where(
            self.owner_mask, np.minimum(box_rect[:, None, 2], room_rect[None, :, 2]), -big
        )
        v1 = np.where(
            self.owner_mask, np.minimum(box_rect[:, None, 3], room_rect[None, :, 3]), -big
        )
        ok = (u0 < u1) & (v0 < v1)
        u0 = np.where(ok, u0, big).min(axis=1)
        v0 = np.where(ok, v0, big).min(axis=1)
        u1 = np.where(ok, u1, -big).max(axis=1)
        v1 = np.where(ok, v1, -big).max(axis=1)
        todo = np.flatnonzero(ok.any(axis=1))
        if not self.cull:
            todo = np.arange(len(self.lo))
            u0[:], v0[:], u1[:], v1[:] = 0, 0, w, h
        a_lo = self.lo - o  # (B, 3)
        a_hi = self.hi - o
        for b in todo:
            sl = (slice(int(v0[b]), int(v1[b])), slice(int(u0[b]), int(u1[b])))
            ix, iy, iz = inv[0][sl], inv[1][sl], inv[2][sl]
            t1 = a_lo[b, 0] * ix
            t2 = a_hi[b, 0] * ix
            tmin = np.minimum(t1, t2)
            tmax = np.maximum(t1, t2)
            t1 = a_lo[b, 1] * iy
            t2 = a_hi[b, 1] * iy
            np.maximum(tmin, np.minimum(t1, t2), out=tmin)
            np.minimum(tmax, np.maximum(t1, t2), out=tmax)
            t1 = a_lo[b, 2] * iz
            t2 = a_hi[b, 2] * iz
            np.maximum(tmin, np.minimum(t1, t2), out=tmin)
            np.minimum(tmax, np.maximum(t1, t2), out=tmax)
            tb = tbest[sl]
            hit = (tmin <= tmax) & (tmin > 0) & (tmin < tb)
            if hit.any():
                tb[hit] = tmin[hit]
                bid[sl][hit] = b
        return self._shade(o, dx, dy, dz, inv, tbest, bid)

    def _shade(
        self,
        o: np.ndarray,
        dx: np.ndarray,
        dy: np.ndarray,
        dz: np.ndarray,
        inv: list[np.ndarray],
        tbest: np.ndarray,
        bid: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Colour, depth and instance images from the nearest hit per pixel.

        ``o`` (3,) camera centre; ``dx, dy, dz`` (H, W) ray directions (unit camera z) and
        ``inv`` their reciprocals; ``tbest`` (H, W) ray parameter of the hit (= z-depth);
        ``bid`` (H, W) box index of the hit, or _FLOOR / _CEILING / _MISS.
        """
        h, w = tbest.shape
        t = tbest.ravel()
        b = bid.ravel()
        valid = np.isfinite(t) & (b != _MISS)
        t = np.where(valid, t, 0.0).astype(np.float32)
        d = np.stack([dx.ravel(), dy.ravel(), dz.ravel()], axis=1)  # (P, 3)
        p = o[None, :] + d * t[:, None]  # (P, 3) world hit points
        axis = np.full(len(t), 2, dtype=np.int64)
        sign = np.where(b == _CEILING, -1.0, 1.0).astype(np.float32)
        isbox = b >= 0
        bi = b[isbox]
        if len(bi):
            db = d[isbox]
            near = np.where(db > 0, self.lo[bi], self.hi[bi])  # (K, 3) entering faces
            invb = np.stack([inv[k].ravel()[isbox] for k in range(3)], axis=1)
            tn = np.where(np.abs(db) > 1e-9, (near - o[None, :]) * invb, -np.inf)
            ax = np.argmax(tn, axis=1)
            axis[isbox] = ax
            sign[isbox] = -np.sign(db[np.arange(len(bi)), ax])
            # snap the hit onto its face so patterns do not flicker with float error
            pk = p[isbox]
            pk[np.arange(len(bi)), ax] = near[np.arange(len(bi)), ax]
            p[isbox] = pk
        normal = np.zeros((len(t), 3), dtype=np.float32)
        normal[np.arange(len(t)), axis] = sign

        # material key per pixel
        key = np.full(len(t), self.default_key, dtype=np.int64)
        bm = np.where(isbox, self.box_material[np.maximum(b, 0)], -2)
        obj = bm >= 0
        key[obj] = bm[obj]
        wall = isbox & (bm == _WALL)
        floor = b == _FLOOR
        key[b == _CEILING] = self.ceiling_key
        for mask, base, offset in ((floor, self.floor_key0, 0.0), (wall, self.wall_key0, 0.06)):
            if mask.any():
                q = p[mask, :2] + offset * normal[mask, :2]
                room = self._room_at(q, None if base == self.floor_key0 else p[mask, 2])
                key[mask] = np.where(room >= 0, base + room, self.default_key)
        struct = isbox & (bm == _STRUCTURE)
        if struct.any():
            nz = normal[struct, 2]
            room = self._room_at(p[struct, :2] + 0.06 * normal[struct, :2], p[struct, 2])
            side = np.where(nz > 0.5, self.floor_key0 + room, self.wall_key0 + room)
            side = np.where(room >= 0, side, self.default_key)
            key[struct] = np.where(nz < -0.5, self.ceiling_key, side)
        key[~valid] = self.default_key

        colour = np.zeros((len(t), 3), dtype=np.float32)
        order = np.argsort(key, kind="stable")
        ks = key[order]
        starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        ends = np.r_[starts[1:], len(ks)]
        for s, e in zip(starts, ends, strict=True):
            idx = order[s:e]
            look = self.surface[int(ks[s])]
            if isinstance(look, WallLook):
                colour[idx] = wall_albedo(look, p[idx], axis[idx])
            else:
                colour[idx] = albedo(look, p[idx], axis[idx])

        light = (
            _AMBIENT
            + _DIFFUSE * np.maximum(normal @ _LIGHT, 0.0)
            + _FILL_W * np.maximum(normal @ _FILL, 0.0)
        )
        dist2 = t * t * np.einsum("ij,ij->i", d, d)
        light = light / (1.0 + _FALLOFF * dist2)
        rgb = np.clip(colour * light[:, None] * 255.0 + 0.5, 0, 255).astype(np.uint8)
        rgb[~valid] = 0
        depth = np.where(valid & (t <= self.max_depth), t, 0.0).astype(np.float32)
        inst = np.where(isbox, self.box_instance[np.maximum(b, 0)], 0).astype(np.int32)
        return rgb.reshape(h, w, 3), depth.reshape(h, w), inst.reshape(h, w)

    def _room_at(self, xy: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
        """Room id at each world (x, y) on the storey of height ``z`` (None: the ground floor)."""
        g = self.room_grids[0]
        ij = np.floor((xy - self.grid_origin) / self.grid_res).astype(np.int64)
        ix = np.clip(ij[:, 0], 0, g.shape[1] - 1)
        iy = np.clip(ij[:, 1], 0, g.shape[0] - 1)
        floors = None if z is None else self._floor_of(z)
        if floors is None:
            return cast(np.ndarray, g[iy, ix])
        return cast(np.ndarray, self._grid_stack[floors, iy, ix])


def render_frames(
    apartment: Apartment, config: SyntheticConfig, poses: np.ndarray | None = None
) -> Iterator[Frame]:
    """Render the apartment along its trajectory (or along ``poses`` (F, 4, 4) when given).

    Frames come in order, with instance maps; ``config.workers`` threads render in parallel
    (numpy releases the GIL), which changes nothing in the output.
    """
    from topofield.scan.synthetic.trajectory import plan_trajectory

    if poses is None:
        poses = plan_trajectory(apartment, config)
    intr = camera_intrinsics(config)
    renderer = Renderer(apartment, intr, config.max_depth)

    def make(i: int) -> Frame:
        rgb, depth, inst = renderer.render(poses[i])
        return Frame(i, f"{i:06d}", rgb, depth, np.asarray(poses[i], dtype=np.float64), intr, inst)

    if config.workers <= 1:
        for i in range(len(poses)):
            yield make(i)
        return
    with ThreadPoolExecutor(max_workers=config.workers) as pool:
        pending: deque[Future[Frame]] = deque()
        nxt = 0
        while nxt < len(poses) or pending:
            while nxt < len(poses) and len(pending) < 2 * config.workers:
                pending.append(pool.submit(make, nxt))
                nxt += 1
            yield pending.popleft().result()

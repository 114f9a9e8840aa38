"""Toy LOP targets for the field's tests: box rooms, box objects, random target embeddings.

Not the project's synthetic apartment (``topofield.scan.synthetic``): just enough geometry and
target structure (per-room region texts, "object in room" texts, noisy per-view visual rows) to
test that the field learns positions -> targets, fast and without any model.
"""

from __future__ import annotations

import numpy as np

from topofield.field import FieldConfig
from topofield.targets.types import Head, HeadTargets, LOPTargets


def tiny_field_config(**kw: object) -> FieldConfig:
    """A field that trains in moments: 4 levels of 2 features, a 2^10-row table, base
    resolution 4, one hidden layer of 32 (``kw`` override any of them)."""
    base: dict[str, object] = {
        "levels": 4,
        "features_per_level": 2,
        "log2_hashmap_size": 10,
        "base_resolution": 4,
        "mlp_depth": 1,
        "mlp_width": 32,
    }
    return FieldConfig(**{**base, **kw})  # type: ignore[arg-type]


def _unit(rng: np.random.Generator, n: int, d: int) -> np.ndarray:
    v = rng.standard_normal((n, d)).astype(np.float32)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _box_surface(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    """n points uniformly on the surface of the box [lo, hi] (area-weighted faces)."""
    size = hi - lo
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    p = lo + rng.random((n, 3)) * size
    axis = face % 3
    side = face // 3
    p[np.arange(n), axis] = np.where(side == 0, lo[axis], hi[axis])
    return p


def apartment_targets(
    n_points: int = 200_000,
    grid: tuple[int, int] = (3, 2),
    room_size: tuple[float, float, float] = (3.5, 3.0, 2.6),
    objects_per_room: int = 3,
    frames_per_room: int = 25,
    dims: dict[str, int] | None = None,
    seed: int = 0,
    point_seed: int | None = None,
) -> LOPTargets:
    """Rooms on a grid (walls, floor, ceiling as surfaces) with box objects, as LOP targets.

    Heads: region (one row per room), semantic (per room background + per object "label in room"),
    visual (per frame view rows for background, noisy: a random frame of the room; one row per
    object crop). ``region_id`` is the room, ``instance_id`` the object (0 = background).
    """
    rng = np.random.default_rng(seed)
    dims = dims or {Head.VISUAL.value: 512, Head.REGION.value: 384, Head.SEMANTIC.value: 384}
    gx, gy = grid
    n_rooms = gx * gy
    rx, ry, rz = room_size
    rooms = [
        (np.array([i * rx, j * ry, 0.0]), np.array([(i + 1) * rx, (j + 1) * ry, rz]))
        for j in range(gy)
        for i in range(gx)
    ]
    inset = 0.05  # half wall thickness: a room's wall surface sits 5 cm inside its boundary

    # Objects: boxes on the floor of each room.
    objects = []  # (room, lo, hi, label)
    for r, (lo, hi) in enumerate(rooms):
        for _ in range(objects_per_room):
            size = rng.uniform(0.12, 0.3, 3) * (hi - lo)  # inside the room, clear of its walls
            o_lo = lo + inset + rng.random(3) * (hi - lo - 2 * inset - size)
            o_lo[2] = 0.0
            objects.append((r, o_lo, o_lo + size, int(rng.integers(0, 8))))

    pairs = sorted({(o[3], o[0]) for o in objects})
    pair_row = {p: n_rooms + i for i, p in enumerate(pairs)}
    n_frames = n_rooms * frames_per_room
    region_table = _unit(rng, n_rooms, dims[Head.REGION.value])
    sem_table = _unit(rng, n_rooms + len(pairs), dims[Head.SEMANTIC.value])
    vis_table = _unit(rng, n_frames + len(objects), dims[Head.VISUAL.value])
    rng = np.random.default_rng([seed, seed if point_seed is None else point_seed, 1])

    n_obj_pts = n_points // 3
    n_bg = n_points - n_obj_pts
    # Background: each room's inset box surface.
    room_of_bg = rng.integers(0, n_rooms, n_bg)
    bg = np.empty((n_bg, 3))
    for r, (lo, hi) in enumerate(rooms):
        sel = room_of_bg == r
        bg[sel] = _box_surface(
            rng, lo + np.array([inset, inset, 0]), hi - np.array([inset, inset, 0]), int(sel.sum())
        )
    obj_of_pt = rng.integers(0, len(objects), n_obj_pts)
    ob = np.empty((n_obj_pts, 3))
    for k, (_, lo, hi, _) in enumerate(objects):
        sel = obj_of_pt == k
        ob[sel] = _box_surface(rng, lo, hi, int(sel.sum()))

    xyz = np.concatenate([bg, ob]).astype(np.float32)
    region = np.concatenate(
        [room_of_bg, np.array([objects[k][0] for k in obj_of_pt], dtype=np.int64)]
    )
    instance = np.concatenate([np.zeros(n_bg, np.int64), obj_of_pt.astype(np.int64) + 1])
    is_obj = instance > 0

    # Region head: one text per room.
    region_head = HeadTargets(
        region_table,
        region.astype(np.int32),
        np.ones(n_points, np.float32),
        region.astype(np.int64),
    )

    # Semantic head: rows 0..R-1 room background texts, then one per distinct (label, room).
    sem_index = region.copy()
    obj_rows = np.array([pair_row[(objects[k][3], objects[k][0])] for k in obj_of_pt])
    sem_index[is_obj] = obj_rows
    sem_weight = np.where(is_obj, rng.uniform(0.5, 1.0, n_points), 1.0).astype(np.float32)
    sem_head = HeadTargets(
        sem_table, sem_index.astype(np.int32), sem_weight, sem_index.astype(np.int64)
    )

    # Visual head: per-room frames (a background point's target is one random frame of its room),
    # and one crop row per object.
    frame = region * frames_per_room + rng.integers(0, frames_per_room, n_points)
    vis_index = np.where(is_obj, n_frames + instance - 1, frame)
    vis_weight = np.exp(-0.5 * rng.uniform(0.5, 4.0, n_points)).astype(np.float32)
    vis_head = HeadTargets(
        vis_table, vis_index.astype(np.int32), vis_weight, vis_index.astype(np.int64)
    )

    return LOPTargets(
        xyz=xyz,
        heads={
            Head.VISUAL.value: vis_head,
            Head.REGION.value: region_head,
            Head.SEMANTIC.value: sem_head,
        },
        region_id=region,
        instance_id=instance,
        frame_index=frame.astype(np.int32),
        region_labels=[f"room{r}" for r in range(n_rooms)],
        object_labels=[f"obj{k}" for k in range(8)],
    )


def region_accuracy(model, targets: LOPTargets) -> float:  # type: ignore[no-untyped-def]
    """Fraction of points whose nearest region-table row (cosine) is their room."""
    import torch

    table = torch.from_numpy(targets.heads[Head.REGION.value].table)
    emb = model.embed(targets.xyz, heads=[Head.REGION.value], out_device="cpu")[Head.REGION.value]
    pred = (emb @ table.T).argmax(1).numpy()
    return float((pred == targets.region_id).mean())

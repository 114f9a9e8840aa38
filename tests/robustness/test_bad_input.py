"""Bad input, by hand: corrupt / truncated / wrong-dtype / mismatched images for every scan
reader (a ScanFormatError naming the file) and for the frames endpoint (422 problem+json naming
the field, nothing queued, the bundle untouched); bodies the JSON parser cannot take (deep
nesting, not UTF-8) on every JSON route; a map update whose write fails mid-way; a streamed
body over the limit that then stalls."""

from __future__ import annotations

import base64
import io
import re
import shutil
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image

from tests.local_http import read_response
from tests.robustness.service import MAX_BODY_BYTES, STATS, TOKEN, Served
from tests.scan.fixtures import write_matterport, write_replica, write_scannet
from tests.service.live import frames_payload, wait_job
from topofield.errors import ScanFormatError
from topofield.scan.formats import open_scan, read_native

PROBLEM = "application/problem+json"
SCENE = "small"


def encode(arr: np.ndarray, fmt: str = "PNG", mode: str | None = None) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr, mode).save(buf, format=fmt)
    return buf.getvalue()


def assert_problem(r: httpx.Response, status: int) -> dict[str, Any]:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["status"] == status and body["detail"]
    return body


# --- scan readers ---------------------------------------------------------------------------
# (colour file, depth file) of frame 2 in each format's layout (tests/scan/fixtures.py)
FRAME2: dict[str, tuple[str, str]] = {
    "native": ("rgb/000002.png", "depth/000002.png"),
    "replica": ("results/frame000002.jpg", "results/depth000002.png"),
    "scannet": ("color/2.jpg", "depth/2.png"),
    "matterport3d": (
        "undistorted_color_images/pano002_i1_2.jpg",
        "undistorted_depth_images/pano002_d1_2.png",
    ),
}
WRITERS: dict[str, Callable[..., Path]] = {
    "replica": write_replica,
    "scannet": write_scannet,
    "matterport3d": write_matterport,
}


@pytest.fixture(scope="module")
def scans(tiny_scan_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tiny scan in every format (written once; each test corrupts a copy)."""
    root = tmp_path_factory.mktemp("formats")
    native = read_native(tiny_scan_dir)
    out = {"native": tiny_scan_dir}
    for name, write in WRITERS.items():
        out[name] = write(native, root / name)
    return out


def _size(path: Path) -> tuple[int, int]:
    with Image.open(path) as img:
        return img.size


CORRUPTIONS: dict[str, Callable[[Path, Path], str]] = {}
"""name -> corrupt(colour path, depth path) -> the file the error must name."""


def corruption(fn: Callable[[Path, Path], str]) -> Callable[[Path, Path], str]:
    CORRUPTIONS[fn.__name__] = fn
    return fn


@corruption
def truncated_colour(rgb: Path, depth: Path) -> str:
    rgb.write_bytes(rgb.read_bytes()[: max(40, rgb.stat().st_size // 3)])
    return rgb.name


@corruption
def garbage_colour(rgb: Path, depth: Path) -> str:
    rgb.write_bytes(b"\x00\x01 this is not an image" * 10)
    return rgb.name


@corruption
def sixteen_bit_colour(rgb: Path, depth: Path) -> str:
    w, h = _size(rgb)
    rgb.write_bytes(encode(np.full((h, w), 40000, np.uint16)))  # a PNG under the .jpg name too
    return rgb.name


@corruption
def truncated_depth(rgb: Path, depth: Path) -> str:
    depth.write_bytes(depth.read_bytes()[:60])
    return depth.name


@corruption
def eight_bit_depth(rgb: Path, depth: Path) -> str:
    w, h = _size(depth)
    depth.write_bytes(encode(np.full((h, w), 200, np.uint8), mode="L"))
    return depth.name


@corruption
def rgb_depth(rgb: Path, depth: Path) -> str:
    w, h = _size(depth)
    depth.write_bytes(encode(np.zeros((h, w, 3), np.uint8)))
    return depth.name


@corruption
def jpeg_depth(rgb: Path, depth: Path) -> str:
    w, h = _size(depth)
    depth.write_bytes(encode(np.full((h, w), 90, np.uint8), "JPEG", "L"))
    return depth.name


@corruption
def depth_of_another_size(rgb: Path, depth: Path) -> str:
    w, h = _size(depth)
    depth.write_bytes(encode(np.full((h // 2, w // 2), 1500, np.uint16)))
    return depth.name


@corruption
def missing_depth(rgb: Path, depth: Path) -> str:
    depth.unlink()
    return depth.name


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
@pytest.mark.parametrize("fmt", sorted(FRAME2))
def test_reader_names_the_bad_file(
    scans: dict[str, Path], tmp_path: Path, fmt: str, kind: str
) -> None:
    scan_dir = Path(shutil.copytree(scans[fmt], tmp_path / fmt))
    colour, depth = (scan_dir / p for p in FRAME2[fmt])
    assert colour.is_file() and depth.is_file()
    bad = CORRUPTIONS[kind](colour, depth)
    # the file, or for a count mismatch that cannot tell which file its folder
    named = bad if kind != "missing_depth" or fmt == "native" else depth.parent.name
    with pytest.raises(ScanFormatError, match=re.escape(named)):
        scan = open_scan(scan_dir)  # some readers see a missing file at once
        _ = scan[0]
        _ = scan[2]
    STATS[f"bad scan files ({kind})"] += 1


def test_native_colour_and_depth_of_different_sizes(tiny_scan_dir: Path, tmp_path: Path) -> None:
    scan_dir = Path(shutil.copytree(tiny_scan_dir, tmp_path / "s"))
    rgb = scan_dir / "rgb" / "000002.png"
    w, h = _size(rgb)
    rgb.write_bytes(encode(np.zeros((h + 8, w, 3), np.uint8)))
    with pytest.raises(ScanFormatError, match=r"000002.*colour is .* but depth is"):
        _ = read_native(scan_dir)[2]


# --- the frames endpoint ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def good_frame(small_scan_dir: Path) -> tuple[dict[str, Any], dict[str, str]]:
    frames, labels = frames_payload(small_scan_dir, [1])
    return frames[0], labels


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _png_of(frame: dict[str, Any], key: str) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(frame[key]))))


def bad_frames(frame: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """name -> a copy of ``frame`` with one thing wrong."""
    rgb, depth = _png_of(frame, "rgb_base64"), _png_of(frame, "depth_base64")
    h, w = depth.shape
    rgb_png = base64.b64decode(frame["rgb_base64"])
    jpeg = encode(rgb, "JPEG")
    out = {
        "rgb truncated PNG": {**frame, "rgb_base64": _b64(rgb_png[: len(rgb_png) // 2])},
        "rgb truncated JPEG": {**frame, "rgb_base64": _b64(jpeg[: len(jpeg) // 3])},
        "rgb garbage": {**frame, "rgb_base64": _b64(b"\x89PNG\r\n\x1a\n" + b"\x00" * 64)},
        "rgb 16-bit grey": {**frame, "rgb_base64": _b64(encode(depth.astype(np.uint16)))},
        "rgb GIF": {**frame, "rgb_base64": _b64(encode(rgb, "GIF"))},
        "rgb BMP": {**frame, "rgb_base64": _b64(encode(rgb, "BMP"))},
        "rgb of another size": {**frame, "rgb_base64": _b64(encode(rgb[: h // 2, : w // 2]))},
        "rgb not base64": {**frame, "rgb_base64": "!!not base64!!"},
        "depth 8-bit": {
            **frame,
            "depth_base64": _b64(encode((depth // 256).astype(np.uint8), mode="L")),
        },
        "depth RGB": {**frame, "depth_base64": frame["rgb_base64"]},
        "depth JPEG": {**frame, "depth_base64": _b64(encode(rgb[..., 0], "JPEG", "L"))},
        "depth truncated": {
            **frame,
            "depth_base64": _b64(base64.b64decode(frame["depth_base64"])[:80]),
        },
        "depth TIFF float": {
            **frame,
            "depth_base64": _b64(encode(depth.astype(np.float32), "TIFF", "F")),
        },
        "depth of another size": {
            **frame,
            "depth_base64": _b64(encode(depth[: h // 2].astype(np.uint16))),
        },
        "depth_scale giving infinite depths": {**frame, "depth_scale": 1e-42},
        "instances of another size": {
            **frame,
            "instances_base64": _b64(encode(np.ones((h // 2, w), np.uint16))),
        },
        "instances RGB": {**frame, "instances_base64": frame["rgb_base64"]},
        "instances garbage": {**frame, "instances_base64": _b64(b"GIF89a" + b"\x00" * 40)},
    }
    return out


BAD_FRAME_KINDS = [
    "rgb truncated PNG",
    "rgb truncated JPEG",
    "rgb garbage",
    "rgb 16-bit grey",
    "rgb GIF",
    "rgb BMP",
    "rgb of another size",
    "rgb not base64",
    "depth 8-bit",
    "depth RGB",
    "depth JPEG",
    "depth truncated",
    "depth TIFF float",
    "depth of another size",
    "depth_scale giving infinite depths",
    "instances of another size",
    "instances RGB",
    "instances garbage",
]


def _snapshot(served: Served) -> tuple[bytes, bytes, int]:
    d = served.store / SCENE
    return (
        (d / "manifest.json").read_bytes(),
        (d / "topomap.json").read_bytes(),
        len(served.state.jobs.list()),
    )


def test_frames_endpoint_refuses_bad_images(
    robust: Served,
    rhttp: httpx.Client,
    auth: dict[str, str],
    good_frame: tuple[dict[str, Any], dict[str, str]],
) -> None:
    frame, labels = good_frame
    bad = bad_frames(frame)
    assert sorted(bad) == sorted(BAD_FRAME_KINDS)
    before = _snapshot(robust)
    revision = rhttp.get(f"/v1/scenes/{SCENE}").json()["revision"]
    for kind in BAD_FRAME_KINDS:
        # the bad frame second: the good one before it must not be queued either
        body = {"frames": [frame, bad[kind]], "instance_labels": labels}
        r = rhttp.post(f"/v1/scenes/{SCENE}/frames", json=body, headers=auth)
        problem = assert_problem(r, 422)
        # the second frame is named: by the service's own check, or by the schema's (base64)
        assert "frames[1]" in problem["detail"] or "frames.1." in problem["detail"], (
            kind,
            problem["detail"],
        )
        STATS["bad frames (HTTP 422)"] += 1
    assert _snapshot(robust) == before  # no job, no new revision, the map file untouched
    assert rhttp.get(f"/v1/scenes/{SCENE}").json()["revision"] == revision


def test_failed_map_update_leaves_the_bundle(
    robust: Served,
    rhttp: httpx.Client,
    auth: dict[str, str],
    good_frame: tuple[dict[str, Any], dict[str, str]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The write of an update fails half-way (disk full after some files): the job reads
    failed, the bundle on disk and the served map are the old ones, nothing is left over, and
    the next update works."""
    frame, labels = good_frame
    store = robust.state.store
    real_write = store.write

    def boom(path: Path) -> None:
        raise OSError("disk full (test)")

    def failing_write(scene_id: str, files: Any, manifest: Any, hook: Any = None) -> Any:
        return real_write(scene_id, {**files, "zz-after-the-others.bin": boom}, manifest, hook)

    before = _snapshot(robust)[:2]
    meta = rhttp.get(f"/v1/scenes/{SCENE}/topomap").json()["meta"]
    monkeypatch.setattr(store, "write", failing_write)
    r = rhttp.post(
        f"/v1/scenes/{SCENE}/frames",
        json={"frames": [frame], "instance_labels": labels},
        headers=auth,
    )
    assert r.status_code == 202, r.text
    job = wait_job(rhttp, r.json()["id"])
    assert job["state"] == "failed" and "disk full" in job["error"], job
    assert _snapshot(robust)[:2] == before
    assert rhttp.get(f"/v1/scenes/{SCENE}/topomap").json()["meta"] == meta
    assert not [
        p
        for p in robust.store.iterdir()
        if p.name.startswith(".") and p.name not in (".jobs", ".scans")
    ]
    # the updater whose tracker saw the unsaved frames is dropped (service/tasks.py)
    assert SCENE not in robust.state.updates._updaters
    assert (
        rhttp.post(f"/v1/scenes/{SCENE}/regions", json={"points": [[1, 1, 1]]}).status_code == 200
    )
    monkeypatch.undo()
    # the next update starts from the saved map, as if the failed one never happened
    r = rhttp.post(
        f"/v1/scenes/{SCENE}/frames",
        json={"frames": [frame], "instance_labels": labels},
        headers=auth,
    )
    job = wait_job(rhttp, r.json()["id"])
    assert job["state"] == "succeeded", job
    after = rhttp.get(f"/v1/scenes/{SCENE}/topomap").json()["meta"]
    assert after["frames_seen"] == meta["frames_seen"] + 1


# --- bodies the parser cannot take ----------------------------------------------------------
UNPARSABLE = {
    "deeply nested list": b"[" * 100_000 + b"]" * 100_000,
    "deeply nested object": b'{"a":' * 50_000 + b"1" + b"}" * 50_000,
    "not UTF-8": b'{"points": [[1, 1, 1]], "x": "\xff\xfe"}',
    "UTF-16 garbage": "{}".encode("utf-16")[:3],
    "truncated": b'{"points": [[1, 1',
    "NaN token": b'{"points": [[NaN, 1, 1]], "text": "x", "start": [NaN, 0], "goal": 0}',
}
JSON_ROUTES = [
    ("/v1/scenes/small/regions", False),
    ("/v1/scenes/small/objects", False),
    ("/v1/scenes/small/localize", False),
    ("/v1/scenes/small/plan", False),
    ("/v1/scenes/small/frames", True),
    ("/v1/scenes", True),
]


@pytest.mark.parametrize("payload", sorted(UNPARSABLE))
def test_unparsable_bodies_are_422(rhttp: httpx.Client, auth: dict[str, str], payload: str) -> None:
    for path, write in JSON_ROUTES:
        r = rhttp.post(
            path,
            content=UNPARSABLE[payload],
            headers={"content-type": "application/json", **(auth if write else {})},
        )
        assert_problem(r, 422)
        STATS["unparsable bodies (HTTP 422)"] += 1
    broken = rhttp.post(
        "/v1/scenes/small/localize",
        content=b'--xx\r\nContent-Disposition: form-data; name="image"\r\n\r\nabc',
        headers={"content-type": "multipart/form-data; boundary=xx"},
    )
    assert_problem(broken, 422)


def test_413_for_a_chunked_body_that_stalls(robust: Served) -> None:
    """No Content-Length, chunks past the limit, then the client stalls (never ends the
    body): the 413 arrives anyway."""
    with socket.create_connection(("127.0.0.1", robust.settings.port), timeout=15) as s:
        s.sendall(
            b"POST /v1/scenes/small/regions HTTP/1.1\r\nHost: x\r\n"
            b"Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
        )
        chunk = b" " * 65536
        sent = 0
        try:
            while sent <= MAX_BODY_BYTES + 65536:
                s.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
                sent += len(chunk)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered and closed early: fine
        data = read_response(s)
    head, _, body = data.partition(b"\r\n\r\n")
    assert head.split(b"\r\n", 1)[0].split()[1] == b"413", data[:300]
    assert b"application/problem+json" in head and b'"status":413' in body


@pytest.mark.parametrize("path", [p for p, _ in JSON_ROUTES])
def test_413_before_the_body_on_every_post_route(robust: Served, path: str) -> None:
    """A Content-Length over the limit with the token, then nothing: the 413 comes at once,
    without waiting for a body that never comes (without the token a mutating route answers
    401 first: tests/service/test_auth_before_body.py)."""
    with socket.create_connection(("127.0.0.1", robust.settings.port), timeout=10) as s:
        s.sendall(
            f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            f"Authorization: Bearer {TOKEN}\r\n"
            f"Content-Length: {MAX_BODY_BYTES * 50}\r\n\r\n".encode()
        )
        data = read_response(s)
    head, _, body = data.partition(b"\r\n\r\n")
    assert head.split()[1] == b"413", data[:300]
    assert b'"status":413' in body
    STATS["oversized bodies (HTTP 413)"] += 1

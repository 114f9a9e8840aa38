"""Finding model weights on disk, checking them, and sharing loaded models.

Nothing here downloads: a model is either a local directory or a Hugging Face hub id that is
already in the local hub cache. Anything else raises :class:`~topofield.errors.ModelNotFoundError`
at once with instructions, so a build machine without network never hangs on a download.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import threading
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar, cast

from topofield.errors import InputError, ModelNotFoundError

__all__ = [
    "ModelIntegrityError",
    "check_device",
    "file_sha256",
    "quiet_transformers",
    "save_random_model",
    "resolve_model_dir",
    "shared_model",
    "verify_sha256",
]

T = TypeVar("T")


class ModelIntegrityError(ModelNotFoundError):
    """A model's files are present but are not the expected ones (a sha256 mismatch)."""


def _looks_like_path(name: str) -> bool:
    return (
        name.startswith(("/", "./", "../", "~", "\\"))
        or name.count("/") > 1
        or os.sep in name.replace("/", "")
        or (len(name) > 1 and name[1] == ":")  # Windows drive
    )


def resolve_model_dir(
    name: str | os.PathLike[str],
    *,
    what: str,
    hub_prefixes: tuple[str, ...] = (),
    cache_dir: str | os.PathLike[str] | None = None,
) -> tuple[Path, str]:
    """Where the files of model ``name`` are, without touching the network.

    ``name`` is a local directory or a hub id (``"owner/model"``); a bare name is also tried
    under each of ``hub_prefixes`` (sentence-transformers' ``"all-mpnet-base-v2"`` means
    ``"sentence-transformers/all-mpnet-base-v2"``). ``cache_dir`` overrides the hub cache
    (default ``$HF_HUB_CACHE``, ``~/.cache/huggingface/hub``). ``what`` names the model's role in
    error messages ("sentence encoder", "CLIP model").

    Returns ``(directory, model_id)`` where ``model_id`` is the hub id, or the absolute
    directory for a local path. Raises :class:`ModelNotFoundError` naming the model and how to
    provide it.
    """
    text = os.fspath(name)
    if not text.strip():
        raise InputError(f"{what}: model name is empty")
    path = Path(text).expanduser()
    if path.is_dir():
        return path.resolve(), str(path.resolve())
    if path.exists():
        raise ModelNotFoundError(f"{what} {text!r} is a file; pass the model's directory instead")
    if _looks_like_path(text):
        raise ModelNotFoundError(
            f"{what} directory {text!r} does not exist; pass the directory that holds the model's "
            "config.json and weights"
        )

    from huggingface_hub import constants, snapshot_download
    from huggingface_hub.errors import LocalEntryNotFoundError

    candidates = [text] if "/" in text else [*(f"{p}/{text}" for p in hub_prefixes), text]
    for repo_id in candidates:
        try:
            snap = snapshot_download(
                repo_id,
                local_files_only=True,
                cache_dir=os.fspath(cache_dir) if cache_dir else None,
            )
        except (LocalEntryNotFoundError, ValueError, OSError):
            continue
        return Path(snap), repo_id
    cache = os.fspath(cache_dir) if cache_dir else constants.HF_HUB_CACHE
    repo_id = candidates[0]
    raise ModelNotFoundError(
        f"{what} {repo_id!r} is not available: it is not a local directory and not in the local "
        f"Hugging Face cache ({cache}), and TopoField never downloads at run time. Either run "
        f"`hf download {repo_id}` on a machine with network access and copy that cache here "
        f"(or point HF_HUB_CACHE at it), or save the model to a directory "
        f"(`.save_pretrained(dir)`) and pass that directory's path instead of the hub id."
    )


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in ``chunk``-byte pieces."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


_verified: dict[tuple[str, int, int], str] = {}
_verified_lock = threading.Lock()


def verify_sha256(directory: Path, expected: Mapping[str, str], *, what: str) -> None:
    """Check that each ``directory / file`` has the sha256 in ``expected`` (file -> hex digest).

    A file that passed is not hashed again in this process while its path, size and mtime are
    unchanged. Raises :class:`ModelIntegrityError` naming the file, both digests and what to do.
    """
    for rel, want in expected.items():
        path = directory / rel
        try:
            st = path.stat()
        except FileNotFoundError as exc:
            raise ModelIntegrityError(
                f"{what} at {directory} is incomplete: {rel} is missing; reinstall the model"
            ) from exc
        key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
        with _verified_lock:
            if _verified.get(key) == want:
                continue
        got = file_sha256(path)
        if got != want.lower():
            raise ModelIntegrityError(
                f"{what} at {directory}: {rel} has sha256 {got}, expected {want}. The files are "
                "not the pinned upstream weights (corrupted or replaced); refusing to load them. "
                "Reinstall the package that provides them, or pass a model directory you trust."
            )
        with _verified_lock:
            _verified[key] = want


_shared: dict[tuple[Any, ...], Any] = {}
_shared_lock = threading.Lock()


def shared_model(key: tuple[Any, ...], load: Callable[[], T]) -> T:
    """The model cached under ``key`` in this process, loading it with ``load()`` the first time.

    Encoders built for the same weights and device share one model (a CLIP ViT-B/32 is 600 MB),
    e.g. a CLIP image encoder and a CLIP text encoder. Loading runs under a lock, so concurrent
    callers load once.
    """
    with _shared_lock:
        if key not in _shared:
            _shared[key] = load()
        return cast(T, _shared[key])


def check_device(device: str) -> str:
    """Validate a torch device string ("cpu", "cuda", "cuda:1"); refuse CUDA when absent."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise InputError(f"unknown device {device!r}; use 'cpu' or 'cuda'") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError(f"device {device!r} requested but CUDA is not available; use 'cpu'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise InputError(f"device {device!r}: only {torch.cuda.device_count()} CUDA devices")
    return str(dev)


@contextlib.contextmanager
def quiet_transformers() -> Iterator[None]:
    """Hide transformers' "Loading weights" progress bars while loading, then restore them."""
    from transformers.utils import logging as hf_logging

    was_enabled = hf_logging.is_progress_bar_enabled()
    if was_enabled:
        hf_logging.disable_progress_bar()
    try:
        yield
    finally:
        if was_enabled:
            hf_logging.enable_progress_bar()


def save_random_model(
    model_cls: Any, config: Any, seed: int, out: Path, parts: tuple[Any, ...], note: str
) -> Path:
    """A randomly initialised transformers model (``model_cls(config)``, weights drawn from
    ``seed`` without touching the global RNG) saved to ``out`` with its ``parts`` (tokenizer,
    processor: each ``save_pretrained``) and a README saying ``note``; returns ``out``. For
    tests and benchmarks that need the real code path without hub weights."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = model_cls(config).eval()
    with quiet_transformers():
        model.save_pretrained(out)
    for part in parts:
        part.save_pretrained(out)
    (out / "README.md").write_text(note)
    return out

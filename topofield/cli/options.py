"""The arguments several ``topofield`` commands share: the store, ROS bag options, encoders,
detector and room types, and the configs made from them.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from topofield.errors import InputError

if TYPE_CHECKING:  # the commands import the library when they run (a fast --help)
    from topofield.rooms import LayoutConfig
    from topofield.store import SceneStore
    from topofield.targets.config import TargetConfig

    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]
    """What ``add_subparsers`` returns: each command module's ``register`` adds to it."""


def _bag_options(args: argparse.Namespace) -> dict[str, object]:
    """The rosbag reader's options given on the command line (others keep their defaults)."""
    names = {
        "color_topic": "color_topic",
        "depth_topic": "depth_topic",
        "info_topic": "info_topic",
        "pose_topic": "pose_topic",
        "frame": "fixed_frame",
        "camera_frame": "camera_frame",
        "pair_tolerance": "pair_tolerance",
        "min_interval": "min_interval",
        "min_translation": "min_translation",
        "min_rotation": "min_rotation_deg",
        "max_frames": "max_frames",
    }
    return {
        opt: getattr(args, arg)
        for arg, opt in names.items()
        if getattr(args, arg, None) is not None
    }


def _add_bag_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS bags (see `topofield scan topics BAG`)")
    g.add_argument("--color-topic", default=None, help="sensor_msgs/Image or CompressedImage")
    g.add_argument("--depth-topic", default=None, help="depth registered to the colour camera")
    g.add_argument("--info-topic", default=None, help="sensor_msgs/CameraInfo of that camera")
    g.add_argument("--pose-topic", default=None, help="optional PoseStamped / Odometry topic")
    g.add_argument("--frame", default=None, help="fixed TF frame of the poses (default: map)")
    g.add_argument("--camera-frame", default=None, help="default: the depth images' frame_id")
    g.add_argument("--pair-tolerance", type=float, default=None, help="seconds (default 0.02)")
    g.add_argument("--min-interval", type=float, default=None, help="seconds between frames")
    g.add_argument("--min-translation", type=float, default=None, help="metres between frames")
    g.add_argument("--min-rotation", type=float, default=None, help="degrees between frames")
    g.add_argument("--max-frames", type=int, default=None)


def _room_types(value: str | None) -> tuple[str, ...] | None:
    """``--room-types``: a comma-separated list, or a text file of one room type a line."""
    from topofield.errors import InputError

    if value is None:
        return None
    path = Path(value)
    if path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"{value}: cannot read room types (one per line): {exc}") from exc
        names = [line.strip() for line in text.splitlines() if line.strip()]
    else:
        names = [n.strip() for n in value.split(",") if n.strip()]
    if not names:
        raise InputError(f"--room-types {value!r} names no room type")
    return tuple(names)


def _add_detector_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--detector-model",
        default=None,
        help="open-vocabulary detector: FAMILY=DIR|HUB_ID (family owlv2, owlvit or "
        "grounding-dino; a hub id must be in the local cache), or DIR|HUB_ID with --detector "
        "FAMILY; nothing is downloaded",
    )
    p.add_argument(
        "--vocabulary",
        default="default",
        help="object classes to detect: 'default' (the shipped indoor vocabulary) or a text "
        "file, one class a line",
    )


def _detector_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--detector-model`` as the detector's options (``{}`` without one); a model of another
    family than ``--detector`` fails here."""
    from topofield.perception.choice import AUTO, OPEN_VOCABULARY

    spec = args.detector_model
    if not spec:
        return {}
    family, sep, model = spec.partition("=")
    if sep and family in OPEN_VOCABULARY:
        if args.detector not in (AUTO, family):
            raise InputError(f"--detector-model {spec!r} is a {family} model, not {args.detector}")
        return {"family": family, "model": model} if args.detector == AUTO else {"model": model}
    if args.detector in OPEN_VOCABULARY:
        return {"model": spec}
    raise InputError(
        f"--detector-model {spec!r}: say which family it is (owlv2=DIR, owlvit=DIR, "
        "grounding-dino=DIR) or pass --detector owlv2|owlvit|grounding-dino"
    )


def _target_config(args: argparse.Namespace, **given: Any) -> TargetConfig:
    """The target config of the encoder and detector arguments (``--image-encoder``,
    ``--clip-model``, ``--text-model`` where the command has it, ``--detector``,
    ``--detector-model``, ``--vocabulary``) and ``given``; a bad vocabulary file or detector
    model fails here, before anything is built."""
    from topofield.perception.vocabulary import load_vocabulary
    from topofield.targets.config import TargetConfig

    load_vocabulary(args.vocabulary)  # InputError: missing, empty or not text
    detector_options = _detector_options(args)
    if args.clip_model:
        given["image_encoder_options"] = {"model": args.clip_model}
    if getattr(args, "text_model", None):
        given["text_encoder_options"] = {"model": args.text_model}
    return TargetConfig(
        image_encoder=args.image_encoder,
        detector=args.detector,
        detector_options=detector_options,
        vocabulary=args.vocabulary,
        **given,
    )


def _layout_config(args: argparse.Namespace, source: str) -> LayoutConfig:
    from topofield.rooms import LayoutConfig, NamingConfig

    types = _room_types(getattr(args, "room_types", None))
    naming = NamingConfig(room_types=types) if types else NamingConfig()
    return LayoutConfig(source=source, naming=naming)


DEFAULT_STORE = "store"


def _store_root(args: argparse.Namespace) -> Path:
    """The store folder of ``--store`` / ``$TOPOFIELD_STORE_PATH`` / ``./store``; a file there
    is an error (before any work)."""
    import os

    root = Path(args.store or os.environ.get("TOPOFIELD_STORE_PATH", DEFAULT_STORE))
    if root.exists() and not root.is_dir():
        raise InputError(f"store {root} is a file, not a folder of scenes (--store)")
    return root


def _store(args: argparse.Namespace, create: bool = False) -> SceneStore:
    """The scene store. Only a command that writes a scene (``create``: build) makes the
    folder; the others refuse a store that is not there, so a mistyped path says so instead of
    leaving an empty store behind."""
    from topofield.store import SceneStore

    root = _store_root(args)
    if not create and not root.is_dir():
        raise InputError(
            f"store {root} does not exist (--store, $TOPOFIELD_STORE_PATH; "
            "`topofield build` makes one)"
        )
    try:
        return SceneStore(root)
    except OSError as exc:
        raise InputError(f"store {root} cannot be used: {exc.strerror or exc}") from exc

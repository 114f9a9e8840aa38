"""The service as a ROS 2 node on rmw_zenoh: a robot running ``rmw_zenoh_cpp`` on the same
zenoh network sees the node, its topics and services, with no bridge in between.

Per scene (``<ns>`` = ``ros2_namespace``, ``<scene>`` = the scene id as a ROS name token)::

    <ns>/<scene>/occupancy            nav_msgs/msg/OccupancyGrid      out, transient local
    <ns>/<scene>/floor<k>/occupancy   nav_msgs/msg/OccupancyGrid      out, transient local (k: each
                                      storey of a building, 0 the lowest; Nav2's map per floor)
    <ns>/<scene>/floor<k>/get_map     nav_msgs/srv/GetMap             service (a building's storey)
    <ns>/<scene>/topomap_markers      visualization_msgs/msg/MarkerArray  out, transient local
    <ns>/<scene>/topomap              std_msgs/msg/String (our JSON)  out, transient local
    <ns>/<scene>/robot/<r>/pose       geometry_msgs/msg/PoseStamped   in
    <ns>/<scene>/robot/<r>/odom       nav_msgs/msg/Odometry           in
    <ns>/<scene>/robot/<r>/region     std_msgs/msg/String (RobotRegion JSON)  out, per pose
    <ns>/<scene>/get_map              nav_msgs/srv/GetMap             service
    <ns>/<scene>/plan                 nav_msgs/srv/GetPlan            service
    <ns>/<scene>/plan_to_text         topofield_msgs/srv/PlanToText   service

Layout per rmw_zenoh ``docs/design.md`` (see :mod:`.rmw`): every entity has its liveliness
token; publications and replies carry the attachment; services are complete queryables.
Transient local is what the design document says rmw_zenoh does: an advanced publisher with a
cache (depth 1, publisher detection, sporadic heartbeats), which a late-joining advanced
subscriber with ``detect_late_publishers`` queries.

Access (:mod:`topofield_service.zenoh_auth`): with an API token or zenoh authentication,
the session's access control drops every put from a peer without credentials before it reaches
a callback here: poses and odometry (their answers reach the dashboards' event streams), live
frames (map update jobs, live scenes' training), ``/tf`` and ``/tf_static`` (they pose the
frames). Services (``get_map``, ``plan``) are queries and stay open to every peer unless
``protect_reads``.

Live frames (``ros2_frames``): each robot's ``color`` / ``depth`` / ``camera_info`` /
``instances`` / ``instance_labels`` under ``<ns>/*/robot/*/`` (one wildcard subscriber each,
so that a scene with no bundle yet hears them too), posed from ``/tf``. Frames of a live
scene (``POST /v1/scenes`` with ``live``) feed its training as ``POST .../frames`` does,
those of a built scene go into a map update job; with ``ros2_live_start`` the first frames
of a scene id the service does not know start a live scene of that id (``ros2_live``; at most
``max_live_scenes``). A live scene is finished over HTTP (``POST .../finish``): a ROS 2
service is a query, which every peer may make, and finishing writes the scene.

Lifecycle, scenes following the registry, robot admission (at most ``MAX_ROBOTS`` per scene)
and pose coalescing are :class:`~topofield_service.endpoints.SceneEndpoints`' (shared with the
zenoh bridge); this module declares what a scene is on ROS 2.

Poses: each message's frame id must be the fixed frame (``ros2_frame_id``); a pose in another
frame, with a non-finite position, undecodable CDR or of another type on a robot's key is
refused and logged once per cause (then only counted in :attr:`Ros2Bridge.refusals`). Poses
of one robot are coalesced (the newest wins, a burst never queues), zenoh's callback threads
only store the bytes.
"""

from __future__ import annotations

import itertools
import logging
import math
import re
import struct
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import zenoh
import zenoh.ext

from topofield.errors import PlanningError
from topofield.scan.frame import Frame
from topofield.scene import Scene
from topofield_client.models import PlanRequest, RobotPose
from topofield_service import operations as ops
from topofield_service.endpoints import SceneEndpoints, undeclare_quietly
from topofield_service.problems import problem_for
from topofield_service.registry import SceneEvent, SceneRegistry, ServiceStore
from topofield_service.ros2 import convert
from topofield_service.ros2.rmw import (
    LATCHED,
    SENSOR,
    Attachment,
    EntityKind,
    QoS,
    entity_token,
    gid_of,
    node_token,
    topic_key,
)
from topofield_service.ros2.types import (
    PLAN_TO_TEXT,
    dds_type_name,
    deserialize,
    make,
    serialize,
    type_hash,
)
from topofield_service.settings import Settings

__all__ = ["Ros2Bridge", "ros_name"]

log = logging.getLogger(__name__)

OCCUPANCY = "nav_msgs/msg/OccupancyGrid"
MARKERS = "visualization_msgs/msg/MarkerArray"
STRING = "std_msgs/msg/String"
POSE = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
GET_MAP = "nav_msgs/srv/GetMap"
GET_PLAN = "nav_msgs/srv/GetPlan"
POSE_INPUTS = {"pose": POSE, "odom": ODOMETRY}
"""Robot topic -> the message type it takes."""
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
CAMERA_INPUTS = {
    "color": (IMAGE, COMPRESSED),
    "depth": (IMAGE, COMPRESSED),
    "camera_info": (CAMERA_INFO,),
    "instances": (IMAGE,),
    "instance_labels": (STRING,),
}
"""Robot topic -> the message types it takes (live frames, ``ros2_frames``): ``instances``
(optional) an instance id per depth pixel (16UC1 / mono16 / 32SC1, 0 = none) at the depth
image's stamp, ``instance_labels`` a String of JSON ``{"<id>": "<label>"}`` (what the
``annotations`` detector needs; an open-vocabulary detector does without)."""
PAIR_TOLERANCE_NS = 50_000_000
"""Most a colour and a depth image of one frame may be apart (their header stamps)."""
PAIR_WAIT_S = 1.0
"""Longest a depth image that is due waits for its colour image (within
:data:`PAIR_TOLERANCE_NS`), its instance mask (when the robot sends masks) and its transform at
its stamp: zenoh hands messages of different keys to different threads, so a large colour image
published before a depth image may arrive after it. Past the wait the frame goes (or is
refused) with what is there."""
RECENT_IMAGES = 8
"""Colour images and masks kept per robot (by stamp) for the depth images to pick theirs."""
MAX_QUEUED_FRAMES = 8
"""Due depth images that wait per robot while the node takes the ones before (beyond, the
oldest is dropped and counted): a busy machine queues frames instead of losing them."""
MAX_IMAGE_BYTES = 32 * 1024 * 1024
TF_HORIZON_NS = 30 * 1_000_000_000
"""Moving transforms kept this long (by stamp) behind the newest."""
MAX_POSE_BYTES = 64 * 1024
MAX_ROBOTS = 256
"""Robots per scene the node follows (each has a region publisher); poses of more are refused."""
MAX_CAUSES_LOGGED = 256
"""Distinct refusal causes logged; beyond that they are only counted."""

_NOT_NAME = re.compile(r"[^A-Za-z0-9_]")


def ros_name(text: str) -> str:
    """A scene id as a ROS name token (``[A-Za-z0-9_]``, not starting with a digit)."""
    name = _NOT_NAME.sub("_", text)
    return f"s_{name}" if not name or name[0].isdigit() else name


@dataclass
class _Publisher:
    """A zenoh publisher with its liveliness token, GID and sequence numbers."""

    publisher: Any
    token: Any
    ros_type: str
    gid: bytes
    seq: itertools.count[int] = field(default_factory=lambda: itertools.count(1))
    lock: threading.Lock = field(default_factory=threading.Lock)

    def put(self, msg: Any) -> None:
        data = serialize(msg, self.ros_type)
        with self.lock:
            att = Attachment.now(next(self.seq), self.gid).to_bytes()
            self.publisher.put(data, attachment=att)

    def undeclare(self) -> None:
        for e in (self.token, self.publisher):
            undeclare_quietly(e)


@dataclass
class _SceneEntities:
    name: str
    publishers: dict[str, _Publisher] = field(default_factory=dict)
    others: list[Any] = field(default_factory=list)
    """Subscribers, queryables, liveliness tokens."""
    robots: dict[str, dict[str, Any]] = field(default_factory=dict)
    """robot -> its region publisher and subscription tokens."""
    storeys: dict[int, tuple[_Publisher, list[Any]]] = field(default_factory=dict)
    """storey -> its ``floor<k>/occupancy`` publisher and ``floor<k>/get_map`` service (its
    queryable and token), declared once a scene of several storeys is published."""


class Ros2Bridge(SceneEndpoints[_SceneEntities, tuple[str, bytes]]):
    """The ROS 2 node of one service process."""

    def __init__(
        self,
        settings: Settings,
        store: ServiceStore,
        registry: SceneRegistry,
        executor: ThreadPoolExecutor,
        session: zenoh.Session | None = None,
        submit_frames: Callable[[str, list[Frame], dict[int, str]], Any] | None = None,
        live_ids: Callable[[], list[str]] | None = None,
        start_live: Callable[[str], Any] | None = None,
    ) -> None:
        super().__init__(settings, store, registry, executor, session, max_robots=MAX_ROBOTS)
        self.submit_frames = submit_frames
        """Hands live frames on: a live scene's training, or a map update (the service's frames
        job); None: no live frames."""
        self.live_ids = live_ids
        """The ids of the service's live scenes (those without a bundle yet too)."""
        self.start_live = start_live
        """Starts a live scene of an id the service does not know (raises when it cannot);
        None: frames of unknown scenes are refused (``ros2_live_start`` off)."""
        self._start_lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        """Notified when a camera message or a transform arrives (a due depth image waits)."""
        self.domain = settings.ros2_domain_id
        self.namespace = settings.ros2_namespace
        self.node_name = settings.ros2_node_name
        self.frame_id = settings.ros2_frame_id
        self._ids = itertools.count(1)
        self._node_token: Any = None
        self._global: list[Any] = []
        """Entities of no scene: the ``/tf`` and ``/tf_static`` subscribers and their tokens."""
        self._camera: dict[tuple[str, str], dict[str, Any]] = {}
        """(scene, robot) -> the newest raw colour / depth / camera info and when a frame was
        last taken."""
        self._frames: dict[str, list[Frame]] = {}
        self._labels: dict[str, dict[int, str]] = {}
        self._tf: Any = None
        self._tf_newest = 0
        self._tf_count = 0
        self.frames_taken = 0
        """Live frames turned into Frames so far."""
        self.refusals: Counter[str] = Counter()
        """Refused inputs per cause (the first of each cause is logged)."""
        self.published: Counter[str] = Counter()
        """Scene publications (occupancy + markers + map) so far, per scene id."""
        self.answered = 0
        """Region answers published."""
        self._count_lock = threading.Lock()
        self.zid = ""

    # --- names -------------------------------------------------------------------------------
    def fq_name(self, scene_id: str, *parts: str) -> str:
        """``<ns>/<scene>/<parts>``: the fully qualified ROS name of a scene's topic."""
        ns = self.namespace.rstrip("/")
        return "/".join([ns, ros_name(scene_id), *parts])

    def key(self, fq_name: str, ros_type: str) -> str:
        return topic_key(self.domain, fq_name, dds_type_name(ros_type), type_hash(ros_type))

    def _token(self, kind: EntityKind, fq_name: str, ros_type: str, qos: QoS) -> str:
        return entity_token(
            self.domain,
            self.zid,
            0,
            next(self._ids),
            kind,
            self.namespace,
            self.node_name,
            fq_name,
            dds_type_name(ros_type),
            type_hash(ros_type),
            qos,
        )

    # --- lifecycle (SceneEndpoints) ----------------------------------------------------------
    def _opened(self, session: zenoh.Session) -> None:
        """Announce the node; with live frames, follow ``/tf`` and ``/tf_static``."""
        self.zid = str(session.zid())
        token = node_token(self.domain, self.zid, 0, self.namespace, self.node_name)
        self._node_token = session.liveliness().declare_token(token)
        self._global = []
        if self.live_frames:
            from topofield.scan.formats.rosbag import TransformTree

            self._tf = TransformTree()
            for name, static in (("/tf", False), ("/tf_static", True)):
                k = self.key(name, TF)
                cb = partial(self._on_tf, static)
                if static:  # transient local publishers: query their caches
                    history = zenoh.ext.HistoryConfig(detect_late_publishers=True)
                    sub: Any = zenoh.ext.declare_advanced_subscriber(
                        session, k, cb, history=history, subscriber_detection=True
                    )
                else:
                    sub = session.declare_subscriber(k, cb)
                qos = QoS(durability=LATCHED.durability, depth=1) if static else SENSOR
                self._global += [
                    sub,
                    session.liveliness().declare_token(self._token("MS", name, TF, qos)),
                ]
            ns = self.namespace.rstrip("/")
            for topic in CAMERA_INPUTS:  # every scene's robots, known to the registry or not
                wild = topic_key(self.domain, f"{ns}/*/robot/*/{topic}", "*", "*")
                self._global.append(
                    session.declare_subscriber(wild, partial(self._on_camera, topic))
                )

    def _start_scene(self, scene_id: str) -> None:
        scene = self.registry.peek(scene_id)
        if scene is not None:
            self._pool.submit(self.publish_scene, scene)

    def _started(self) -> None:
        log.info(
            "ROS 2 node %s/%s on domain %d (rmw_zenoh layout), session %s, %d scenes",
            self.namespace.rstrip("/"),
            self.node_name,
            self.domain,
            self.zid,
            len(self._scenes),
        )

    @property
    def live_frames(self) -> bool:
        """Whether robots' camera topics feed map updates (``ros2_frames`` and a job queue)."""
        return bool(self.settings.ros2_frames) and self.submit_frames is not None

    def _closing(self) -> None:
        for e in self._global:
            undeclare_quietly(e)
        if self._node_token is not None:
            undeclare_quietly(self._node_token)
            self._node_token = None

    # --- scenes ------------------------------------------------------------------------------
    def _publisher(self, fq_name: str, ros_type: str, qos: QoS) -> _Publisher:
        assert self.session is not None
        token = self._token("MP", fq_name, ros_type, qos)
        k = self.key(fq_name, ros_type)
        if qos.durability == LATCHED.durability:
            pub: Any = zenoh.ext.declare_advanced_publisher(
                self.session,
                k,
                cache=zenoh.ext.CacheConfig(max_samples=qos.depth),
                publisher_detection=True,
                # heartbeat=None is the default (the stubs want it named)
                sample_miss_detection=zenoh.ext.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=0.5
                ),
            )
        else:
            pub = self.session.declare_publisher(k)
        return _Publisher(
            pub, self.session.liveliness().declare_token(token), ros_type, gid_of(token)
        )

    def _declare_scene(self, scene_id: str) -> _SceneEntities:
        """A scene's publishers, pose subscribers and services."""
        assert self.session is not None
        ents = _SceneEntities(ros_name(scene_id))
        for topic, ros_type in (
            ("occupancy", OCCUPANCY),
            ("topomap_markers", MARKERS),
            ("topomap", STRING),
        ):
            ents.publishers[topic] = self._publisher(
                self.fq_name(scene_id, topic), ros_type, LATCHED
            )
        for topic in POSE_INPUTS:
            # any type on the robot's key, so that a wrong one is refused and logged
            wild = topic_key(self.domain, self.fq_name(scene_id, "robot", "*", topic), "*", "*")
            ents.others.append(
                self.session.declare_subscriber(wild, partial(self._on_pose, scene_id, topic))
            )
        for name, srv, handler in (
            ("get_map", GET_MAP, self._get_map),
            ("plan", GET_PLAN, self._get_plan),
            ("plan_to_text", PLAN_TO_TEXT, self._plan_to_text),
        ):
            ents.others += self._declare_service(
                scene_id, self.fq_name(scene_id, name), srv, handler
            )
        return ents

    def _undeclare_scene(self, ents: _SceneEntities) -> None:
        for p in ents.publishers.values():
            p.undeclare()
        for robot in ents.robots.values():
            robot["region"].undeclare()
            for t in robot["tokens"]:
                undeclare_quietly(t)
        for e in ents.others:
            undeclare_quietly(e)
        for pub, others in ents.storeys.values():
            pub.undeclare()
            for e in others:
                undeclare_quietly(e)

    def _declare_service(self, scene_id: str, fq: str, srv: str, handler: Any) -> list[Any]:
        """A service's complete queryable and its liveliness token."""
        assert self.session is not None
        return [
            self.session.declare_queryable(
                self.key(fq, srv), partial(self._on_request, scene_id, srv, handler), complete=True
            ),
            self.session.liveliness().declare_token(self._token("SS", fq, srv, SENSOR)),
        ]

    def _sync_storeys(self, scene: Scene, ents: _SceneEntities) -> None:
        """Per storey of a building, ``<ns>/<scene>/floor<k>/occupancy`` (latched) and
        ``.../floor<k>/get_map``: one map per floor, Nav2's multi-floor practice (a map server
        per floor, the floor in the topic's name); every grid in the one fixed frame (REP 105),
        its origin at the storey's floor height. Storeys a rebuilt scene no longer has are
        undeclared."""
        count = scene.floor_count if scene.occupancy is not None else 0
        wanted = set(range(count)) if count > 1 else set()
        with self._lock:
            if self._scenes.get(scene.scene_id) is not ents:
                return  # undeclared meanwhile (it undeclares what it holds)
            for k in sorted(set(ents.storeys) - wanted):
                pub, others = ents.storeys.pop(k)
                pub.undeclare()
                for e in others:
                    undeclare_quietly(e)
            for k in sorted(wanted - set(ents.storeys)):
                topic = self.fq_name(scene.scene_id, f"floor{k}", "occupancy")
                pub = self._publisher(topic, OCCUPANCY, LATCHED)
                fq = self.fq_name(scene.scene_id, f"floor{k}", "get_map")
                others = self._declare_service(
                    scene.scene_id, fq, GET_MAP, partial(self._get_floor_map, k)
                )
                ents.storeys[k] = (pub, others)

    def _storey_grid(self, scene: Scene, floor: int, stamp: float) -> Any:
        floors = scene.floors
        z = floors.floors[floor].floor_z if floors is not None else 0.0
        return convert.occupancy_grid(scene.occupancy_of(floor), self.frame_id, stamp, z=z)

    def _scene_event(self, event: SceneEvent, scene: Scene | None) -> None:
        if event in ("changed", "loaded") and scene is not None:
            self._pool.submit(self.publish_scene, scene)

    def publish_scene(self, scene: Scene) -> None:
        """Put the scene's occupancy grid, markers and map JSON (each latched: late joiners
        get them from the publisher's cache)."""
        with self._lock:
            ents = self._scenes.get(scene.scene_id)
        if ents is None or not self.is_open:
            return
        try:
            now = time.time()
            if scene.occupancy is not None:
                ents.publishers["occupancy"].put(
                    convert.occupancy_grid(scene.occupancy, self.frame_id, now)
                )
            self._sync_storeys(scene, ents)
            for k, (pub, _) in sorted(ents.storeys.items()):
                pub.put(self._storey_grid(scene, k, now))
            if scene.topomap is not None:
                with scene.lock:
                    markers = convert.marker_array(scene.topomap, self.frame_id, now)
                ents.publishers["topomap_markers"].put(markers)
                ents.publishers["topomap"].put(convert.string(ops.topomap_bytes(scene).decode()))
            with self._count_lock:
                self.published[scene.scene_id] += 1
        except Exception:
            log.exception("publishing scene %s on ROS 2 failed", scene.scene_id)

    # --- refusals ----------------------------------------------------------------------------
    def refuse(self, cause: str) -> None:
        """Count a refused input; log its cause the first time."""
        with self._count_lock:
            self.refusals[cause] += 1
            first = self.refusals[cause] == 1 and len(self.refusals) <= MAX_CAUSES_LOGGED
        if first:
            log.warning(
                "ROS 2 input refused: %s (further refusals of this cause are counted)", cause
            )

    # --- robot poses -------------------------------------------------------------------------
    def _on_pose(self, scene_id: str, topic: str, sample: zenoh.Sample) -> None:
        """zenoh thread: check the key's type, keep the newest pose per robot."""
        try:
            parts = str(sample.key_expr).split("/")
            robot, dds, thash = parts[-4], parts[-2], parts[-1]
            want = POSE_INPUTS[topic]
            if dds != dds_type_name(want) or thash != type_hash(want):
                self.refuse(f"{scene_id}/{robot}/{topic}: type {dds} ({thash[:15]}...), not {want}")
                return
            self._keep_pose(scene_id, robot, (topic, sample.payload.to_bytes()))
        except Exception:
            log.exception("pose on %s dropped", sample.key_expr)

    def _robot(self, scene_id: str, robot: str) -> _Publisher | None:
        """The robot's region publisher, declared with its subscription tokens on first use."""
        with self._lock:
            ents = self._scenes.get(scene_id)
            if ents is None:
                return None
            entry = ents.robots.get(robot)
            if entry is None:
                assert self.session is not None
                region = self._publisher(
                    self.fq_name(scene_id, "robot", robot, "region"), STRING, SENSOR
                )
                tokens = [
                    self.session.liveliness().declare_token(
                        self._token(
                            "MS", self.fq_name(scene_id, "robot", robot, t), ros_type, SENSOR
                        )
                    )
                    for t, ros_type in self._robot_inputs()
                ]
                entry = ents.robots[robot] = {"region": region, "tokens": tokens}
            return entry["region"]  # type: ignore[no-any-return]

    def _robot_inputs(self) -> list[tuple[str, str]]:
        inputs = list(POSE_INPUTS.items())
        if self.live_frames:
            inputs += [(t, types[0]) for t, types in CAMERA_INPUTS.items()]
        return inputs

    # --- live frames -------------------------------------------------------------------------
    def _on_tf(self, static: bool, sample: zenoh.Sample) -> None:
        """zenoh thread: add the transforms of a TFMessage to the tree (small, quick)."""
        try:
            msg = deserialize(sample.payload.to_bytes(), TF)
        except Exception as exc:
            self.refuse(
                f"{'/tf_static' if static else '/tf'}: undecodable CDR ({type(exc).__name__})"
            )
            return
        import numpy as np

        with self._lock:
            for t in msg.transforms:
                tt, rr = t.transform.translation, t.transform.rotation
                stamp = int(t.header.stamp.sec) * 1_000_000_000 + int(t.header.stamp.nanosec)
                values = [tt.x, tt.y, tt.z, rr.x, rr.y, rr.z, rr.w]
                if not all(math.isfinite(v) for v in values) or not any(values[3:]):
                    self.refuse(
                        f"/tf: a non-finite or zero transform {t.header.frame_id}->{t.child_frame_id}"
                    )
                    continue
                self._tf.add(
                    str(t.header.frame_id), str(t.child_frame_id), stamp,
                    np.array(values[:3]), np.array(values[3:]), static,
                )  # fmt: skip
                self._tf_newest = max(self._tf_newest, stamp)
            self._tf_count += 1
            if self._tf_count % 1000 == 0:  # a live buffer: keep the last TF_HORIZON_NS
                self._tf.prune(self._tf_newest - TF_HORIZON_NS)
            self._arrived.notify_all()

    def scene_of(self, name: str) -> str | None:
        """The scene whose topics are under the ROS name token ``name`` (a scene of the
        registry's, or a live one without a bundle yet); None when none is, or when several
        scene ids share the name (``a-b`` and ``a_b``: refused as ambiguous)."""
        with self._lock:
            ids = {sid for sid, ents in self._scenes.items() if ents.name == name}
        if self.live_ids is not None:
            ids.update(sid for sid in self.live_ids() if ros_name(sid) == name)
        if name in ids:
            return name
        return next(iter(ids)) if len(ids) == 1 else None

    def _on_camera(self, topic: str, sample: zenoh.Sample) -> None:
        """zenoh thread: keep a robot's recent colour images and masks and its newest camera
        info; a depth image at least ``ros2_frame_period_s`` after the last one taken waits
        for a worker to make it a frame (at most :data:`MAX_QUEUED_FRAMES` wait)."""
        try:
            parts = str(sample.key_expr).split("/")
            name, robot, dds, thash = parts[-6], parts[-4], parts[-2], parts[-1]
            scene_id = self.scene_of(name)
            if scene_id is None:
                if self.start_live is None:
                    self.refuse(f"{name}/{robot}/{topic}: no scene {name} (ros2_live_start is off)")
                    return
                scene_id = name  # a live scene of this id is started by its first frame
            ros_type = next(
                (
                    t
                    for t in CAMERA_INPUTS[topic]
                    if dds == dds_type_name(t) and thash == type_hash(t)
                ),
                None,
            )
            if ros_type is None:
                want = " or ".join(CAMERA_INPUTS[topic])
                self.refuse(f"{scene_id}/{robot}/{topic}: type {dds} ({thash[:15]}...), not {want}")
                return
            raw = sample.payload.to_bytes()
            if len(raw) > MAX_IMAGE_BYTES:
                self.refuse(
                    f"{scene_id}/{robot}/{topic}: a message larger than {MAX_IMAGE_BYTES} bytes"
                )
                return
            slot = (scene_id, robot)
            now = time.monotonic()
            with self._lock:
                if not self._admit(scene_id, robot):
                    return
                cam = self._camera.setdefault(slot, _new_camera())
                if topic == "instance_labels":
                    cam["labels"] = self._parse_labels(f"{scene_id}/{robot}/{topic}", raw)
                    return
                if topic in ("color", "instances"):  # kept by stamp, the depth images pick theirs
                    cam["colors" if topic == "color" else "masks"].append((raw, ros_type))
                elif topic == "camera_info":
                    cam[topic] = (raw, ros_type)
                self._arrived.notify_all()
                if topic != "depth" or not self._due(cam, raw, now):
                    return
                if len(cam["depths"]) >= MAX_QUEUED_FRAMES:
                    cam["depths"].popleft()
                    self.refuse(
                        f"{scene_id}/{robot}: a frame dropped, {MAX_QUEUED_FRAMES} wait already"
                    )
                cam["depths"].append((raw, ros_type))
                if cam["busy"]:
                    return
                cam["busy"] = True
            self._pool.submit(self._take_frames, slot)
        except Exception:
            log.exception("camera message on %s dropped", sample.key_expr)

    def _due(self, cam: dict[str, Any], raw: bytes, now: float) -> bool:
        """Whether a depth image starts a frame (``ros2_frame_period_s`` after the last one),
        by its header stamp: zenoh may hand over several frames at once when the machine is
        busy, and arrival times would then drop all but the first; a stamp that goes back (a
        replay restarted) starts anew. By arrival time when the stamp is unreadable. Noted as
        taken when due (call with the lock held)."""
        period = self.settings.ros2_frame_period_s
        header = _header(raw)
        if header is None:
            if now - cam["taken"] < period:
                return False
        else:
            last = cam.get("taken_stamp")
            stamp = header[0]
            if last is not None and 0 <= stamp - last < period * 1e9:
                return False
            cam["taken_stamp"] = stamp
        cam["taken"] = now
        return True

    def _take_frames(self, slot: tuple[str, str]) -> None:
        """Worker: take the robot's waiting depth images one after another, oldest first."""
        try:
            while True:
                with self._lock:
                    cam = self._camera.get(slot)
                    if cam is None or not cam["depths"]:
                        if cam is not None:
                            cam["busy"] = False
                        return
                    depth = cam["depths"].popleft()
                self._take_frame(slot, depth)
        except BaseException:
            with self._lock:
                if slot in self._camera:
                    self._camera[slot]["busy"] = False
            raise

    def _take_frame(self, slot: tuple[str, str], depth_msg: tuple[bytes, str]) -> None:
        scene_id, robot = slot
        where = f"{scene_id}/{robot}"
        try:
            with self._arrived:  # (the lock) until the depth image's companions are in
                self._arrived.wait_for(
                    lambda: self._paired(slot, depth_msg[0]), timeout=PAIR_WAIT_S
                )
                cam = self._companions(slot, depth_msg)
            if "camera_info" not in cam:
                self.refuse(f"{where}: images without a camera_info")
                return
            if "color" not in cam:
                self.refuse(f"{where}: a depth image without a colour image")
                return
            try:
                color = deserialize(*cam["color"])
                depth = deserialize(*cam["depth"])
                info = deserialize(*cam["camera_info"])
            except Exception as exc:
                self.refuse(f"{where}: undecodable CDR image or camera info ({type(exc).__name__})")
                return
            frame = self._frame(where, color, cam["color"][1], depth, cam["depth"][1], info)
            if frame is None:
                return
            if "instances" in cam:
                frame = self._with_instances(where, frame, depth, cam)
                if frame is None:
                    return
            if not self._scene_started(scene_id, where):
                return
            self._robot(scene_id, robot)  # its subscription tokens
            # a live scene takes each frame now (its trainer gathers what came each round);
            # a built scene's frames are gathered into update jobs of ros2_frames_per_update
            live = self.live_ids is not None and scene_id in self.live_ids()
            with self._lock:
                batch = self._frames.setdefault(scene_id, [])
                batch.append(frame)
                self.frames_taken += 1
                labels = self._labels.setdefault(scene_id, {})
                labels.update(cam.get("labels", {}))
                if len(batch) < self.settings.ros2_frames_per_update and not live:
                    return
                self._frames[scene_id] = []
                labels = dict(labels)
            assert self.submit_frames is not None
            try:
                self.submit_frames(scene_id, batch, labels)
            except Exception as exc:
                p = problem_for(exc, where)
                self.refuse(f"{where}: live frames not queued: {p.title}")
        except Exception:
            log.exception("live frame of %s failed", where)

    def _companions(self, slot: tuple[str, str], depth_msg: tuple[bytes, str]) -> dict[str, Any]:
        """What a frame is made of (call with the lock held): the depth image, the colour image
        nearest its stamp, the mask of its stamp (if any), the newest camera info, the labels."""
        cam = self._camera.get(slot, {})
        out: dict[str, Any] = {"depth": depth_msg, "labels": dict(cam.get("labels", {}))}
        if "camera_info" in cam:
            out["camera_info"] = cam["camera_info"]
        stamp = _header(depth_msg[0])
        if stamp is None:  # undecodable: refused by the take
            if cam.get("colors"):
                out["color"] = cam["colors"][-1]
            return out
        colors = [(abs(h[0] - stamp[0]), m) for m in cam.get("colors", ()) if (h := _header(m[0]))]
        if colors:
            out["color"] = min(colors, key=lambda c: c[0])[1]
        elif cam.get("colors"):
            out["color"] = cam["colors"][-1]
        for m in cam.get("masks", ()):
            h = _header(m[0])
            if h is not None and h[0] == stamp[0]:
                out["instances"] = m
        return out

    def _paired(self, slot: tuple[str, str], depth_raw: bytes) -> bool:
        """Whether a depth image has its colour image (within :data:`PAIR_TOLERANCE_NS`),
        camera info, instance mask (when the robot sends masks or has named its instances: a
        burst's first depth images may come before any mask) and transform (call with the
        lock held)."""
        cam = self._camera.get(slot, {})
        if not cam.get("colors") or "camera_info" not in cam:
            return False
        depth = _header(depth_raw)
        if depth is None:
            return True  # undecodable: refused by the take
        stamps = [h[0] for m in cam["colors"] if (h := _header(m[0])) is not None]
        if not any(abs(depth[0] - t) <= PAIR_TOLERANCE_NS for t in stamps):
            return False
        if cam["masks"] or cam.get("labels"):  # a robot that names instances sends masks
            masks = {h[0] for m in cam["masks"] if (h := _header(m[0])) is not None}
            if depth[0] not in masks:
                return False
        camera_frame = depth[1].lstrip("/")
        return (
            self._tf is None or self._tf.lookup(self.frame_id, camera_frame, depth[0]) is not None
        )

    def _scene_started(self, scene_id: str, where: str) -> bool:
        """Whether frames of ``scene_id`` have a scene to go to: it is known, or a live scene of
        that id was started now (``ros2_live_start``); refused (logged) when it cannot be."""
        with self._start_lock:  # one start per id, however many robots send at once
            if self.scene_of(ros_name(scene_id)) is not None:
                return True
            if self.start_live is None:
                self.refuse(f"{where}: no scene {scene_id}")
                return False
            try:
                self.start_live(scene_id)
            except Exception as exc:
                p = problem_for(exc, where)
                self.refuse(f"{where}: no live scene started: {p.title}: {p.detail or ''}")
                return False
        return True

    def _parse_labels(self, where: str, raw: bytes) -> dict[int, str]:
        import json

        try:
            doc = json.loads(deserialize(raw, STRING).data)
            labels = {int(k): str(v) for k, v in doc.items() if str(v).strip()}
        except Exception as exc:
            self.refuse(f"{where}: not a String of JSON {{id: label}} ({type(exc).__name__})")
            return {}
        return {k: v for k, v in labels.items() if k > 0}

    def _with_instances(
        self, where: str, frame: Frame, depth: Any, cam: dict[str, Any]
    ) -> Frame | None:
        import dataclasses

        import numpy as np

        try:
            msg = deserialize(*cam["instances"])
        except Exception as exc:
            self.refuse(f"{where}/instances: undecodable CDR ({type(exc).__name__})")
            return None
        dtypes = {"16UC1": "<u2", "mono16": "<u2", "32SC1": "<i4"}
        enc = str(msg.encoding)
        h, w = int(msg.height), int(msg.width)
        stamp = (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))
        if stamp != (int(depth.header.stamp.sec), int(depth.header.stamp.nanosec)):
            return frame  # the mask of another image: the frame goes without one
        if (
            enc not in dtypes
            or (h, w) != frame.depth.shape
            or int(msg.step) != w * (4 if enc == "32SC1" else 2)
        ):
            self.refuse(
                f"{where}/instances: need {frame.depth.shape[1]}x{frame.depth.shape[0]} 16UC1 / mono16 / 32SC1, got {enc} {w}x{h}"
            )
            return None
        data = np.frombuffer(bytes(np.asarray(msg.data, dtype=np.uint8)), dtype=dtypes[enc])
        if data.size != h * w:
            self.refuse(f"{where}/instances: {data.size} pixels for {w}x{h}")
            return None
        return dataclasses.replace(frame, instances=data.reshape(h, w).astype(np.int32))

    def _frame(
        self, where: str, color: Any, color_type: str, depth: Any, depth_type: str, info: Any
    ) -> Frame | None:
        """A Frame of a colour + depth pair posed from the TF tree, or None (refused)."""
        import numpy as np

        from topofield.errors import ScanFormatError
        from topofield.scan.formats.rosbag import BODY_TO_OPTICAL, camera_from_info, ros_frame

        def ns(header: Any) -> int:
            return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)

        if abs(ns(color.header) - ns(depth.header)) > PAIR_TOLERANCE_NS:
            self.refuse(f"{where}: colour and depth more than {PAIR_TOLERANCE_NS / 1e6:g} ms apart")
            return None
        camera_frame = str(depth.header.frame_id).lstrip("/")
        with self._lock:
            pose = self._tf.lookup(self.frame_id, camera_frame, ns(depth.header))
        if pose is None:
            self.refuse(
                f"{where}: no transform {self.frame_id} -> {camera_frame!r} at the image's stamp"
            )
            return None
        if "optical" not in camera_frame.lower():
            pose = pose @ BODY_TO_OPTICAL
        try:
            return ros_frame(
                0,
                color,
                color_type,
                depth,
                depth_type,
                lambda w, h: camera_from_info(info, w, h, where),
                np.asarray(pose, dtype=np.float64),
                self.settings.ros2_depth_scale,
                where,
            )
        except (ScanFormatError, ValueError) as exc:
            self.refuse(f"{where}: {exc}")
            return None

    def _answer_pose(self, scene_id: str, robot: str, message: tuple[str, bytes]) -> None:
        """Answer a robot's newest pose or odometry (``(topic, CDR bytes)``) on its ``region``
        topic; refuse it for a stated cause."""
        topic, raw = message
        where = f"{scene_id}/{robot}/{topic}"
        if len(raw) > MAX_POSE_BYTES:
            self.refuse(f"{where}: a pose message larger than {MAX_POSE_BYTES} bytes")
            return
        try:
            pose = convert.read_pose(deserialize(raw, POSE_INPUTS[topic]))
        except Exception as exc:
            self.refuse(f"{where}: undecodable CDR for {POSE_INPUTS[topic]} ({type(exc).__name__})")
            return
        if pose.frame_id != self.frame_id:
            self.refuse(
                f"{where}: frame {pose.frame_id!r} is not the fixed frame {self.frame_id!r}"
            )
            return
        if not all(math.isfinite(v) for v in pose.position):
            self.refuse(f"{where}: a non-finite position")
            return
        region = self._robot(scene_id, robot)
        if region is None:
            return
        try:
            answer = ops.robot_region(
                self.registry.get(scene_id),
                robot,
                RobotPose(position=list(pose.position), stamp=pose.stamp),
            )
        except Exception as exc:
            p = problem_for(exc, self.fq_name(scene_id, "robot", robot, topic))
            self.refuse(f"{where}: {p.title}")
            return
        if self.is_open:
            region.put(convert.string(answer.model_dump_json()))
            with self._count_lock:
                self.answered += 1

    # --- services ----------------------------------------------------------------------------
    def _on_request(
        self, scene_id: str, srv: str, handler: Callable[[Scene, Any], Any], query: zenoh.Query
    ) -> None:
        """zenoh thread: hand the request to the pool."""
        try:
            self._pool.submit(self._serve, scene_id, srv, handler, query)
        except RuntimeError:  # shutting down
            _reply_err(query, "shutting down")

    def _serve(
        self, scene_id: str, srv: str, handler: Callable[[Scene, Any], Any], query: zenoh.Query
    ) -> None:
        where = f"{scene_id}/{srv}"
        try:
            with query:
                try:
                    att = Attachment.parse(query.attachment.to_bytes() if query.attachment else b"")
                except ValueError as exc:
                    self.refuse(f"{where}: request without an rmw_zenoh attachment ({exc})")
                    _reply_err(query, f"request without an rmw_zenoh attachment: {exc}")
                    return
                raw = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    # GetMap's request is empty (rosidl's one dummy byte, or none at all)
                    req = None if srv == GET_MAP else deserialize(raw, f"{srv}_Request")
                except Exception as exc:
                    self.refuse(f"{where}: undecodable CDR request ({type(exc).__name__})")
                    _reply_err(query, f"undecodable CDR for {srv}_Request")
                    return
                try:
                    resp = handler(self.registry.get(scene_id), req)
                except _Refused as exc:
                    self.refuse(f"{where}: {exc}")
                    _reply_err(query, str(exc))
                    return
                except Exception as exc:
                    p = problem_for(exc, where)
                    self.refuse(f"{where}: {p.title}")
                    _reply_err(query, p.detail or p.title)
                    return
                reply_att = Attachment.now(att.sequence_number, att.gid).to_bytes()
                query.reply(
                    query.key_expr, serialize(resp, f"{srv}_Response"), attachment=reply_att
                )
        except Exception:
            log.exception("ROS 2 service %s failed", where)

    def _get_map(self, scene: Scene, req: Any) -> Any:
        if scene.occupancy is None:
            raise _Refused(f"scene {scene.scene_id} has no occupancy grid")
        grid = convert.occupancy_grid(scene.occupancy, self.frame_id, time.time())
        return make(f"{GET_MAP}_Response", map=grid)

    def _get_floor_map(self, floor: int, scene: Scene, req: Any) -> Any:
        if scene.occupancy is None or not floor < scene.floor_count:
            raise _Refused(f"scene {scene.scene_id} has no storey {floor}")
        return make(f"{GET_MAP}_Response", map=self._storey_grid(scene, floor, time.time()))

    def _checked(self, pose_msg: Any, what: str) -> tuple[float, float, float]:
        pose = convert.read_pose(pose_msg)
        if pose.frame_id != self.frame_id:
            raise _Refused(
                f"{what} frame {pose.frame_id!r} is not the fixed frame {self.frame_id!r}"
            )
        if not all(math.isfinite(v) for v in pose.position):
            raise _Refused(f"{what} position is not finite")
        return pose.position

    def _route(self, scene: Scene, start: tuple[float, float, float], goal: Any) -> tuple[Any, str]:
        """(nav_msgs/Path, the PlanResult JSON or the problem JSON)."""
        now = time.time()
        try:
            result = ops.plan_route(scene, PlanRequest(start=list(start), goal=goal))
        except (PlanningError, ValueError) as exc:
            p = problem_for(exc, "plan")
            return convert.path([], self.frame_id, now), p.model_dump_json(exclude_none=True)
        points = [start, *((w.x, w.y, w.z) for w in result.waypoints)]
        return convert.path(points, self.frame_id, now), result.model_dump_json()

    def _get_plan(self, scene: Scene, req: Any) -> Any:
        start = self._checked(req.start, "start")
        goal = self._checked(req.goal, "goal")
        import numpy as np

        with scene.lock:
            _, region = scene.planner().region_at(np.asarray(goal[:2]))
        if region is None:
            path = convert.path([], self.frame_id, time.time())  # Nav2: an empty plan
        else:
            path, _ = self._route(scene, start, int(region))
            if len(path.poses):
                path.poses.append(convert.pose_stamped(*goal, self.frame_id, time.time()))
        return make(f"{GET_PLAN}_Response", plan=path)

    def _plan_to_text(self, scene: Scene, req: Any) -> Any:
        start = self._checked(req.start, "start")
        path, result = self._route(scene, start, str(req.goal))
        return make(f"{PLAN_TO_TEXT}_Response", plan=path, result=result)


def _new_camera() -> dict[str, Any]:
    """A robot's camera state: recent colour images and masks, waiting depth images, the
    newest camera info (``camera_info``) and labels (``labels``), when the last frame was due."""
    return {
        "taken": -math.inf,
        "busy": False,
        "colors": deque(maxlen=RECENT_IMAGES),
        "masks": deque(maxlen=RECENT_IMAGES),
        "depths": deque(),
    }


def _header(raw: bytes) -> tuple[int, str] | None:
    """(stamp in ns, frame id) of a CDR message that starts with a ``std_msgs/Header`` (images,
    camera infos), read without decoding the rest; None when the bytes are not one."""
    if len(raw) < 16 or raw[:2] != b"\x00\x01":
        return None
    sec, nsec, n = struct.unpack_from("<iII", raw, 4)
    if n == 0 or 16 + n > len(raw):
        return None
    try:
        frame = raw[16 : 16 + n - 1].decode()
    except UnicodeDecodeError:
        return None
    return sec * 1_000_000_000 + nsec, frame


class _Refused(Exception):
    """A request refused for a stated cause."""


def _reply_err(query: zenoh.Query, text: str) -> None:
    try:
        query.reply_err(text)
    except Exception:
        log.debug("error reply failed", exc_info=True)

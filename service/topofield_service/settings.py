"""Service settings from ``TOPOFIELD_*`` environment variables (pydantic-settings), validated at
start: an invalid setting stops the service with a message naming it.

Lists (``TOPOFIELD_ZENOH_LISTEN``, ``TOPOFIELD_ZENOH_CONNECT``, ``TOPOFIELD_PRELOAD_SCENES``)
are JSON arrays or comma-separated.

Safe by default: a service listening beyond loopback (``host`` not ``127.0.0.0/8``, ``::1`` or
``localhost``) needs an ``api_token``, else it refuses to start, unless
``TOPOFIELD_ALLOW_OPEN_MUTATIONS=true`` says that open mutating routes are wanted. The same
holds for zenoh (and the ROS 2 node on it): by default its session listens on loopback only
(``tcp/127.0.0.1:0``); a zenoh endpoint beyond loopback needs zenoh authentication
(``zenoh_users_file``: zenoh's user/password, or TLS client certificates:
``zenoh_tls_client_names``). With an ``api_token`` or zenoh authentication, zenoh's access
control is on (:mod:`topofield_service.zenoh_auth`): peers without credentials may query and
subscribe (what HTTP allows without the token), never publish poses, frames or transforms.
"""

from __future__ import annotations

import importlib.util
import ipaddress
import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from topofield_client.models import LiveSettings

__all__ = ["ROS2_LIVE_FINISH_IDLE_S", "Settings", "load_settings"]

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
_ORIGIN = re.compile(r"^https?://[A-Za-z0-9.\-\[\]:]+(:\d+)?$")
_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?|mps)$")
_B64TOKEN = re.compile(r"^[A-Za-z0-9\-._~+/]+=*$")
"""RFC 6750 section 2.1: a bearer token is a ``b64token``."""
_ZENOH_USER = re.compile(r"^[A-Za-z0-9_.@-]{1,64}$")
MIN_SECRET_CHARS = 16
MIN_DISTINCT_CHARS = 8
DEFAULT_ZENOH_LISTEN = "tcp/127.0.0.1:0"
"""A peer's listen endpoint when ``zenoh_listen`` is empty: loopback, any free port (zenoh's
own default, ``tcp/[::]:0``, is every interface)."""


def weak_secret(secret: str) -> str | None:
    """Why ``secret`` is too weak to guard anything (None: strong enough): fewer than 16
    characters, or fewer than 8 different ones (``"        "`` or ``"aaaaaaaaaaaaaaaa"``)."""
    if len(secret) < MIN_SECRET_CHARS:
        return f"it has {len(secret)} characters, fewer than {MIN_SECRET_CHARS}"
    if len(set(secret)) < MIN_DISTINCT_CHARS:
        return f"it has {len(set(secret))} different characters, fewer than {MIN_DISTINCT_CHARS}"
    return None


def read_zenoh_users(path: Path) -> dict[str, str]:
    """The ``user:password`` lines of a zenoh user/password dictionary file (the format of
    zenoh's ``transport/auth/usrpwd/dictionary_file``), checked: each user a name of 1-64
    ``[A-Za-z0-9_.@-]``, each password strong (:func:`weak_secret`), at least one user."""
    users: dict[str, str] = {}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"zenoh_users_file {path} cannot be read ({type(exc).__name__})") from None
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not _ZENOH_USER.fullmatch(user) or not password or ":" in password:
            raise ValueError(f"zenoh_users_file {path} line {n} is not 'user:password'")
        if password != password.strip() or any(c.isspace() for c in password):
            raise ValueError(f"zenoh_users_file {path} line {n}: the password has white space")
        why = weak_secret(password)
        if why:
            raise ValueError(f"zenoh_users_file {path}: the password of {user!r} is weak: {why}")
        if user in users:
            raise ValueError(f"zenoh_users_file {path}: user {user!r} is there twice")
        users[user] = password
    if not users:
        raise ValueError(f"zenoh_users_file {path} has no 'user:password' line")
    return users


def endpoint_is_local(endpoint: str) -> bool:
    """Whether a zenoh endpoint (``tcp/127.0.0.1:7447``, ``tls/localhost:7447``,
    ``unixsock-stream/path``) can only be reached from this machine."""
    proto, _, rest = endpoint.partition("/")
    if proto == "unixsock-stream":
        return True
    address = rest.split("#", 1)[0].split("?", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return _is_loopback(host)


def _is_loopback(host: str) -> bool:
    host = host.strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _split_list(value: Any) -> Any:
    if isinstance(value, str):
        text = value.strip()
        if not text:
            return []
        if text.startswith("["):
            return json.loads(text)
        return [v.strip() for v in text.split(",") if v.strip()]
    return value


ROS2_LIVE_FINISH_IDLE_S = 120.0
"""Seconds without a frame after which a live scene that ROS 2 frames started finishes (the
default ``ros2_live.finish_idle_seconds``: a ROS 2 stream has no last message)."""


class Settings(BaseSettings):
    """Everything the service is configured with."""

    model_config = SettingsConfigDict(
        env_prefix="TOPOFIELD_", extra="forbid", validate_default=True, frozen=True
    )

    store_path: Path = Path("store")
    """Directory of the scene store (created when missing)."""
    host: str = "127.0.0.1"
    """Interface to listen on (``0.0.0.0`` in containers)."""
    port: int = Field(8000, ge=0, le=65535)
    """HTTP port (0 = any free port)."""
    max_loaded_scenes: int = Field(4, ge=1, le=1024)
    """Scenes kept in memory at once (least recently used ones are unloaded)."""
    memory_budget_mb: float = Field(4096.0, gt=0)
    """Memory the loaded scenes may take together (field + index), MiB; the most recently used
    scene stays loaded even when it alone is larger."""
    max_points_per_request: int = Field(100_000, ge=1, le=10_000_000)
    """Most points one regions / objects request may carry (more: 413)."""
    max_image_bytes: int = Field(8 * 1024 * 1024, ge=1024)
    """Largest image a request may carry, bytes (decoded; more: 413)."""
    max_body_bytes: int = Field(64 * 1024 * 1024, ge=4096)
    """Largest request body, bytes (more: 413, refused before the body is read)."""
    max_upload_bytes: int = Field(4 * 1024**3, ge=4096)
    """Largest scan upload (``POST /v1/scans``), bytes; it is streamed to disk, never held in
    memory (more: 413). This route alone is exempt from ``max_body_bytes``."""
    max_unpacked_bytes: int = Field(8 * 1024**3, ge=4096)
    """Most bytes an uploaded archive may unpack to, whatever its size (a tar bomb stops
    there: 422, refused from the archive's headers before anything is written)."""
    max_unpack_ratio: float = Field(20.0, ge=1.0)
    """Most bytes an upload may unpack to per byte uploaded (an archive of ``n`` bytes may
    unpack to ``max(ratio * n, 64 MiB)``, never more than ``max_unpacked_bytes``; more: 422)."""
    max_archive_members: int = Field(100_000, ge=1)
    """Most members (files, folders, long-name and pax headers) an uploaded archive may hold
    (more: 422, counted from the headers before anything is written)."""
    max_stored_scan_bytes: int = Field(64 * 1024**3, ge=4096)
    """Quota of the store's uploaded scans (``<store>/.scans``), bytes: an upload that would
    take them past it is refused with 507 (checked before, while and after it arrives)."""
    api_token: SecretStr | None = None
    """When set, mutating routes need ``Authorization: Bearer <token>`` (RFC 6750: 401 with
    ``WWW-Authenticate: Bearer`` without it, 401 with ``error="invalid_token"`` when wrong),
    checked before the request body is read. At least 16 characters, 8 of them different,
    RFC 6750 ``b64token`` characters only (``python -c "import secrets;
    print(secrets.token_urlsafe(32))"`` makes one). With zenoh on, it also turns on zenoh's
    access control: peers without zenoh credentials may not publish there."""
    allow_open_mutations: bool = False
    """Allow listening on a non-loopback ``host`` without an ``api_token`` (anyone who reaches
    the port may then build and delete scenes; a warning is logged at start). Without it such
    a service refuses to start."""
    protect_reads: bool = False
    """Also require the token on reads and queries."""
    scan_root: Path | None = None
    """Server-side scan paths must lie inside this directory (default: the store's parent)."""
    device: str = "cpu"
    """Torch device of the fields (``cpu``, ``cuda``, ``cuda:1``)."""
    job_workers: int = Field(1, ge=1, le=32)
    """Worker threads running builds and map updates."""
    query_workers: int = Field(4, ge=1, le=256)
    """Worker threads answering zenoh queries and robot poses."""
    max_live_scenes: int = Field(2, ge=0, le=64)
    """Live scenes training at once (``POST /v1/scenes`` with ``live``; one trainer process
    each, ``live_process``); 0: none."""
    freeze_heap: bool = True
    """At start, before anything loads: import the encoders' libraries, collect, and freeze
    what is alive out of the garbage collector's full passes (``gc.freeze``,
    :mod:`topofield_service.heap`): a full collection then walks the scenes and requests only
    (~1 ms instead of 130-280 ms with the GIL held, which a query meeting one waits). Startup
    takes the libraries' import (~3 s) that the first scene would."""
    live_process: bool = True
    """Each live scene's trainer runs in a child process of its own (spawned), at
    ``live_process_nice``: its Python work (targets, snapshots) never holds the serving
    process's GIL, and the kernel gives the queries the cores first. False: a trainer
    thread in the serving process (``live_nice``)."""
    live_process_nice: int = Field(10, ge=0, le=19)
    """Niceness of each live scene's trainer process (``live_process``): 0 none."""
    live_threads: int = Field(1, ge=1, le=256)
    """torch intra-op threads of each live scene's trainer (set on its own thread: torch's
    count is OpenMP's per-thread setting, so query threads keep theirs)."""
    live_nice: int = Field(0, ge=0, le=19)
    """Niceness added to each live scene's trainer thread and its snapshot threads where
    they run in the serving process (``live_process`` off; Linux: per thread): queries get the cores first while a scene trains, where nothing else loads the
    machine (with other processes busy, the niced trainer holds the GIL while it waits behind
    them, and the queries wait too). 0: none."""
    live_train_share: float = Field(1.0, gt=0, le=1)
    """Share of its thread's time each live scene's trainer trains, at most: after a round
    of ``s`` seconds it rests ``s * (1 / share - 1)``, leaving the cores to the queries.
    1: no rest."""
    live_checkpoint_seconds: float = Field(30.0, gt=0, le=86_400)
    """A live scene's field and optimizer are checkpointed at least this often (its frames as
    they arrive): a crash loses at most this much training; the service resumes it on start."""
    max_jobs_kept: int = Field(200, ge=10)
    """Finished job records kept (oldest removed first)."""
    preload_scenes: Annotated[list[str], NoDecode] = Field(default_factory=lambda: ["*"])
    """Scenes loaded at start on a background thread, with their encoders (``/readyz`` answers
    503 until they are in). ``*`` (the default): the store's scenes, most recently updated
    first, as many as fit in ``max_loaded_scenes`` and ``memory_budget_mb``; a list of ids:
    those (in order, within the same limits); empty (``TOPOFIELD_PRELOAD_SCENES=""``): none,
    every scene loads on first use."""
    zenoh_enabled: bool = False
    """Serve queries and streams over zenoh too."""
    zenoh_mode: Literal["peer", "client"] = "peer"
    zenoh_listen: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Endpoints to listen on, e.g. ``tcp/127.0.0.1:7447``. Empty: a peer listens on
    ``tcp/127.0.0.1:0`` (loopback, any free port), a client on none. An endpoint beyond
    loopback (``tcp/0.0.0.0:7447``) needs zenoh authentication (``zenoh_users_file`` or
    ``zenoh_tls_client_names``) or ``allow_open_mutations``."""
    zenoh_connect: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Endpoints to connect to (other services, a router)."""
    zenoh_multicast: bool = False
    """Multicast scouting (finds peers on the LAN)."""
    zenoh_gossip: bool = True
    """Gossip scouting over existing links (peers find each other through a common peer)."""
    zenoh_prefix: str = Field("topofield", pattern=r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")
    """First part of every key."""
    zenoh_users_file: Path | None = None
    """zenoh user/password authentication: a file of ``user:password`` lines (zenoh's
    ``transport/auth/usrpwd/dictionary_file``; passwords as strong as ``api_token``). A peer
    that connects to the service must present one of these (``ZenohTopoFieldClient(user=...,
    password=...)``, or ``transport/auth/usrpwd/user`` / ``password`` in a ROS 2 robot's zenoh
    config); only these users may publish poses, frames and transforms (access control)."""
    zenoh_user: str | None = None
    """The service's own zenoh user name, for a router or peer that asks for credentials."""
    zenoh_password: SecretStr | None = None
    """The service's own zenoh password (with ``zenoh_user``)."""
    zenoh_tls_root_ca: Path | None = None
    """TLS (``tls/`` endpoints): the CA certificate (PEM) peers' certificates are checked
    against (``transport/link/tls/root_ca_certificate``)."""
    zenoh_tls_certificate: Path | None = None
    """TLS: the service's certificate (PEM), for its ``tls/`` listeners and connections."""
    zenoh_tls_private_key: Path | None = None
    """TLS: the private key (PEM) of ``zenoh_tls_certificate``."""
    zenoh_tls_client_names: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """TLS client certificates: the common names that may publish poses, frames and
    transforms. Setting it turns on mutual TLS (``enable_mtls``: a peer without a certificate
    signed by ``zenoh_tls_root_ca`` cannot connect); every listen endpoint must then be
    ``tls/`` or ``quic/``."""
    ros2_enabled: bool = False
    """Be a ROS 2 node on zenoh too, in rmw_zenoh's layout (``service/ros2``): ROS 2 robots
    with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` on the same zenoh network see its topics and
    services. Uses the ``zenoh_*`` connection settings (and the zenoh bridge's session when
    ``zenoh_enabled``)."""
    ros2_domain_id: int = Field(0, ge=0, le=232)
    """``ROS_DOMAIN_ID`` (the first chunk of every ROS key)."""
    ros2_namespace: str = Field(
        "/topofield", pattern=r"^/([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$"
    )
    """Namespace of the node and of its topics (``<ns>/<scene>/occupancy``, ...)."""
    ros2_node_name: str = Field("topofield", pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")
    ros2_frame_id: str = Field("map", pattern=r"^[A-Za-z_][A-Za-z0-9_/]*$")
    """The fixed frame: the frame id of everything published, and the only one a pose may be in
    (others are refused and logged)."""
    ros2_frames: bool = False
    """Live frames: subscribe to each robot's ``robot/<robot>/{color,depth,camera_info}``
    (sensor_msgs Image / CompressedImage, CameraInfo) and the domain's ``/tf`` and
    ``/tf_static``, and fold the posed frames into the scene's map (update jobs)."""
    ros2_frame_period_s: float = Field(1.0, gt=0.0, le=3600.0)
    """At most one live frame per robot in this many seconds of its depth images' stamps (the
    rest are dropped unread)."""
    ros2_frames_per_update: int = Field(4, ge=1, le=256)
    """Live frames gathered per map update job (a live scene takes each frame as it comes)."""
    ros2_depth_scale: float = Field(1000.0, gt=0.0)
    """Units per metre of 16-bit depth images (1000: millimetres, the ROS convention)."""
    ros2_live_start: bool = False
    """Live frames (``ros2_frames``) of a scene id the service does not know start a live scene
    of that id (the ROS name token of the topics, ``<ns>/<scene>/robot/<r>/...``) with the
    settings ``ros2_live``, as ``POST /v1/scenes`` with ``live`` would; at most
    ``max_live_scenes`` train at once (frames beyond are refused and logged). With an API
    token only authenticated zenoh peers can start one (their puts are the only ones that
    reach the node)."""
    ros2_live: LiveSettings = Field(
        default_factory=lambda: LiveSettings(finish_idle_seconds=ROS2_LIVE_FINISH_IDLE_S)
    )
    """The live settings of scenes that ROS 2 frames start (``ros2_live_start``), as JSON:
    ``TOPOFIELD_ROS2_LIVE='{"snapshot_seconds": 2}'`` (``SceneCreate.live``'s fields). By
    default such a scene finishes when its robots' stream ends (``finish_idle_seconds`` =
    :data:`ROS2_LIVE_FINISH_IDLE_S`: no frame for that long); frames after that update the
    finished scene's map. ``{"finish_idle_seconds": null}``: only ``POST .../finish``."""
    llm_url: str | None = None
    """OpenAI-compatible chat-completions base URL of the edge validator (builds with
    ``validator: llm`` and map updates use it)."""
    llm_model: str | None = None
    llm_api_key: SecretStr | None = None
    mcp_http_enabled: bool = False
    """Serve the MCP tools (``topofield mcp``'s, plus ``list_jobs`` / ``cancel_job``) over
    streamable HTTP at ``/mcp``; needs the ``mcp`` extra. Read-only unless the request carries
    the API token (``cancel_job``); with ``protect_reads`` every MCP request needs it."""
    cors_allow_origins: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Origins whose pages may call the API from a browser (CORS), e.g.
    ``https://dash.example.org``; ``*`` for any. Empty (the default): CORS off, only pages the
    service serves itself (the dashboard at ``/``) use the API from a browser."""
    events_heartbeat_s: float = Field(15.0, gt=0, le=300)
    """Seconds of quiet after which an event stream sends a comment line (keeps proxies and
    idle-connection timeouts from closing it)."""
    events_max_seconds: float = Field(600.0, gt=0, le=86400)
    """An event stream ends after this long (browsers' ``EventSource`` reconnects by itself);
    bounds how long an open stream holds up a graceful shutdown."""
    events_queue_size: int = Field(256, ge=1, le=100_000)
    """Events kept per stream for a slow client (beyond: the oldest are dropped, the stream
    says how many)."""
    log_format: Literal["text", "json"] = "text"
    """``topofield serve``'s log lines (application and access log): ``text``, or ``json``: one
    JSON object per line (time, level, logger, message, request_id; access lines also method,
    path, status, duration_ms)."""

    @field_validator(
        "preload_scenes",
        "zenoh_listen",
        "zenoh_connect",
        "zenoh_tls_client_names",
        "cors_allow_origins",
        mode="before",
    )
    @classmethod
    def _lists(cls, value: Any) -> Any:
        return _split_list(value)

    @field_validator("cors_allow_origins")
    @classmethod
    def _origins(cls, value: list[str]) -> list[str]:
        for o in value:
            if o != "*" and not _ORIGIN.fullmatch(o):
                raise ValueError(
                    f"{o!r} is not an origin like https://dash.example.org or http://localhost:3000"
                )
        return value

    @field_validator("zenoh_listen", "zenoh_connect")
    @classmethod
    def _endpoints(cls, value: list[str]) -> list[str]:
        for e in value:
            if not _ENDPOINT.fullmatch(e):
                raise ValueError(f"{e!r} is not a zenoh endpoint like tcp/127.0.0.1:7447")
        return value

    @field_validator("device")
    @classmethod
    def _device(cls, value: str) -> str:
        if not _DEVICE.fullmatch(value):
            raise ValueError(f"device must be cpu, cuda, cuda:N or mps, got {value!r}")
        return value

    @field_validator("llm_url")
    @classmethod
    def _url(cls, value: str | None) -> str | None:
        if value is not None and not re.fullmatch(r"https?://\S+", value):
            raise ValueError(f"llm_url must be an http(s) URL, got {value!r}")
        return value

    @field_validator("api_token")
    @classmethod
    def _token(cls, value: SecretStr | None) -> SecretStr | None:
        if value is None:
            return value
        token = value.get_secret_value()
        why = weak_secret(token)
        if why:
            raise ValueError(
                f"api_token is too weak: {why} (make one with: python -c "
                "'import secrets; print(secrets.token_urlsafe(32))')"
            )
        if not _B64TOKEN.fullmatch(token):
            raise ValueError(
                "api_token may hold only letters, digits and - . _ ~ + / (then = padding), "
                "as RFC 6750 bearer tokens do"
            )
        return value

    @field_validator("zenoh_password")
    @classmethod
    def _zenoh_password(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and (why := weak_secret(value.get_secret_value())):
            raise ValueError(f"zenoh_password is too weak: {why}")
        return value

    @field_validator("zenoh_user")
    @classmethod
    def _zenoh_user(cls, value: str | None) -> str | None:
        if value is not None and not _ZENOH_USER.fullmatch(value):
            raise ValueError(f"zenoh_user must be 1-64 of [A-Za-z0-9_.@-], got {value!r}")
        return value

    @field_validator("zenoh_users_file")
    @classmethod
    def _zenoh_users_file(cls, value: Path | None) -> Path | None:
        if value is not None:
            if not value.is_file():
                raise ValueError(f"zenoh_users_file {value} is not a file")
            read_zenoh_users(value)
        return value

    @field_validator("zenoh_tls_root_ca", "zenoh_tls_certificate", "zenoh_tls_private_key")
    @classmethod
    def _pem_file(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"{value} is not a file")
        return value

    @field_validator("zenoh_tls_client_names")
    @classmethod
    def _client_names(cls, value: list[str]) -> list[str]:
        for name in value:
            if not name.strip() or len(name) > 256:
                raise ValueError(f"{name!r} is not a certificate common name")
        return value

    @field_validator("scan_root")
    @classmethod
    def _scan_root(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_dir():
            raise ValueError(f"scan_root {value} is not a directory")
        return value

    @model_validator(mode="after")
    def _consistent(self) -> Settings:
        if self.store_path.exists() and not self.store_path.is_dir():
            raise ValueError(f"store_path {self.store_path} exists and is not a directory")
        if self.max_body_bytes < self.max_image_bytes:
            raise ValueError("max_body_bytes must be at least max_image_bytes")
        if (self.llm_url is None) != (self.llm_model is None):
            raise ValueError("set both llm_url and llm_model, or neither")
        if (
            (self.zenoh_enabled or self.ros2_enabled)
            and self.zenoh_mode == "client"
            and not self.zenoh_connect
        ):
            raise ValueError("zenoh client mode needs zenoh_connect endpoints")
        self._zenoh_consistent()
        if self.ros2_live_start and not (self.ros2_enabled and self.ros2_frames):
            raise ValueError("ros2_live_start needs ros2_enabled and ros2_frames (live frames)")
        if self.ros2_live_start and self.max_live_scenes == 0:
            raise ValueError("ros2_live_start needs max_live_scenes >= 1")
        if self.mcp_http_enabled and importlib.util.find_spec("mcp") is None:
            raise ValueError("mcp_http_enabled needs the MCP SDK: pip install 'topofield[mcp]'")
        if not self.loopback and self.api_token is None and not self.allow_open_mutations:
            raise ValueError(
                f"host {self.host} is reachable beyond this machine and no api_token is set: "
                "anyone could build and delete scenes. Set TOPOFIELD_API_TOKEN, listen on "
                "127.0.0.1, or set TOPOFIELD_ALLOW_OPEN_MUTATIONS=true to serve without a token"
            )
        return self

    def _zenoh_consistent(self) -> None:
        """The zenoh rules (see the module docstring): what HTTP refuses without the token,
        zenoh refuses to a peer without credentials."""
        if (self.zenoh_user is None) != (self.zenoh_password is None):
            raise ValueError("set both zenoh_user and zenoh_password, or neither")
        cert = (self.zenoh_tls_certificate is None, self.zenoh_tls_private_key is None)
        if cert[0] != cert[1]:
            raise ValueError("set both zenoh_tls_certificate and zenoh_tls_private_key, or neither")
        if self.zenoh_tls_client_names and (
            self.zenoh_tls_root_ca is None or self.zenoh_tls_certificate is None
        ):
            raise ValueError(
                "zenoh_tls_client_names (mutual TLS) needs zenoh_tls_root_ca, "
                "zenoh_tls_certificate and zenoh_tls_private_key"
            )
        if self.zenoh_tls_client_names:
            plain = [e for e in self.zenoh_listen_endpoints if not e.startswith(("tls/", "quic/"))]
            if plain:
                raise ValueError(
                    f"zenoh_tls_client_names: listen endpoint {plain[0]} is not tls/ or quic/, "
                    "peers there would skip the client certificate check"
                )
        if not (self.zenoh_enabled or self.ros2_enabled):
            return
        if not self.zenoh_authenticated and not self.allow_open_mutations:
            exposed = [
                e
                for e in [*self.zenoh_listen_endpoints, *self.zenoh_connect]
                if not endpoint_is_local(e)
            ]
            if exposed:
                raise ValueError(
                    f"zenoh endpoint {exposed[0]} is reachable beyond this machine and zenoh has "
                    "no authentication: anyone could publish poses and frames. Set "
                    "TOPOFIELD_ZENOH_USERS_FILE (or TLS client certificates), use "
                    "tcp/127.0.0.1 endpoints, or set TOPOFIELD_ALLOW_OPEN_MUTATIONS=true"
                )
        if self.zenoh_access_control and not self.zenoh_authenticated:
            if self.protect_reads:
                raise ValueError(
                    "protect_reads is on: zenoh queries would need credentials, and zenoh has "
                    "none configured. Set TOPOFIELD_ZENOH_USERS_FILE (or TLS client "
                    "certificates), or turn zenoh off"
                )
            if self.ros2_enabled and self.ros2_frames:
                raise ValueError(
                    "ros2_frames with an api_token: live frames are accepted only from "
                    "authenticated zenoh peers, and zenoh has no users. Set "
                    "TOPOFIELD_ZENOH_USERS_FILE (or TLS client certificates)"
                )

    @property
    def loopback(self) -> bool:
        """Whether ``host`` is a loopback address (``127.0.0.0/8``, ``::1``, ``localhost``)."""
        return _is_loopback(self.host)

    @property
    def zenoh_listen_endpoints(self) -> list[str]:
        """The endpoints the zenoh session listens on: ``zenoh_listen``, else for a peer
        ``tcp/127.0.0.1:0`` (loopback only), for a client none."""
        if self.zenoh_listen:
            return list(self.zenoh_listen)
        return [DEFAULT_ZENOH_LISTEN] if self.zenoh_mode == "peer" else []

    @property
    def zenoh_authenticated(self) -> bool:
        """Whether zenoh peers are authenticated: user/password, or mutual TLS."""
        return self.zenoh_users_file is not None or bool(self.zenoh_tls_client_names)

    @property
    def zenoh_access_control(self) -> bool:
        """Whether zenoh's access control is on (an ``api_token`` or zenoh authentication):
        peers without credentials may then only query and subscribe."""
        return self.api_token is not None or self.zenoh_authenticated

    @property
    def effective_scan_root(self) -> Path:
        """The directory server-side scan paths must lie in (resolved)."""
        root = self.scan_root if self.scan_root is not None else self.store_path.parent
        return Path(root).resolve()

    def public(self) -> dict[str, Any]:
        """The settings without secrets (for logs)."""
        out = self.model_dump(mode="json", exclude={"api_token", "llm_api_key", "zenoh_password"})
        out["api_token"] = "set" if self.api_token else None
        out["zenoh_password"] = "set" if self.zenoh_password else None
        return out


def load_settings(**overrides: Any) -> Settings:
    """Settings from the environment, with explicit overrides (the CLI's flags)."""
    return Settings(**{k: v for k, v in overrides.items() if v is not None})

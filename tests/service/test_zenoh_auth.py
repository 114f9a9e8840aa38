"""zenoh and the ROS 2 node closed to strangers (issue 24, items 5 and 6): the session listens
on loopback by default; beyond loopback needs zenoh authentication; with an API token, a peer
without zenoh credentials may query but its poses, frames and transforms never reach the
service. Real zenoh sessions on loopback (multicast off): one with credentials, one without."""

from __future__ import annotations

import ipaddress
import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from pydantic import ValidationError

from tests.service.live import free_port, serving, wait_until
from tests.zenoh_wait import REGION_PROBE, wait_for_queryable, wait_for_subscriber
from topofield_client.errors import TopoFieldTimeoutError
from topofield_client.zenoh import ZenohTopoFieldClient, make_config
from topofield_service.app import create_app
from topofield_service.settings import Settings
from topofield_service.zenoh_auth import access_control, session_config

TOKEN = "zenoh-auth-token-4b7e19c2"
USER, PASSWORD = "robot1", "correct-horse-battery-9"
SCENE = "small"
# rmw_zenoh keys (docs/design.md), as tests/service/test_ros2_frames.py writes them
INFO = (
    "sensor_msgs::msg::dds_::CameraInfo_/"
    "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
)
TFM = (
    "tf2_msgs::msg::dds_::TFMessage_/"
    "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
)


def users_file(tmp_path: Path, text: str = f"{USER}:{PASSWORD}\n") -> Path:
    path = tmp_path / "zenoh-users.txt"
    path.write_text(text)
    return path


def listening(before: set[tuple[str, int]] | None = None) -> set[tuple[str, int]]:
    """(address, port) of the TCP sockets this process listens on (from /proc: the sockets
    among this process's open files in state LISTEN)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = set()
    for table, size in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 16)):
        with open(table) as f:
            next(f)
            for line in f:
                cols = line.split()
                if cols[3] != "0A" or cols[9] not in inodes:  # 0A: LISTEN
                    continue
                hex_addr, hex_port = cols[1].split(":")
                raw = bytes.fromhex(hex_addr)
                # /proc writes each 32-bit word in host (little endian) order
                raw = b"".join(raw[i : i + 4][::-1] for i in range(0, size, 4))
                out.add((str(ipaddress.ip_address(raw)), int(hex_port, 16)))
    return out - (before or set())


# --- item 5: where the session listens -------------------------------------------------------
def test_default_session_listens_on_loopback_only(tmp_path: Path) -> None:
    settings = Settings(store_path=tmp_path / "s", zenoh_enabled=True)
    assert settings.zenoh_listen_endpoints == ["tcp/127.0.0.1:0"]
    before = listening()
    session = zenoh.open(session_config(settings))
    try:
        opened = wait_until(lambda: listening(before), 10)
    finally:
        session.close()
    # zenoh's own default (no listen endpoint) is tcp/[::]:0: every interface
    assert opened and all(ipaddress.ip_address(a).is_loopback for a, _ in opened), opened
    client = Settings(store_path=tmp_path / "s", zenoh_enabled=True, zenoh_mode="client",
                      zenoh_connect=["tcp/127.0.0.1:7447"])  # fmt: skip
    assert client.zenoh_listen_endpoints == []  # a zenoh client listens on nothing


@pytest.mark.parametrize(
    "where",
    [
        {"zenoh_listen": ["tcp/0.0.0.0:7447"]},
        {"zenoh_listen": ["tcp/127.0.0.1:7447", "tcp/[::]:7448"]},
        {"zenoh_listen": ["tcp/192.168.1.20:7447"]},
        {"zenoh_connect": ["tcp/10.0.0.1:7447"]},
    ],
)
@pytest.mark.parametrize("face", ["zenoh_enabled", "ros2_enabled"])
def test_beyond_loopback_needs_zenoh_authentication(
    where: dict[str, Any], face: str, tmp_path: Path
) -> None:
    base = {"store_path": tmp_path / "s", face: True, **where}
    with pytest.raises(ValidationError, match="reachable beyond this machine and zenoh has no"):
        Settings(**base)
    with pytest.raises(ValidationError, match="reachable beyond"):
        Settings(**base, api_token=TOKEN)  # the HTTP token does not authenticate zenoh peers
    assert Settings(**base, zenoh_users_file=users_file(tmp_path)).zenoh_access_control
    assert not Settings(**base, allow_open_mutations=True).zenoh_access_control  # said so
    # zenoh off: its endpoints do not matter
    assert Settings(store_path=tmp_path / "s", **where)


@pytest.mark.parametrize(
    "local",
    ["tcp/127.0.0.1:7447", "tcp/localhost:7447", "tcp/[::1]:7447", "unixsock-stream/tmp/z.sock"],
)
def test_loopback_endpoints_need_nothing(local: str, tmp_path: Path) -> None:
    s = Settings(store_path=tmp_path / "s", zenoh_enabled=True, zenoh_listen=[local])
    assert not s.zenoh_access_control  # no token, no zenoh users: open to local peers


def test_token_rules_for_zenoh(tmp_path: Path) -> None:
    base = {"store_path": tmp_path / "s", "api_token": TOKEN}
    # live frames that nobody could be allowed to send: refused at start
    with pytest.raises(ValidationError, match="ros2_frames with an api_token"):
        Settings(**base, ros2_enabled=True, ros2_frames=True)
    # protect_reads: zenoh queries too would need credentials nobody can have
    with pytest.raises(ValidationError, match="protect_reads is on"):
        Settings(**base, zenoh_enabled=True, protect_reads=True)
    users = users_file(tmp_path)
    assert Settings(**base, ros2_enabled=True, ros2_frames=True, zenoh_users_file=users)
    s = Settings(**base, zenoh_enabled=True, protect_reads=True, zenoh_users_file=users)
    acl = access_control(s)
    assert acl is not None and [p["subjects"] for p in acl["policies"]] == [["users"]]
    # a token alone: access control on, every peer read-only
    acl = access_control(Settings(**base, zenoh_enabled=True))
    assert acl is not None and acl["default_permission"] == "deny"
    assert [p["subjects"] for p in acl["policies"]] == [["anyone"]]
    assert access_control(Settings(store_path=tmp_path / "s", zenoh_enabled=True)) is None


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "no 'user:password' line"),
        ("robot1\n", "is not 'user:password'"),
        ("robot 1:correct-horse-battery-9\n", "is not 'user:password'"),
        ("robot1:short\n", "weak"),
        ("robot1:" + " " * 20 + "\n", "white space"),
        ("robot1:aaaaaaaabbbbbbbb\n", "weak"),
        (f"{USER}:{PASSWORD}\n{USER}:{PASSWORD}x\n", "there twice"),
    ],
)
def test_users_file_is_checked(text: str, match: str, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match=match):
        Settings(store_path=tmp_path / "s", zenoh_users_file=users_file(tmp_path, text))


def test_credentials_and_tls_settings_are_checked(tmp_path: Path) -> None:
    base: dict[str, Any] = {"store_path": tmp_path / "s"}
    with pytest.raises(ValidationError, match="zenoh_user and zenoh_password"):
        Settings(**base, zenoh_user="svc")
    with pytest.raises(ValidationError, match="zenoh_password is too weak"):
        Settings(**base, zenoh_user="svc", zenoh_password="12345678")
    with pytest.raises(ValidationError, match="is not a file"):
        Settings(**base, zenoh_tls_root_ca=tmp_path / "missing.pem")
    pem = tmp_path / "x.pem"
    pem.write_text("-----BEGIN CERTIFICATE-----\n")
    with pytest.raises(ValidationError, match="needs zenoh_tls_root_ca"):
        Settings(**base, zenoh_tls_client_names=["robot1"])
    tls = {"zenoh_tls_root_ca": pem, "zenoh_tls_certificate": pem, "zenoh_tls_private_key": pem}
    with pytest.raises(ValidationError, match="is not tls/ or quic/"):
        Settings(**base, **tls, zenoh_tls_client_names=["robot1"], zenoh_enabled=True)
    s = Settings(
        **base,
        **tls,
        zenoh_tls_client_names=["robot1"],
        zenoh_enabled=True,
        zenoh_listen=["tls/0.0.0.0:7447"],
    )
    assert s.zenoh_authenticated and s.public().get("zenoh_password") is None
    acl = access_control(s)
    assert (
        acl is not None
        and {"id": "certificates", "cert_common_names": ["robot1"]} in acl["subjects"]
    )


# --- item 6: with a token, only authenticated peers change state -----------------------------
def test_token_alone_makes_every_peer_read_only(tmp_path: Path) -> None:
    """The service's own session config (a token, no zenoh users): a peer's query is answered,
    its put never reaches a subscriber of the service's session."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(
        store_path=tmp_path / "s", zenoh_enabled=True, zenoh_listen=[endpoint], api_token=TOKEN
    )
    service = zenoh.open(session_config(settings))
    got: list[str] = []
    subs = service.declare_subscriber("topofield/**", lambda s: got.append(str(s.key_expr)))
    qable = service.declare_queryable("topofield/t/regions", lambda q: q.reply(q.key_expr, b"{}"))
    peer = zenoh.open(make_config("peer", [endpoint], multicast=False))
    try:
        wait_for_queryable(peer, "topofield/t/regions")  # reads are open
        peer.put("topofield/t/robot/r1/pose", json.dumps({"position": [1.0, 1.0, 1.0]}))
        # the put went before this query on the same link: its answer proves it was handled
        wait_for_queryable(peer, "topofield/t/regions")
        assert got == []
    finally:
        peer.close()
        subs.undeclare()
        qable.undeclare()
        service.close()


@pytest.fixture(scope="module")
def guarded(
    scene_store: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Any, zenoh.Session]]:
    """A service with an API token, zenoh users, zenoh and the ROS 2 node with live frames;
    and a stranger: a peer without credentials that the service itself connects to."""
    root = tmp_path_factory.mktemp("guarded")
    store = root / "store"
    shutil.copytree(scene_store, store)
    stranger_at = f"tcp/127.0.0.1:{free_port()}"
    stranger = zenoh.open(make_config("peer", listen=[stranger_at], multicast=False))
    settings = Settings(
        store_path=store,
        port=free_port(),
        api_token=TOKEN,
        zenoh_enabled=True,
        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"],
        zenoh_connect=[stranger_at],
        zenoh_multicast=False,
        zenoh_users_file=users_file(root),
        ros2_enabled=True,
        ros2_frames=True,
        job_workers=1,
    )
    app = create_app(settings)
    try:
        with serving(app):
            yield app, stranger
    finally:
        stranger.close()


def _client(app: Any, **credentials: Any) -> ZenohTopoFieldClient:
    return ZenohTopoFieldClient(
        connect=app.state.settings.zenoh_listen, multicast=False, timeout=2, **credentials
    )


def test_peer_without_credentials_cannot_connect(guarded: tuple[Any, zenoh.Session]) -> None:
    app, _ = guarded
    for credentials in ({}, {"user": USER, "password": "correct-horse-battery-8"}):
        with _client(app, **credentials) as z:
            assert list(z.session.info.peers_zid()) == []  # the service refused the link
            with pytest.raises(TopoFieldTimeoutError, match="no reply"):
                z.regions(SCENE, [[1.0, 1.0, 1.0]])


def test_authenticated_robot_publishes_poses_and_frames(
    guarded: tuple[Any, zenoh.Session],
) -> None:
    app, _ = guarded
    state = app.state.topofield
    with _client(app, user=USER, password=PASSWORD) as z:
        wait_for_queryable(z.session, f"topofield/{SCENE}/regions", REGION_PROBE)
        answers: list[Any] = []
        z.subscribe_region(SCENE, "r1", answers.append)
        wait_for_subscriber(z.session, f"topofield/{SCENE}/robot/r1/pose")

        def answered() -> bool:
            z.publish_pose(SCENE, "r1", position=[1.0, 1.0, 1.0])
            return bool(answers)

        wait_until(answered, 20, interval=0.2)
        assert answers[0].robot == "r1"
        key = f"0/topofield/{SCENE}/robot/eye/camera_info/{INFO}"
        wait_for_subscriber(z.session, key)
        z.session.put(key, b"\x00\x01\x00\x00not-cdr")  # stored as it comes (decoded later)
        wait_until(lambda: "camera_info" in state.ros2._camera.get((SCENE, "eye"), {}), 20)


def test_stranger_on_a_link_the_service_opened_is_read_only(
    guarded: tuple[Any, zenoh.Session],
) -> None:
    """The one way in without credentials: a peer the service connects to itself (a listener
    with a usrpwd dictionary refuses peers without credentials, an outgoing link is not
    checked: measured). Its queries are answered; its poses, camera frames and transforms are
    dropped by the access control before any callback of the service sees them."""
    app, stranger = guarded
    state = app.state.topofield
    wait_for_queryable(stranger, f"topofield/{SCENE}/regions", REGION_PROBE)  # reads: open
    poses, tf_seen = state.bridge.queries["pose"], state.ros2._tf_count
    refused = dict(state.ros2.refusals)  # an undecodable /tf would be counted there
    stranger.put(f"topofield/{SCENE}/robot/evil/pose", b'{"position": [1.0, 1.0, 1.0]}')
    for topic in ("camera_info", "color", "depth"):
        stranger.put(f"0/topofield/{SCENE}/robot/evil/{topic}/{INFO}", b"\x00\x01\x00\x00")
    stranger.put(f"0/tf/{TFM}", b"\x00\x01\x00\x00")
    # the puts went before this query on the same link: its answer comes after they were handled
    wait_for_queryable(stranger, f"topofield/{SCENE}/regions", REGION_PROBE)
    assert state.bridge.queries["pose"] == poses
    assert (SCENE, "evil") not in state.ros2._camera
    assert state.ros2._tf_count == tf_seen and dict(state.ros2.refusals) == refused
    assert not any(r == "evil" for r in state.ros2._robots_seen.get(SCENE, set()))


def test_client_credentials_go_into_the_config() -> None:
    config = make_config("peer", user=USER, password=PASSWORD)
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == USER
    with pytest.raises(ValueError, match="both user and password"):
        make_config("peer", user=USER)
    with pytest.raises(ValueError, match="both tls_certificate and tls_private_key"):
        make_config("peer", tls_certificate="c.pem")


def _openssl(*args: str) -> None:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: the mutual TLS test makes its certificates with it")
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)


def _certificates(d: Path) -> dict[str, Path]:
    """A CA, the service's certificate (localhost) and two client certificates (robot1, and
    intruder: signed by the same CA, not a name the service lists), made with openssl."""
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", "/CN=test-ca",
             "-keyout", str(d / "ca.key"), "-out", str(d / "ca.pem"))  # fmt: skip
    out = {"ca": d / "ca.pem"}
    for name, san in (("localhost", "DNS:localhost,IP:127.0.0.1"), ("robot1", None),
                      ("intruder", None)):  # fmt: skip
        key, csr, pem = d / f"{name}.key", d / f"{name}.csr", d / f"{name}.pem"
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={name}",
                 "-keyout", str(key), "-out", str(csr))  # fmt: skip
        ext = d / f"{name}.ext"
        ext.write_text(f"subjectAltName={san or 'DNS:' + name}\n")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(d / "ca.pem"), "-CAkey",
                 str(d / "ca.key"), "-CAcreateserial", "-days", "2", "-extfile", str(ext),
                 "-out", str(pem))  # fmt: skip
        out[name], out[name + ".key"] = pem, key
    return out


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_mutual_tls_lets_listed_certificates_publish(tmp_path: Path) -> None:
    certs = _certificates(tmp_path)
    endpoint = f"tls/localhost:{free_port()}"
    settings = Settings(
        store_path=tmp_path / "s",
        zenoh_enabled=True,
        zenoh_listen=[endpoint],
        zenoh_tls_root_ca=certs["ca"],
        zenoh_tls_certificate=certs["localhost"],
        zenoh_tls_private_key=certs["localhost.key"],
        zenoh_tls_client_names=["robot1"],
        api_token=TOKEN,
    )
    service = zenoh.open(session_config(settings))
    got: list[str] = []
    subs = service.declare_subscriber("topofield/**", lambda s: got.append(str(s.key_expr)))
    qable = service.declare_queryable("topofield/t/regions", lambda q: q.reply(q.key_expr, b"{}"))
    try:
        for name, allowed in (("robot1", True), ("intruder", False)):
            peer = zenoh.open(
                make_config(
                    "peer",
                    [endpoint],
                    multicast=False,
                    tls_root_ca=str(certs["ca"]),
                    tls_certificate=str(certs[name]),
                    tls_private_key=str(certs[name + ".key"]),
                )
            )
            try:
                wait_for_queryable(peer, "topofield/t/regions")  # linked: the CA signed both
                peer.put(f"topofield/t/robot/{name}/pose", b"{}")
                wait_for_queryable(peer, "topofield/t/regions")  # after the put, same link
                if allowed:
                    wait_until(lambda n=name: f"topofield/t/robot/{n}/pose" in got, 10)
                else:
                    assert f"topofield/t/robot/{name}/pose" not in got
            finally:
                peer.close()
        # no client certificate: no link at all (mutual TLS)
        peer = zenoh.open(make_config("peer", [endpoint], multicast=False,
                                      tls_root_ca=str(certs["ca"])))  # fmt: skip
        try:
            assert list(peer.info.peers_zid()) == []
            assert list(peer.get("topofield/t/regions", timeout=1)) == []
        finally:
            peer.close()
    finally:
        subs.undeclare()
        qable.undeclare()
        service.close()

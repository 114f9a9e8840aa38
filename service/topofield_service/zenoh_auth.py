"""The service's zenoh session config: where it listens, how peers authenticate, and the
access control that closes zenoh's state-changing keys to peers without credentials.

The rule is HTTP's: what HTTP refuses without the API token, zenoh refuses to a peer that did
not authenticate. With an ``api_token`` or zenoh authentication configured, the session's
access control (zenoh's ``access_control`` section: rules, subjects, policies; zenoh 1.x
config reference, ``DEFAULT_CONFIG.json5`` and https://zenoh.io/docs/manual/access-control/)
is on with ``default_permission: deny`` and two policies:

- ``anyone`` (a subject with no property: every link) may send queries, declare subscribers,
  queryables and liveliness tokens, and receive everything the service sends: the read-only
  queryables, the map and region streams. It may not ``put``, ``delete`` or ``reply`` to the
  service: no robot poses (they reach the dashboards' event streams), no camera frames (map
  update jobs), no transforms (they pose the frames), no answers to the service's own queries
  (the late-joining ``/tf_static`` subscriber's). With ``protect_reads`` this policy is not
  there at all (the settings then insist on authentication).
- ``authenticated``: the users of ``zenoh_users_file`` (zenoh's ``usernames`` subject, from
  ``transport/auth/usrpwd``) and the common names of ``zenoh_tls_client_names`` (mutual TLS,
  ``cert_common_names``) may do everything.

Measured with eclipse-zenoh 1.10.2 (``tests/service/test_zenoh_auth.py``): a listener with a
usrpwd dictionary refuses the link of a peer without (or with wrong) credentials, but a link
the service opens itself (``zenoh_connect``) to a peer without credentials is accepted: only
the access control stops that peer's puts, which is why it is on whenever a token is.
Without a token and without zenoh authentication (a loopback-only service), zenoh is open to
local peers as HTTP is to local clients.
"""

from __future__ import annotations

from typing import Any

import zenoh

from topofield_client.zenoh import make_config
from topofield_service.settings import Settings, read_zenoh_users

__all__ = [
    "ALL_MESSAGES",
    "READ_ONLY_INGRESS",
    "access_control",
    "access_summary",
    "session_config",
    "session_extra",
]

ALL_MESSAGES = (
    "put",
    "delete",
    "query",
    "reply",
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
"""Every message kind zenoh's access control filters."""
READ_ONLY_INGRESS = (
    "query",
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
"""What a peer without credentials may send the service: no put, delete or reply."""


def access_control(settings: Settings) -> dict[str, Any] | None:
    """The ``access_control`` section of the service's session (None: access control off)."""
    if not settings.zenoh_access_control:
        return None
    rules: list[dict[str, Any]] = [
        {
            "id": "everything",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": list(ALL_MESSAGES),
            "key_exprs": ["**"],
        }
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    users = sorted(read_zenoh_users(settings.zenoh_users_file)) if settings.zenoh_users_file else []
    if users:
        subjects.append({"id": "users", "usernames": users})
    if settings.zenoh_tls_client_names:
        subjects.append(
            {"id": "certificates", "cert_common_names": settings.zenoh_tls_client_names}
        )
    if subjects:
        policies.append({"rules": ["everything"], "subjects": [s["id"] for s in subjects]})
    if not settings.protect_reads:
        rules += [
            {
                "id": "read-only-in",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": list(READ_ONLY_INGRESS),
                "key_exprs": ["**"],
            },
            {
                "id": "all-out",
                "permission": "allow",
                "flows": ["egress"],
                "messages": list(ALL_MESSAGES),
                "key_exprs": ["**"],
            },
        ]
        subjects.append({"id": "anyone"})  # no property: matches every link
        policies.append({"rules": ["read-only-in", "all-out"], "subjects": ["anyone"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def session_extra(settings: Settings) -> dict[str, Any]:
    """The config keys beyond :func:`~topofield_client.zenoh.make_config`'s flags: the usrpwd
    dictionary, TLS files, the access control."""
    extra: dict[str, Any] = {}
    if settings.zenoh_users_file is not None:
        extra["transport/auth/usrpwd/dictionary_file"] = str(settings.zenoh_users_file)
    tls = "transport/link/tls/"
    if settings.zenoh_tls_root_ca is not None:
        extra[tls + "root_ca_certificate"] = str(settings.zenoh_tls_root_ca)
    if settings.zenoh_tls_certificate is not None and settings.zenoh_tls_private_key is not None:
        for side in ("listen", "connect"):
            extra[f"{tls}{side}_certificate"] = str(settings.zenoh_tls_certificate)
            extra[f"{tls}{side}_private_key"] = str(settings.zenoh_tls_private_key)
    if settings.zenoh_tls_client_names:
        extra[tls + "enable_mtls"] = True
    acl = access_control(settings)
    if acl is not None:
        extra["access_control"] = acl
    return extra


def access_summary(settings: Settings) -> str:
    """One log phrase: who may publish on the service's zenoh session."""
    if not settings.zenoh_access_control:
        return "open to every peer that reaches it (no API token, no zenoh authentication)"
    who = []
    if settings.zenoh_users_file is not None:
        who.append(f"{len(read_zenoh_users(settings.zenoh_users_file))} zenoh users")
    if settings.zenoh_tls_client_names:
        who.append(f"{len(settings.zenoh_tls_client_names)} TLS client names")
    if not who:
        return (
            "access control on: peers may query and subscribe, none may publish poses or "
            "frames (no zenoh users configured)"
        )
    reads = "authenticated peers only" if settings.protect_reads else "any peer"
    out = f"access control on: publishing for {' and '.join(who)}, queries for {reads}"
    if settings.zenoh_mode == "client":
        out += (
            " (client mode: everything comes through the router, a peer without credentials "
            "to this session: publishing robots need the router's own access control and a "
            "direct link)"
        )
    return out


def session_config(settings: Settings) -> zenoh.Config:
    """The zenoh config of the service's session (the zenoh bridge's and the ROS 2 node's)."""
    s = settings
    return make_config(
        s.zenoh_mode,
        s.zenoh_connect,
        s.zenoh_listen_endpoints,
        s.zenoh_multicast,
        s.zenoh_gossip,
        extra=session_extra(s),
        user=s.zenoh_user,
        password=s.zenoh_password.get_secret_value() if s.zenoh_password else None,
    )

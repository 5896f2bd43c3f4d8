"""Opening a zenoh session from plain settings (peer mode; explicit endpoints in tests),
with zenoh's own user/password authentication and access control where configured."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Sequence

import zenoh


TELEMETRY_MESSAGES = ["put", "delete", "declare_subscriber", "declare_queryable", "query",
                      "reply", "liveliness_token", "declare_liveliness_subscriber",
                      "liveliness_query"]


def open_session(listen: Sequence[str] = (), connect: Sequence[str] = (),
                 multicast: bool = False, mode: str = "peer",
                 credentials: Optional[tuple[str, str]] = None,
                 users_file: Optional[str] = None,
                 access: Optional[dict] = None) -> zenoh.Session:
    """A zenoh session; ``listen``/``connect`` are endpoints such as tcp/127.0.0.1:7448;
    ``credentials`` (user, password) to present, ``users_file`` the user:password lines a
    listener accepts, ``access`` zenoh's access_control object."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    auth: dict = {}
    if credentials is not None:
        auth.update(user=credentials[0], password=credentials[1])
    if users_file is not None:
        auth["dictionary_file"] = str(users_file)
    if auth:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    if access is not None:
        conf.insert_json5("access_control", json.dumps(access))
    return zenoh.open(conf)


def read_users(path: str) -> dict[str, str]:
    """user -> password from a file of user:password lines (# comments); raises ValueError."""
    users = {}
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"zenoh users file {path}: cannot read: {exc}") from exc
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise ValueError(f"zenoh users file {path}, line {n}: expected user:password")
        users[user] = password
    return users


def read_credentials(path: str) -> tuple[str, str]:
    """(user, password) from a file of one user:password line (a client's credentials,
    as `kinojgm-onboard zenoh-users` writes them); raises ValueError."""
    users = read_users(path)
    if len(users) != 1:
        raise ValueError(f"{path}: expected one user:password line")
    return next(iter(users.items()))


def access_rules(vehicle: str, users: Sequence[str], command_users: Sequence[str],
                 sensor_users: Sequence[str]) -> dict:
    """Zenoh access control for the service's session: deny by default; every known user
    reads telemetry; command_users send on cmd/*, sensor_users on sensing/* and
    estimation/*."""
    base = f"kinojgm/{vehicle}"
    rules = [{"id": "telemetry", "messages": TELEMETRY_MESSAGES, "flows": ["ingress", "egress"],
              "permission": "allow", "key_exprs": [f"{base}/telemetry/**"]},
             {"id": "commands", "messages": ["put", "declare_subscriber"],
              "flows": ["ingress", "egress"], "permission": "allow",
              "key_exprs": [f"{base}/cmd/**"]},
             {"id": "sensors", "messages": ["put", "declare_subscriber"],
              "flows": ["ingress", "egress"], "permission": "allow",
              "key_exprs": [f"{base}/sensing/**", f"{base}/estimation/**"]}]
    subjects, policies = [], []
    for sid, names, rule in (("readers", users, "telemetry"),
                             ("commanders", command_users, "commands"),
                             ("sensors", sensor_users, "sensors")):
        names = [u for u in names if u in users]
        if names:
            subjects.append({"id": sid, "usernames": names})
            policies.append({"rules": [rule], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def key(vehicle: str, area: str, stream: str) -> str:
    """The project's key layout: kinojgm/<vehicle>/<area>/<stream>."""
    return f"kinojgm/{vehicle}/{area}/{stream}"


def encoding(name: str) -> zenoh.Encoding:
    """The zenoh Encoding for a MIME-style name (payloads.JSON_ENCODING, POINTS_ENCODING)."""
    return zenoh.Encoding(name)

"""Credentials and Zenoh configs for a service that listens: TLS with client certificates, a password per
role, and a default-deny access-control list on the router.

`visnav secure init --dir D` writes, for the roles in `ROLES`:
- `ca.pem` (the certificate authority) and `<role>.pem` / `<role>.key` (a certificate whose common name is
  the role, signed by the CA; the router's also names the hosts it listens on),
- `users.txt` (the router's Zenoh user/password dictionary) and each role's password inside its config,
- `router.json5` (mode router, listening on TLS, mTLS and a password required, the ACL) and
  `<role>.json5` (mode client, connecting to the router with that role's certificate and password).

The ACL (`acl_rules`) lets every authenticated role read `visnav/**`, and each role write only its keys:
the driver odometry, camera, targets and truth; the planner `cmd`, `meas/mission` and the goto result;
the estimator estimates and the graph; only the operator (and the planner) may query `goto`. A subject is a
role's certificate common name and its username together. Zenoh cannot reload an ACL: restart the
router after `init`. See docs/deployment.md.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from visnav.errors import VisnavError

ROLES = ("router", "driver", "estimator", "planner", "operator", "recorder")
DEFAULT_ROUTER_ENDPOINT = "tls/localhost:7447"
CERT_DAYS = 365


class SecureError(VisnavError, ValueError):
    """Missing or unusable credentials (the message says which file and how to make it)."""


@dataclass(frozen=True)
class RoleAccess:
    """What one role may do beyond reading: keys it publishes, queryables it serves, queryables it asks."""

    puts: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    asks: tuple[str, ...] = ()


def role_access(robot_id: str) -> dict[str, RoleAccess]:
    k = lambda *s: tuple(f"visnav/{robot_id}/{x}" for x in s)  # noqa: E731
    return {
        "driver": RoleAccess(puts=k("odometry", "camera/image", "camera/capture", "camera/info", "targets/**",
                                    "truth/**", "status/driver"), serves=k("driver/setup")),
        "estimator": RoleAccess(puts=k("estimate/**", "estimator/**", "map/**", "status/estimator"),
                                serves=k("graph", "estimate")),
        "planner": RoleAccess(puts=k("cmd", "meas/mission", "goto/result", "camera/levelled", "status/planner"),
                              serves=k("goto"), asks=k("driver/setup", "graph", "estimate")),
        "recorder": RoleAccess(puts=k("status/recorder")),
        "operator": RoleAccess(asks=k("goto", "graph", "estimate")),
    }


def acl_rules(robot_id: str) -> dict:
    """The router's `access_control` section: default deny, read for every role, writes per role."""
    everything = [f"visnav/{robot_id}/**"]
    rules = [
        {"id": "read", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": everything},
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "reply", "liveliness_token", "declare_subscriber", "declare_queryable",
                      "declare_liveliness_subscriber"], "key_exprs": everything},
    ]
    policies = [{"rules": ["read", "deliver"], "subjects": [f"{r}-subject" for r in ROLES if r != "router"]}]
    for role, acc in role_access(robot_id).items():
        if role == "router":  # the router's own session is local: the ACL filters its remote links
            continue
        # a role announces only its own node (the driver/estimator/planner claims are liveliness tokens)
        rules.append({"id": f"{role}-alive", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"],
                      "key_exprs": [f"visnav/{robot_id}/alive/{role}", f"visnav/{robot_id}/alive/{role}/**"]})
        mine = [f"{role}-alive"]
        if acc.puts:
            rules.append({"id": f"{role}-put", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "delete"], "key_exprs": list(acc.puts)})
            mine.append(f"{role}-put")
        if acc.serves:
            rules.append({"id": f"{role}-serve-declare", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"], "key_exprs": list(acc.serves)})
            rules.append({"id": f"{role}-serve-query", "permission": "allow", "flows": ["egress"],
                          "messages": ["query"], "key_exprs": list(acc.serves)})
            mine += [f"{role}-serve-declare", f"{role}-serve-query"]
        if acc.asks:
            rules.append({"id": f"{role}-ask", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
                          "key_exprs": list(acc.asks)})
            mine.append(f"{role}-ask")
        if mine:
            policies.append({"rules": mine, "subjects": [f"{role}-subject"]})
    subjects = [{"id": f"{r}-subject", "cert_common_names": [r], "usernames": [r]} for r in ROLES if r != "router"]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# ------------------------------------------------------------------ certificates
def _write_private(path: Path, data: bytes | str) -> None:
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    os.chmod(path, 0o600)


def _make_certificates(d: Path, hosts: tuple[str, ...]) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    pem = serialization.Encoding.PEM

    def key_pem(key) -> bytes:
        return key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "visnav CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    (d / "ca.pem").write_bytes(ca.public_bytes(pem))
    _write_private(d / "ca.key", key_pem(ca_key))
    alt: list = []
    for h in hosts:
        try:
            alt.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            alt.append(x509.DNSName(h))
    for role in ROLES:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, role)])).issuer_name(ca_name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName([x509.DNSName(role), *alt]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        (d / f"{role}.pem").write_bytes(cert.public_bytes(pem))
        _write_private(d / f"{role}.key", key_pem(key))


# ------------------------------------------------------------------ configs
FILE_KEYS = ("root_ca_certificate", "connect_private_key", "connect_certificate", "listen_private_key",
             "listen_certificate", "dictionary_file")
"""Config values that name a file: written relative to the directory, resolved by `config_for`."""


def _tls(role: str, listen: bool) -> dict:
    out = {"root_ca_certificate": "ca.pem", "enable_mtls": True,
           "connect_private_key": f"{role}.key", "connect_certificate": f"{role}.pem"}
    if listen:
        out.update(listen_private_key=f"{role}.key", listen_certificate=f"{role}.pem")
    return out


def init_secure_dir(d: str | Path, robot_id: str = "r1", router_endpoint: str = DEFAULT_ROUTER_ENDPOINT,
                    hosts: tuple[str, ...] = ("localhost", "127.0.0.1")) -> list[Path]:
    """Write certificates, passwords and configs into `d` (created; existing credentials are refused so
    a running deployment is not silently re-keyed). Returns the written config paths."""
    d = Path(d).resolve()
    if (d / "router.json5").exists():
        raise SecureError(f"{d} already holds credentials (router.json5); remove the directory to re-key")
    try:
        d.mkdir(parents=True, exist_ok=True)
        os.chmod(d, 0o700)
    except OSError as e:
        raise SecureError(f"cannot write credentials in {d}: {e.strerror}") from None
    _make_certificates(d, hosts)
    passwords = {r: secrets.token_urlsafe(24) for r in ROLES}
    _write_private(d / "users.txt", "".join(f"{r}:{p}\n" for r, p in passwords.items()))
    written = []
    router = {"mode": "router", "scouting": {"multicast": {"enabled": False}},
              "listen": {"endpoints": [router_endpoint]}, "connect": {"endpoints": []},
              "transport": {"link": {"tls": _tls("router", listen=True)},
                            "auth": {"usrpwd": {"user": "router", "password": passwords["router"],
                                                "dictionary_file": "users.txt"}}},
              "access_control": acl_rules(robot_id)}
    _write_private(d / "router.json5", json.dumps(router, indent=2))
    written.append(d / "router.json5")
    for role in ROLES:
        if role == "router":
            continue
        cfg = {"mode": "client", "scouting": {"multicast": {"enabled": False}},
               "connect": {"endpoints": [router_endpoint]}, "listen": {"endpoints": []},
               "transport": {"link": {"tls": _tls(role, listen=False)},
                             "auth": {"usrpwd": {"user": role, "password": passwords[role]}}}}
        _write_private(d / f"{role}.json5", json.dumps(cfg, indent=2))
        written.append(d / f"{role}.json5")
    return written


def config_for(d: str | Path, role: str) -> Path:
    """The Zenoh config of `role` in the secure directory `d` (checked to exist with its key files), with
    its file names resolved against `d` so the directory can be copied anywhere: a private (0600) file
    under `d/.resolved/`."""
    if role not in ROLES:
        raise SecureError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
    d = Path(d).resolve()
    path = d / f"{role}.json5"
    for need in (path, d / "ca.pem", d / f"{role}.pem", d / f"{role}.key"):
        if not need.is_file():
            raise SecureError(f"no credentials for role {role} in {d} ({need.name} missing); "
                              f"run: visnav secure init --dir {d}")
    try:
        cfg = json.loads(path.read_text())
    except (ValueError, OSError) as e:
        raise SecureError(f"{path} is not a config written by visnav secure init: {e}") from None

    def resolve(node):
        if isinstance(node, dict):
            return {k: (str(d / v) if k in FILE_KEYS and isinstance(v, str) and not Path(v).is_absolute()
                        else resolve(v)) for k, v in node.items()}
        return node

    out_dir = d / ".resolved"
    out_dir.mkdir(mode=0o700, exist_ok=True)
    out = out_dir / f"{role}.json5"
    _write_private(out, json.dumps(resolve(cfg), indent=2))
    return out

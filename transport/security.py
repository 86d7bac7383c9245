"""The security profile of a deployment: a CA, certificates, users and an access-control policy.

``write_profile`` makes everything one mission needs to run across machines on an untrusted
network (``swarmsense deploy secure``):

* a CA and one certificate per identity (``router``, ``agent-<k>``, ``operator``) for mutual
  TLS; plain TCP is disabled (``transport/link/protocols = ["tls"]``);
* a user and a random password per identity, and the routers' dictionary file;
* an access-control policy, enforced by the routers, derived from the key-space: agent k may
  publish only the keys that end with its own id (its EPOS messages, plan, telemetry, events,
  frames and liveliness tokens) and subscribe to what EPOS, the trip order and re-planning need; only
  the operator may publish ``control``; anything else is denied.

Agents and the operator are clients of a router, so every message crosses a router that
checks it: a peer-to-peer link would bypass the policy. The identity of a connecting session
is its certificate's common name AND its user name (the policy's subjects list both); a
router's is its certificate's alone (user/password only authenticates the connecting side).

Paths inside the JSON5 files are absolute, pointing where the files will be installed
(``install_dir``, default: where they are written). The CA's private key is not kept:
running the command again makes a new profile for a changed fleet.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarmsense.transport.keys import KeySpace

ROUTER = "router"
OPERATOR = "operator"
VALID_DAYS = 365

ALL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
]  # fmt: skip
SUBSCRIBING = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
RECEIVING = ["put", "liveliness_token", "reply", "declare_subscriber", "declare_liveliness_subscriber"]
"""What a router may pass on to a client: data, tokens, replies to liveliness queries, and the
subscriptions of others (a publisher's matching status, which EPOS waits for, needs them)."""


def agent_name(agent: int) -> str:
    return f"agent-{agent}"


@dataclass(frozen=True)
class Identity:
    """One certificate and user: its files (as installed) and its password."""

    name: str
    certificate: Path
    private_key: Path
    password: str


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str) -> x509.Name:
    organisation = x509.NameAttribute(NameOID.ORGANIZATION_NAME, "swarmsense")
    return x509.Name([organisation, x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _validity(builder: x509.CertificateBuilder) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.timezone.utc)
    return builder.not_valid_before(now - datetime.timedelta(hours=1)).not_valid_after(
        now + datetime.timedelta(days=VALID_DAYS)
    )


def make_ca(common_name: str) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = _key()
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name))
        .issuer_name(_name(common_name))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False, data_encipherment=False,
                key_agreement=False, key_cert_sign=True, crl_sign=True, encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
    )  # fmt: skip
    return key, _validity(builder).sign(key, hashes.SHA256())


def issue(
    ca_key: ec.EllipticCurvePrivateKey, ca: x509.Certificate, common_name: str, hosts: list[str]
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A certificate for ``common_name``, usable as TLS server and client, valid for ``hosts``
    (names or IP addresses: a connecting side checks the router's address against them)."""
    key = _key()
    names: list[x509.GeneralName] = [x509.DNSName(common_name)]
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
    )
    return key, _validity(builder).sign(ca_key, hashes.SHA256())


def _pem_certificate(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    encoding, pkcs8 = serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8
    return key.private_bytes(encoding, pkcs8, serialization.NoEncryption())


def _write_secret(path: Path, data: bytes) -> None:
    """A file only its owner can read (private keys, passwords)."""
    path.write_bytes(b"")
    os.chmod(path, 0o600)
    path.write_bytes(data)


# ---------------------------------------------------------------------- the policy
def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def access_policy(keys: KeySpace, agents: list[int]) -> dict[str, Any]:
    """The routers' ``access_control`` section: default deny, one set of rules per identity."""
    root = keys.root
    rules = [
        # Routers relay for each other: everything of the mission, both ways.
        _rule("router-in", ALL_MESSAGES, "ingress", [f"{root}/**"]),
        _rule("router-out", ALL_MESSAGES, "egress", [f"{root}/**"]),
        # The operator publishes control and watches everything.
        _rule("operator-control", ["put"], "ingress", [keys.control, f"{root}/drone/*/receipt"]),
        _rule("operator-subscribe", SUBSCRIBING, "ingress", [f"{root}/**"]),
        _rule("operator-receive", RECEIVING, "egress", [f"{root}/**"]),
        # What every agent receives and subscribes to: EPOS, every drone's events, plans,
        # telemetry and airspace claims, membership, and the operator's control. Not the frames: the operator and the
        # recorder (the operator's identity) watch those; an agent has no use for them.
        _rule(
            "agent-subscribe", SUBSCRIBING, "ingress",
            [f"{root}/epos/**", f"{root}/drone/*/event", f"{root}/drone/*/telemetry", f"{root}/drone/*/plan",
             f"{root}/drone/*/airspace", f"{root}/drone/*/receipt", keys.alive_all, keys.control],
        ),
        _rule(
            "agent-receive", RECEIVING, "egress",
            [f"{root}/epos/**", f"{root}/drone/*/event", f"{root}/drone/*/telemetry", f"{root}/drone/*/plan",
             f"{root}/drone/*/airspace", f"{root}/drone/*/receipt", f"{root}/alive/**", keys.control],
        ),
    ]  # fmt: skip
    subjects: list[dict[str, Any]] = [
        # A router is known by its certificate alone: user/password authenticates only the side
        # that connects, so a site router cannot learn the cloud router's user name.
        {"id": ROUTER, "cert_common_names": [ROUTER]},
        {"id": OPERATOR, "cert_common_names": [OPERATOR], "usernames": [OPERATOR]},
    ]
    operator_rules = ["operator-control", "operator-subscribe", "operator-receive"]
    policies: list[dict[str, Any]] = [
        {"id": "routers", "rules": ["router-in", "router-out"], "subjects": [ROUTER]},
        {"id": "operator", "rules": operator_rules, "subjects": [OPERATOR]},
    ]
    for agent in agents:
        name = agent_name(agent)
        own = [
            f"{root}/epos/*/up/{agent}",
            f"{root}/epos/*/down/{agent}",
            f"{root}/epos/*/cohda/{agent}",
            keys.plan(agent),
            keys.telemetry(agent),
            keys.event(agent),
            keys.airspace(agent),
            keys.frame(agent),
            keys.records(agent),
        ]
        rules.append(_rule(f"{name}-publish", ["put"], "ingress", own))
        tokens = [keys.alive(agent), f"{root}/epos/*/done/{agent}", f"{root}/epos/*/cohda/{agent}"]
        rules.append(_rule(f"{name}-tokens", ["liveliness_token"], "ingress", tokens))
        subjects.append({"id": name, "cert_common_names": [name], "usernames": [name]})
        own_rules = [f"{name}-publish", f"{name}-tokens", "agent-subscribe", "agent-receive"]
        policies.append({"id": name, "rules": own_rules, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# ---------------------------------------------------------------------- the files
@dataclass(frozen=True)
class Profile:
    """What ``write_profile`` wrote: the folder, the CA, and every identity."""

    folder: Path
    ca: Path
    router: Identity
    operator: Identity
    agents: dict[int, Identity]
    dictionary: Path

    def config(self, name: str) -> Path:
        """The JSON5 file of ``router``, ``operator`` or ``agent-<k>`` (as written, not as installed)."""
        return self.folder / f"{name}.json5"


def _tls(ca: Path, identity: Identity, listen: bool) -> dict[str, Any]:
    tls: dict[str, Any] = {
        "root_ca_certificate": str(ca),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "connect_certificate": str(identity.certificate),
        "connect_private_key": str(identity.private_key),
    }
    if listen:
        tls["listen_certificate"] = str(identity.certificate)
        tls["listen_private_key"] = str(identity.private_key)
    return tls


def _session_config(
    mode: str, ca: Path, identity: Identity, listen: list[str], connect: list[str], dictionary: Path | None = None
) -> dict[str, Any]:
    usrpwd: dict[str, Any] = {"user": identity.name, "password": identity.password}
    if dictionary is not None:
        usrpwd["dictionary_file"] = str(dictionary)
    config: dict[str, Any] = {
        "mode": mode,
        "connect": {"endpoints": connect},
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"], "tls": _tls(ca, identity, listen=mode == "router")},
            "auth": {"usrpwd": usrpwd},
        },
    }
    return config


def _write_json5(path: Path, header: str, document: dict[str, Any], secret: bool) -> None:
    text = "".join(f"// {line}\n" for line in header.splitlines()) + json.dumps(document, indent=2) + "\n"
    if secret:
        _write_secret(path, text.encode())
    else:
        path.write_text(text, encoding="utf-8")


@dataclass(frozen=True)
class Reach:
    """How a profile's sessions find each other: the names the router's certificate holds, where the
    agents and the operator connect to their router, and where a router listens."""

    router_hosts: list[str]
    connect: list[str]
    listen: list[str]


def write_profile(
    out: Path, keys: KeySpace, agents: list[int], reach: Reach, install_dir: Path | None = None
) -> Profile:
    """Write the profile into ``out``; see the module docstring."""
    router_hosts, connect, listen = reach.router_hosts, reach.connect, reach.listen
    out.mkdir(parents=True, exist_ok=True)
    installed = (install_dir or out).resolve()
    ca_key, ca = make_ca(f"swarmsense {keys.mission} CA")
    (out / "ca.pem").write_bytes(_pem_certificate(ca))

    def identity(name: str, hosts: list[str]) -> Identity:
        key, cert = issue(ca_key, ca, name, hosts)
        (out / f"{name}.pem").write_bytes(_pem_certificate(cert))
        _write_secret(out / f"{name}-key.pem", _pem_key(key))
        return Identity(name, installed / f"{name}.pem", installed / f"{name}-key.pem", secrets.token_urlsafe(18))

    router = identity(ROUTER, router_hosts)
    operator = identity(OPERATOR, [])
    members = {agent: identity(agent_name(agent), []) for agent in agents}
    everyone = [router, operator, *members.values()]
    dictionary = out / "users.txt"
    _write_secret(dictionary, "".join(f"{i.name}:{i.password}\n" for i in everyone).encode())
    ca_installed, dictionary_installed = installed / "ca.pem", installed / "users.txt"
    router_config = _session_config(ROUTER, ca_installed, router, listen, [], dictionary_installed)
    router_config["access_control"] = access_policy(keys, agents)
    _write_json5(
        out / "router.json5",
        f"swarmsense {keys.mission}: a router (site or cloud). mTLS + user/password, TLS only,\n"
        "access control by identity. A site router also gets --connect tls/<cloud>:7447.",
        router_config,
        secret=True,
    )
    _write_json5(
        out / "operator.json5",
        f"swarmsense {keys.mission}: the operator (watch, land-all, replan), a client of a router.",
        _session_config("client", ca_installed, operator, [], connect),
        secret=True,
    )
    for agent, member in members.items():
        _write_json5(
            out / f"{agent_name(agent)}.json5",
            f"swarmsense {keys.mission}: agent {agent}, a client of its site router.",
            _session_config("client", ca_installed, member, [], connect),
            secret=True,
        )
    return Profile(out, out / "ca.pem", router, operator, members, dictionary)

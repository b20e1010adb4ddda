#!/usr/bin/env python3
"""Certificates for a mission's Zenoh TLS: a private CA and one key + certificate per host.

Each host's certificate lists the addresses peers dial it at in its subjectAltName (Zenoh checks
the name on connect), plus 127.0.0.1, ::1 and localhost so that a host's own processes can reach each
other over loopback. Keys are EC P-256 in PKCS#8 PEM (what Zenoh's rustls loads), written with
mode 600. Uses the `cryptography` package (a dev dependency; no openssl CLI needed).

    python3 tools/certs.py --out certs --host a=10.77.0.1 --host b=10.77.0.2 [--host c]

writes certs/ca.pem, certs/ca.key and certs/<host>.pem, certs/<host>.key. A host given without
addresses (`--host rogue`) gets a certificate for loopback only. `--ca-name` names the CA, so a
second, foreign CA can be made for tests (`--out rogue --ca-name "not the mission CA"`).

`tls_config()` writes the Zenoh configuration that uses them (the layout of docs/security.md).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import sys
from pathlib import Path

LOOPBACK = ["127.0.0.1", "::1"]


def _ec():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _write_cert(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(directory, name: str = "hotspot CA", days: int = 30) -> dict:
    """A self-signed CA (ca.pem, ca.key) in `directory`; returns {"cert", "key"} paths and objects."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import NameOID

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    key = _ec()
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write_cert(d / "ca.pem", cert)
    _write_key(d / "ca.key", key)
    return {"cert": str(d / "ca.pem"), "key": str(d / "ca.key"), "_cert": cert, "_key": key}


def make_cert(directory, ca: dict, name: str, ips=(), dns=("localhost",), days: int = 30) -> dict:
    """A key and a certificate for `name` signed by `ca` (from make_ca), for server and client use,
    with subjectAltName = `ips` + 127.0.0.1 and `dns`. Writes <name>.pem and <name>.key."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    key = _ec()
    addrs = []
    for ip in [*ips, *LOOPBACK]:
        a = ipaddress.ip_address(ip)  # ValueError for a bad address
        if a not in addrs:
            addrs.append(a)
    san = [x509.IPAddress(a) for a in addrs] + [x509.DNSName(n) for n in dns]
    now = dt.datetime.now(dt.timezone.utc)
    ca_cert, ca_key = ca["_cert"], ca["_key"]
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(san), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write_cert(d / f"{name}.pem", cert)
    _write_key(d / f"{name}.key", key)
    return {"cert": str(d / f"{name}.pem"), "key": str(d / f"{name}.key"), "ips": [str(a) for a in addrs]}


def make_pki(directory, hosts: dict, ca_name: str = "hotspot CA") -> dict:
    """A CA and a certificate per host: {"ca": path, "ca_key": path, "hosts": {name: {"cert", "key", "ips"}}}."""
    ca = make_ca(directory, ca_name)
    return {"ca": ca["cert"], "ca_key": ca["key"],
            "hosts": {name: make_cert(directory, ca, name, ips) for name, ips in hosts.items()}}


# ---------------------------------------------------------------------- Zenoh configuration

def write_users(d: Path, user="fleet", password="s3cret") -> Path:
    """The user/password dictionary a usrpwd listener accepts (`user:password` lines), mode 600."""
    p = Path(d) / "users.txt"
    p.write_text(f"{user}:{password}\n")
    p.chmod(0o600)
    return p


def tls_config(path, ca: str, cert: str | None, key: str | None, *, mode="peer", listen=("tls/127.0.0.1:0",),
               mtls=True, usrpwd: tuple[str, str] | None = None, users: Path | None = None) -> str:
    """Write a TLS-only Zenoh configuration to `path`; return the path (a string).

    `cert`/`key` are this process's pair, presented when it accepts links (listen_*) and, for
    mutual TLS, when it opens them (connect_*); None gives a process with no certificate of its own
    (it can still dial a listener whose certificate it trusts, unless that listener demands mTLS).
    `usrpwd` = (user, password) it presents; `users` the dictionary it accepts.
    """
    tls = {"root_ca_certificate": ca, "enable_mtls": bool(mtls)}
    if cert and key:
        tls.update(listen_private_key=key, listen_certificate=cert,
                   connect_private_key=key, connect_certificate=cert)
    cfg = {"mode": mode, "scouting": {"multicast": {"enabled": False}},
           "transport": {"link": {"protocols": ["tls"], "tls": tls}}}
    if mode != "client" and listen:
        cfg["listen"] = {"endpoints": list(listen)}
    if usrpwd or users is not None:
        auth = {"user": usrpwd[0], "password": usrpwd[1]} if usrpwd else {}
        if users is not None:
            auth["dictionary_file"] = str(users)
        cfg["transport"]["auth"] = {"usrpwd": auth}
    p = Path(path)
    p.write_text(json.dumps(cfg, indent=2))
    p.chmod(0o600)  # it may hold a password
    return str(p)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="certs.py", description="A private CA and per-host TLS certificates.")
    p.add_argument("--out", required=True, help="directory to write into")
    p.add_argument("--host", action="append", default=[], metavar="NAME[=IP,IP...]")
    p.add_argument("--ca-name", default="hotspot CA")
    p.error = lambda m: (sys.stderr.write(f"certs.py: error: {m}\n"), sys.exit(2))  # one line, exit 2
    a = p.parse_args(argv)
    hosts = {}
    for spec in a.host:
        name, _, ips = spec.partition("=")
        if not name or not name.replace("-", "").replace("_", "").isalnum():
            p.error(f"bad host name in --host {spec!r}")
        try:
            hosts[name] = [str(ipaddress.ip_address(x)) for x in ips.split(",") if x]
        except ValueError as e:
            p.error(f"--host {spec!r}: {e}")
    pki = make_pki(a.out, hosts, a.ca_name)
    print(f"CA {pki['ca']}")
    for name, h in pki["hosts"].items():
        print(f"{name}: {h['cert']} {h['key']} (subjectAltName {', '.join(h['ips'])}, localhost)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Credentials for zenoh's TLS and user/password in tests, made with the ``cryptography`` package.

A CA, a node certificate it signs (for 127.0.0.1, localhost and host B of the two-hosts
namespaces), an impostor CA's certificate, password files, a dictionary; the transport
settings and the scenario files that use them.
"""
from __future__ import annotations

import datetime
import ipaddress
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import pytest
from helpers import HOST_B

from cosim.scenario import AuthConfig, TLSConfig, TransportConfig

PASSWORD = "correct horse battery staple"
#: Addresses the node certificate is valid for: loopback and host B of the two namespaces.
ADDRESSES = ("127.0.0.1", HOST_B)


@dataclass(frozen=True)
class Credentials:
    """PEM files: the CA, the node's certificate and key, an impostor's, the passwords, the dictionary."""

    ca: Path
    cert: Path
    key: Path
    impostor_cert: Path
    impostor_key: Path
    password: Path
    wrong_password: Path
    dictionary: Path


def issue(folder: Path) -> Credentials:
    """Make every credential in ``folder``; skipped where ``cryptography`` is missing."""
    x509 = pytest.importorskip("cryptography.x509", reason="the cryptography package generates the test certificates")
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.timezone.utc)

    def name(cn: str):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def certificate(subject: str, issuer_key, issuer_name, key, *, ca: bool) -> bytes:
        builder = (
            x509.CertificateBuilder().subject_name(name(subject)).issuer_name(issuer_name or name(subject))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )
        if not ca:
            builder = builder.add_extension(x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), *(x509.IPAddress(ipaddress.ip_address(a)) for a in ADDRESSES)]),
                critical=False)
        return builder.sign(issuer_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM)

    def private(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_key, node_key, rogue_ca_key, rogue_key = (ec.generate_private_key(ec.SECP256R1()) for _ in range(4))
    ca, rogue_ca = name("cosim test CA"), name("impostor CA")
    files = {
        "ca": certificate("cosim test CA", ca_key, None, ca_key, ca=True),
        "cert": certificate("cosim node", ca_key, ca, node_key, ca=False), "key": private(node_key),
        "impostor_cert": certificate("cosim node", rogue_ca_key, rogue_ca, rogue_key, ca=False),
        "impostor_key": private(rogue_key),
        "password": f"{PASSWORD}\n".encode(), "wrong_password": b"guess\n",
        "dictionary": f"cosim:{PASSWORD}\n".encode(),
    }
    paths = {}
    for key, data in files.items():
        paths[key] = folder / f"{key}.pem"
        paths[key].write_bytes(data)
    return Credentials(**paths)


def secured_transport(creds: Credentials, *, tls: bool = True, auth: bool = True, mtls: bool = False,
              impostor: bool = False, wrong_password: bool = False, client_cert: bool = True) -> TransportConfig:
    """A ``[transport]`` with TLS (the node's certificate, or the impostor's) and user/password as asked."""
    cert, key = (creds.impostor_cert, creds.impostor_key) if impostor else (creds.cert, creds.key)
    if not client_cert:
        cert = key = None
    return TransportConfig(
        timeout_s=5.0,
        tls=TLSConfig(creds.ca, cert, key, mtls=mtls and client_cert) if tls else None,
        auth=AuthConfig("cosim", creds.wrong_password if wrong_password else creds.password, creds.dictionary)
        if auth else None,
    )


def secured_scenario(path: Path, creds: Credentials, *, tls: bool = True, mtls: bool = False,
                     wrong_password: bool = False, timeout_s: float = 10.0) -> Path:
    """The paper's scenario at ``path`` with user/password authentication (the wrong password if
    asked), over TLS unless ``tls`` is False; ``timeout_s`` is its ``[transport] timeout_s``."""
    text = resources.files("cosim.scenario").joinpath("shipped", "paper.toml").read_text()
    head, tail = text.split("[transport]\n", 1)
    table = f'''[transport.tls]
root_ca = "{creds.ca}"
cert = "{creds.cert}"
key = "{creds.key}"
mtls = {"true" if mtls else "false"}

''' if tls else ""
    path.write_text(f'''{head}[transport]
timeout_s = {timeout_s}

{table}[transport.auth]
user = "cosim"
password_file = "{creds.wrong_password if wrong_password else creds.password}"
dictionary_file = "{creds.dictionary}"

[log]{tail.split("[log]", 1)[1]}''')
    return path

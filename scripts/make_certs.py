#!/usr/bin/env python3
"""A certificate authority and per-host certificates for the graph over TLS (tls.xml).

    python scripts/make_certs.py --out certs workstation flightcomputer

writes

    certs/ca.crt, certs/ca.key          the CA (keep ca.key on this machine only)
    certs/HOST/ca.crt                   the CA certificate, for verifying the peers
    certs/HOST/host.crt, host.key       the host's certificate (signed by the CA) and key

Copy certs/HOST/ to that host and point AIST_DDS_CERTS at it. A later call with the same
--out reuses the CA and adds hosts; an existing host is left as it is unless --renew.
Keys are ECDSA P-256, unencrypted PEM (mode 0600); certificates are valid for --days.
Only peers holding a certificate signed by this CA join a graph run with tls.xml.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import re
import sys
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

HOST_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9._-]{0,62}$')


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, 'aist_selfdiag'),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, 'wb') as f:
        f.write(data)


def _write_cert(cert: x509.Certificate, path: Path) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(out: Path, name: str, days: int) -> tuple[x509.Certificate,
                                                        ec.EllipticCurvePrivateKey]:
    """A self-signed CA certificate and its key, written to out/ca.crt and out/ca.key."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder()
            .subject_name(_name(name)).issuer_name(_name(name))
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    _write_key(key, out / 'ca.key')
    _write_cert(cert, out / 'ca.crt')
    return cert, key


def load_ca(out: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert = x509.load_pem_x509_certificate((out / 'ca.crt').read_bytes())
    key = serialization.load_pem_private_key((out / 'ca.key').read_bytes(), password=None)
    return cert, key


def make_host(out: Path, host: str, addresses: list[str], ca_cert: x509.Certificate,
              ca_key: ec.EllipticCurvePrivateKey, days: int) -> Path:
    """out/HOST/{ca.crt, host.crt, host.key}: a certificate for both TLS roles (a node
    connects to some peers and accepts others)."""
    d = out / host
    d.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    names: list[x509.GeneralName] = [x509.DNSName(host)]
    names += [x509.IPAddress(ipaddress.ip_address(a)) for a in addresses]
    cert = (x509.CertificateBuilder()
            .subject_name(_name(host)).issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(min(now + datetime.timedelta(days=days),
                                 ca_cert.not_valid_after_utc))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=True, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write_key(key, d / 'host.key')
    _write_cert(cert, d / 'host.crt')
    _write_cert(ca_cert, d / 'ca.crt')
    return d


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog='make_certs.py', description=__doc__.split('\n')[0])
    ap.add_argument('hosts', nargs='+', metavar='HOST[=ADDR,...]',
                    help='host names, each optionally with its IP addresses for the '
                         'certificate (informative: peers check the CA, not the name)')
    ap.add_argument('--out', type=Path, default=Path('certs'), help='output folder')
    ap.add_argument('--days', type=int, default=365, help='validity in days (default 365)')
    ap.add_argument('--ca-name', default='aist_selfdiag graph CA',
                    help='common name of a new CA')
    ap.add_argument('--renew', action='store_true',
                    help='replace the certificates of hosts that already have one')
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    hosts: list[tuple[str, list[str]]] = []
    for spec in args.hosts:
        host, _, addrs = spec.partition('=')
        if not HOST_NAME.match(host) or host in ('ca.crt', 'ca.key'):
            print(f'make_certs.py: bad host name {host!r}', file=sys.stderr)
            return 2
        try:
            addresses = [str(ipaddress.ip_address(a)) for a in addrs.split(',') if a]
        except ValueError as exc:
            print(f'make_certs.py: {host}: {exc}', file=sys.stderr)
            return 2
        hosts.append((host, addresses))
    if args.days < 1:
        print('make_certs.py: --days must be at least 1', file=sys.stderr)
        return 2
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    if (out / 'ca.key').exists():
        ca_cert, ca_key = load_ca(out)
        print(f'make_certs.py: using the CA in {out}/ca.crt')
    else:
        ca_cert, ca_key = make_ca(out, args.ca_name, args.days)
        print(f'make_certs.py: new CA {out}/ca.crt (keep {out}/ca.key here)')
    for host, addresses in hosts:
        if (out / host / 'host.crt').exists() and not args.renew:
            print(f'make_certs.py: {out / host} exists (--renew to replace)')
            continue
        d = make_host(out, host, addresses, ca_cert, ca_key, args.days)
        print(f'make_certs.py: {d}/host.crt, host.key, ca.crt: copy {d} to {host} and '
              f'set AIST_DDS_CERTS to where it is there')
    return 0


if __name__ == '__main__':
    sys.exit(main())

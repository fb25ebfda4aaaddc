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
They are made with the Python package ``cryptography`` when it is installed, else with the
openssl command (--backend to choose).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HOST_NAME = re.compile(r'^[A-Za-z0-9][A-Za-z0-9._-]{0,62}$')
ORG = 'aist_selfdiag'
BACKENDS = ('auto', 'cryptography', 'openssl')


class CertError(Exception):
    """A certificate that cannot be made; str(err) is one line."""


# --- with the cryptography package ---------------------------------------------------------
class CryptographyBackend:
    """Keys and certificates made in Python (the ``cryptography`` package)."""

    name = 'cryptography'

    def __init__(self) -> None:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        self.x509, self.hashes, self.ser, self.ec = x509, hashes, serialization, ec
        self.eku, self.oid = ExtendedKeyUsageOID, NameOID

    def _name(self, common_name: str):
        x509, oid = self.x509, self.oid
        return x509.Name([x509.NameAttribute(oid.ORGANIZATION_NAME, ORG),
                          x509.NameAttribute(oid.COMMON_NAME, common_name)])

    def _write_key(self, key, path: Path) -> None:
        ser = self.ser
        _write_private(path, key.private_bytes(ser.Encoding.PEM, ser.PrivateFormat.PKCS8,
                                               ser.NoEncryption()))

    def _write_cert(self, cert, path: Path) -> None:
        path.write_bytes(cert.public_bytes(self.ser.Encoding.PEM))

    def _usage(self, ca: bool):
        return self.x509.KeyUsage(digital_signature=not ca, content_commitment=False,
                                  key_encipherment=False, data_encipherment=False,
                                  key_agreement=not ca, key_cert_sign=ca, crl_sign=ca,
                                  encipher_only=False, decipher_only=False)

    def make_ca(self, out: Path, name: str, days: int) -> None:
        """A self-signed CA certificate and its key: out/ca.crt, out/ca.key."""
        x509 = self.x509
        key = self.ec.generate_private_key(self.ec.SECP256R1())
        now = datetime.datetime.now(datetime.timezone.utc)
        cert = (x509.CertificateBuilder()
                .subject_name(self._name(name)).issuer_name(self._name(name))
                .public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=days))
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(self._usage(ca=True), critical=True)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                               critical=False)
                .sign(key, self.hashes.SHA256()))
        self._write_key(key, out / 'ca.key')
        self._write_cert(cert, out / 'ca.crt')

    def make_host(self, out: Path, host: str, addresses: list[str], days: int) -> Path:
        """out/HOST/{ca.crt, host.crt, host.key}, signed by out/ca.*: a certificate for
        both TLS roles (a node connects to some peers and accepts others)."""
        x509 = self.x509
        ca_cert = x509.load_pem_x509_certificate((out / 'ca.crt').read_bytes())
        ca_key = self.ser.load_pem_private_key((out / 'ca.key').read_bytes(), password=None)
        d = out / host
        d.mkdir(parents=True, exist_ok=True)
        key = self.ec.generate_private_key(self.ec.SECP256R1())
        now = datetime.datetime.now(datetime.timezone.utc)
        names: list = [x509.DNSName(host)]
        names += [x509.IPAddress(ipaddress.ip_address(a)) for a in addresses]
        cert = (x509.CertificateBuilder()
                .subject_name(self._name(host)).issuer_name(ca_cert.subject)
                .public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(min(now + datetime.timedelta(days=days),
                                     ca_cert.not_valid_after_utc))
                .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                               critical=True)
                .add_extension(self._usage(ca=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([self.eku.SERVER_AUTH,
                                                      self.eku.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(names), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, self.hashes.SHA256()))
        self._write_key(key, d / 'host.key')
        self._write_cert(cert, d / 'host.crt')
        shutil.copyfile(out / 'ca.crt', d / 'ca.crt')
        return d


# --- with the openssl command --------------------------------------------------------------
class OpensslBackend:
    """The same keys and certificates made by the openssl command (1.1.1 or later)."""

    name = 'openssl'

    def __init__(self) -> None:
        self.exe = shutil.which('openssl')
        if self.exe is None:
            raise CertError('neither the Python package cryptography nor the openssl '
                            'command is available')

    def _run(self, *args: str) -> str:
        proc = subprocess.run([self.exe, *args], capture_output=True, text=True,
                              stdin=subprocess.DEVNULL)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            raise CertError(f'openssl {args[0]}: {lines[-1] if lines else proc.returncode}')
        return proc.stdout

    def _key(self, path: Path) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            raw = Path(tmp) / 'k.pem'
            self._run('genpkey', '-algorithm', 'EC', '-pkeyopt', 'ec_paramgen_curve:P-256',
                      '-out', str(raw))
            _write_private(path, raw.read_bytes())

    def make_ca(self, out: Path, name: str, days: int) -> None:
        self._key(out / 'ca.key')
        self._run('req', '-x509', '-new', '-key', str(out / 'ca.key'), '-sha256',
                  '-days', str(days), '-subj', f'/O={ORG}/CN={name}',
                  '-addext', 'basicConstraints=critical,CA:TRUE,pathlen:0',
                  '-addext', 'keyUsage=critical,keyCertSign,cRLSign',
                  '-addext', 'subjectKeyIdentifier=hash', '-out', str(out / 'ca.crt'))

    def _ca_days_left(self, ca: Path) -> int:
        text = self._run('x509', '-in', str(ca), '-noout', '-enddate').strip()
        end = datetime.datetime.strptime(text.split('=', 1)[1].replace(' GMT', ''),
                                         '%b %d %H:%M:%S %Y')
        left = end.replace(tzinfo=datetime.timezone.utc) - datetime.datetime.now(
            datetime.timezone.utc)
        return max(1, left.days)

    def make_host(self, out: Path, host: str, addresses: list[str], days: int) -> Path:
        d = out / host
        d.mkdir(parents=True, exist_ok=True)
        self._key(d / 'host.key')
        san = ','.join([f'DNS:{host}'] + [f'IP:{a}' for a in addresses])
        ext = '\n'.join(['basicConstraints=critical,CA:FALSE',
                         'keyUsage=critical,digitalSignature,keyAgreement',
                         'extendedKeyUsage=serverAuth,clientAuth',
                         f'subjectAltName={san}',
                         'authorityKeyIdentifier=keyid'])
        with tempfile.TemporaryDirectory() as tmp:
            csr, extfile = Path(tmp) / 'host.csr', Path(tmp) / 'ext.cnf'
            extfile.write_text(ext + '\n')
            self._run('req', '-new', '-key', str(d / 'host.key'), '-subj',
                      f'/O={ORG}/CN={host}', '-out', str(csr))
            self._run('x509', '-req', '-in', str(csr), '-CA', str(out / 'ca.crt'),
                      '-CAkey', str(out / 'ca.key'), '-set_serial',
                      str(int.from_bytes(os.urandom(16), 'big') >> 1), '-sha256',
                      '-days', str(min(days, self._ca_days_left(out / 'ca.crt'))),
                      '-extfile', str(extfile), '-out', str(d / 'host.crt'))
        shutil.copyfile(out / 'ca.crt', d / 'ca.crt')
        return d


def _write_private(path: Path, data: bytes) -> None:
    """A key file readable by its owner only (mode 0600 from its creation)."""
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, 'wb') as f:
        f.write(data)


def backend(choice: str = 'auto'):
    """The backend asked for; auto: cryptography if it imports, else openssl."""
    if choice in ('auto', 'cryptography'):
        try:
            return CryptographyBackend()
        except ImportError:
            if choice == 'cryptography':
                raise CertError('the Python package cryptography is not installed') from None
    return OpensslBackend()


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
    ap.add_argument('--backend', choices=BACKENDS, default='auto',
                    help='cryptography (Python package), openssl (the command), or auto: '
                         'the package when installed')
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
    try:
        maker = backend(args.backend)
        out.mkdir(parents=True, exist_ok=True)
        if (out / 'ca.key').exists():
            print(f'make_certs.py: using the CA in {out}/ca.crt')
        else:
            maker.make_ca(out, args.ca_name, args.days)
            print(f'make_certs.py: new CA {out}/ca.crt (keep {out}/ca.key here; '
                  f'{maker.name})')
        for host, addresses in hosts:
            if (out / host / 'host.crt').exists() and not args.renew:
                print(f'make_certs.py: {out / host} exists (--renew to replace)')
                continue
            d = maker.make_host(out, host, addresses, args.days)
            print(f'make_certs.py: {d}/host.crt, host.key, ca.crt: copy {d} to {host} and '
                  f'set AIST_DDS_CERTS to where it is there')
    except (CertError, OSError) as exc:
        print(f'make_certs.py: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""scripts/make_certs.py, both ways of making certificates (no ROS): mutual TLS between two
hosts of one CA works, a host of another CA is refused in both directions."""

from __future__ import annotations

import importlib.util
import shutil
import socket
import ssl
import stat
import subprocess
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location('make_certs', ROOT / 'scripts' / 'make_certs.py')
make_certs = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_certs)


def has(backend: str) -> bool:
    try:
        make_certs.backend(backend)
        return True
    except make_certs.CertError:
        return False


BACKENDS = [pytest.param(b, marks=pytest.mark.skipif(not has(b), reason=f'no {b}'))
            for b in ('cryptography', 'openssl')]


def context(d: Path, server: bool) -> ssl.SSLContext:
    """Mutual TLS as tls.xml asks for it: own certificate, the peer's checked against ca.crt."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER if server else ssl.PROTOCOL_TLS_CLIENT)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.load_cert_chain(d / 'host.crt', d / 'host.key')
    ctx.load_verify_locations(d / 'ca.crt')
    ctx.verify_mode = ssl.CERT_REQUIRED
    ctx.check_hostname = False  # peers are checked by their CA, not their names
    return ctx


def handshake(server_dir: Path, client_dir: Path) -> tuple[bool, bool]:
    """(server accepted, client accepted) of one TLS handshake over loopback."""
    result = {}
    lsock = socket.create_server(('127.0.0.1', 0))
    port = lsock.getsockname()[1]

    def serve() -> None:
        conn, _ = lsock.accept()
        try:
            with context(server_dir, True).wrap_socket(conn, server_side=True) as s:
                s.recv(1)
                result['server'] = True
        except (ssl.SSLError, OSError):
            result['server'] = False

    t = threading.Thread(target=serve)
    t.start()
    try:
        with socket.create_connection(('127.0.0.1', port), timeout=10) as raw, \
                context(client_dir, False).wrap_socket(raw) as s:
            s.sendall(b'x')
            s.recv(1)  # the server closes: b'' after a good handshake
            client = True
    except (ssl.SSLError, OSError):
        client = False
    t.join(10)
    lsock.close()
    return result.get('server', False), client


@pytest.mark.parametrize('backend', BACKENDS)
def test_certificates_of_one_ca_join_another_ca_is_refused(backend, tmp_path, capsys):
    graph, other = tmp_path / 'certs', tmp_path / 'other'
    assert make_certs.main(['--backend', backend, '--out', str(graph),
                            'ws=10.0.0.1', 'fc']) == 0
    assert make_certs.main(['--backend', backend, '--out', str(other), '--ca-name', 'x',
                            'intruder']) == 0
    for d in (graph, graph / 'ws', graph / 'fc', other / 'intruder'):
        key = d / ('ca.key' if d in (graph, other) else 'host.key')
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    assert (graph / 'ws' / 'ca.crt').read_bytes() == (graph / 'ca.crt').read_bytes()
    assert handshake(graph / 'ws', graph / 'fc') == (True, True)
    assert handshake(graph / 'fc', graph / 'ws') == (True, True)
    # The intruder's certificate is refused by a graph host accepting it, and a graph
    # host connecting to the intruder refuses the intruder's.
    assert handshake(graph / 'ws', other / 'intruder')[0] is False
    assert handshake(other / 'intruder', graph / 'ws')[1] is False
    if shutil.which('openssl'):
        text = subprocess.run(['openssl', 'x509', '-in', str(graph / 'ws' / 'host.crt'),
                               '-noout', '-text'], capture_output=True, text=True).stdout
        assert 'IP Address:10.0.0.1' in text and 'DNS:ws' in text
        assert 'TLS Web Server Authentication, TLS Web Client Authentication' in text


@pytest.mark.parametrize('backend', BACKENDS)
def test_a_second_call_keeps_the_ca_and_existing_hosts(backend, tmp_path, capsys):
    out = tmp_path / 'certs'
    assert make_certs.main(['--backend', backend, '--out', str(out), 'a']) == 0
    ca, host_a = (out / 'ca.crt').read_bytes(), (out / 'a' / 'host.crt').read_bytes()
    assert make_certs.main(['--backend', backend, '--out', str(out), 'a', 'b']) == 0
    assert (out / 'ca.crt').read_bytes() == ca
    assert (out / 'a' / 'host.crt').read_bytes() == host_a
    assert handshake(out / 'a', out / 'b') == (True, True)
    assert make_certs.main(['--backend', backend, '--out', str(out), '--renew', 'a']) == 0
    assert (out / 'a' / 'host.crt').read_bytes() != host_a
    assert handshake(out / 'b', out / 'a') == (True, True)


def test_bad_host_names_exit_2(tmp_path, capsys):
    assert make_certs.main(['--out', str(tmp_path), '../etc']) == 2
    assert 'bad host name' in capsys.readouterr().err
    assert make_certs.main(['--out', str(tmp_path), 'a=300.1.1.1']) == 2

"""The graph across hosts: DDS profiles, the discovery server, and nodes started elsewhere.

Normally every node of a run is a child of run_all.py, found over localhost only. With a
DDS profile (``--dds-profile``: the shipped ``peers`` or ``tls``, or a Fast DDS XML file)
every process of the run, on this host and on the others, takes its transports and its
discovery from that profile instead (``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``,
``FASTRTPS_DEFAULT_PROFILES_FILE``); the profiles read their addresses and certificate
folder from ``AIST_DDS_*`` environment variables (Fast DDS substitutes ``${NAME}``).

- ``peers.xml``: UDP, discovery by initial peers (this host and ``AIST_DDS_PEER``).
- ``tls.xml``: TCP with TLS, discovery through a Fast DDS discovery server on
  ``AIST_DDS_SERVER`` (started by run_all.py when that address is its host's), certificates
  from ``AIST_DDS_CERTS`` (scripts/make_certs.py). Fast DDS 2.14 does not ask an incoming
  peer for its certificate, so every process also loads ``tls_openssl.cnf``
  (``OPENSSL_CONF``), which makes each TLS handshake require one signed by the CA.

Nodes named by ``--external`` are started by hand with the run's ``params.yaml`` (and the
plant nodes with ``truth.yaml`` too). The orchestrator waits for them, and ``ExternalWatch``
fails the run when one leaves the graph: its participant stopped announcing itself for
the profile's lease duration (the process, its host or the link was lost).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from aist_selfdiag.runtime.config import ConfigError

PROFILES = {'peers': 'peers.xml', 'tls': 'tls.xml'}
OPENSSL_CONF_FILE = 'tls_openssl.cnf'
SERVER_PROFILE = 'aist_discovery_server'  # the discovery server's participant profile
SERVER_BINARY = 'fast-discovery-server'
DDS_ENV_KEYS = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                'OPENSSL_CONF')
TLS_FILES = ('verify_file', 'cert_chain_file', 'private_key_file')
_VAR = re.compile(r'\$\{([A-Z_][A-Z0-9_]*)\}')


def dds_dir() -> Path:
    """The shipped profiles (package data aist_selfdiag/config/dds)."""
    return Path(__file__).resolve().parent.parent / 'config' / 'dds'


def resolve_profile(spec: str) -> Path:
    """A shipped profile by name (peers, tls) or a Fast DDS XML file."""
    if spec in PROFILES:
        return dds_dir() / PROFILES[spec]
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(f'DDS profile {spec}: no such file (shipped: '
                          f'{", ".join(PROFILES)})')
    return path.resolve()


@dataclass
class Profile:
    """What the orchestrator and the node entry points need to know of a profile."""

    path: Path
    variables: list[str]                  # ${NAME}s it reads from the environment
    tls: list[dict[str, str]] = field(default_factory=list)  # per <tls>: file key -> text
    server_address: str | None = None     # raw text of the discovery server's address

    @property
    def uses_tls(self) -> bool:
        return bool(self.tls)


def _local(tag: str) -> str:
    return tag.rsplit('}', 1)[-1]


def _children(el: ET.Element, name: str) -> list[ET.Element]:
    return [c for c in el if _local(c.tag) == name]


def read_profile(path: Path) -> Profile:
    """Parses a Fast DDS XML profile file (no substitution)."""
    try:
        text = path.read_text()
        root = ET.fromstring(text)
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(f'DDS profile {path}: {" ".join(str(exc).split())}') from None
    prof = Profile(path=path, variables=sorted(set(_VAR.findall(text))))
    for el in root.iter():
        tag = _local(el.tag)
        if tag == 'tls':
            prof.tls.append({k: (c.text or '').strip() for c in el
                             if (k := _local(c.tag)) in TLS_FILES})
        elif tag == 'participant' and el.get('profile_name') == SERVER_PROFILE:
            for loc in el.iter():
                if _local(loc.tag) in ('tcpv4', 'udpv4'):
                    addr = _children(loc, 'address')
                    if addr and addr[0].text:
                        prof.server_address = addr[0].text.strip()
                        break
    return prof


def substitute(text: str, env: Mapping[str, str]) -> str:
    """${NAME} replaced as Fast DDS does."""
    return _VAR.sub(lambda m: env.get(m.group(1), ''), text)


def dds_environment(profile: Path, env: Mapping[str, str]) -> dict[str, str]:
    """The variables every process of a run over ``profile`` gets (besides AIST_DDS_*)."""
    out = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
           'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}
    if read_profile(profile).uses_tls:
        out['OPENSSL_CONF'] = env.get('OPENSSL_CONF') or str(dds_dir() / OPENSSL_CONF_FILE)
    return out


def check_profile(profile: Path, env: Mapping[str, str]) -> Profile:
    """The profile can be used with this environment, or ConfigError (one line).

    A TLS transport whose certificate files cannot be read makes Fast DDS fall back to
    plain TCP with a warning; that is refused here, before any participant exists.
    """
    prof = read_profile(profile)
    missing = [v for v in prof.variables if not env.get(v)]
    if missing:
        raise ConfigError(f'DDS profile {profile.name} needs {", ".join(missing)} set '
                          '(README: the graph across machines)')
    for tls in prof.tls:
        if 'verify_file' not in tls:
            raise ConfigError(f'DDS profile {profile.name}: a <tls> block without '
                              'verify_file would not check its peers')
        for key, raw in tls.items():
            name = substitute(raw, env)
            if not os.access(name, os.R_OK):
                raise ConfigError(f'DDS profile {profile.name}: {key} {name} cannot be read')
    if prof.uses_tls:
        conf = env.get('OPENSSL_CONF', '')
        if not conf or not os.access(conf, os.R_OK):
            raise ConfigError(f'DDS profile {profile.name} uses TLS: OPENSSL_CONF must name '
                              f'a readable file ({dds_dir() / OPENSSL_CONF_FILE})')
    return prof


def is_local_address(address: str) -> bool:
    """True when address (an IP or a host name) is one of this host's."""
    try:
        ip = socket.gethostbyname(address)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind((ip, 0))
        return True
    except OSError:
        return False


def serves_discovery(prof: Profile, env: Mapping[str, str]) -> bool:
    """True when the profile has a discovery server and its address is this host's."""
    if prof.server_address is None:
        return False
    address = substitute(prof.server_address, env)
    return bool(address) and is_local_address(address)


def server_binary() -> str:
    """fast-discovery-server: next to this interpreter (the venv), else on PATH."""
    here = Path(sys.prefix) / 'bin' / SERVER_BINARY
    if here.is_file():
        return str(here)
    found = shutil.which(SERVER_BINARY)
    if found is None:
        raise ConfigError(f'{SERVER_BINARY} not found (it comes with Fast DDS, '
                          'ros-jazzy-rclpy[fastrtps])')
    return found


class DiscoveryServer:
    """The Fast DDS discovery server of a run, a child process ended by its PID."""

    name = 'discovery server'

    def __init__(self, profile: Path, log_dir: Path, env: dict[str, str]):
        self.log_path = log_dir / 'discovery_server.log'
        self._log = open(self.log_path, 'w')  # noqa: SIM115 - lives as long as the child
        self.cmd = [server_binary(), '-x', f'{SERVER_PROFILE}@{profile}']
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=env)
        self.pid = self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def last_error(self) -> str:
        try:
            lines = [ln.strip() for ln in self.log_path.read_text().splitlines()
                     if ln.strip()]
        except OSError:
            return ''
        return lines[-1] if lines else ''

    def stop(self) -> int | None:
        """SIGINT (it shuts down cleanly), then SIGTERM, then SIGKILL, to this PID only."""
        for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait)
                break
            except subprocess.TimeoutExpired:
                continue
        self._log.close()
        return self.proc.poll()


# After a first node is lost, how long the others of its host may take to go too: each
# process is its own participant with its own lease, the last announcement heard from each
# up to one announcement period apart (2 s in peers.xml and tls.xml).
LOSS_SETTLE_S = 3.0


class ExternalWatch:
    """The external nodes on the graph: seen, lost, or there more than once.

    A loss is reported LOSS_SETTLE_S after it is first seen, naming every node lost by
    then, so that a host that is gone is reported with all of its nodes."""

    def __init__(self, names: Iterable[str], settle_s: float = LOSS_SETTLE_S):
        self.names = tuple(names)
        self.seen: set[str] = set()
        self.settle_s = float(settle_s)
        self._first_loss: float | None = None

    def update(self, node_names: Iterable[str], now: float | None = None) -> str:
        """Takes the graph's node names (at monotonic time now); a failure message, or ''
        while all is well (or a loss is still settling)."""
        now = time.monotonic() if now is None else now
        counts = Counter(node_names)
        twice = [n for n in self.names if counts[n] > 1]
        if twice:
            return (f'external node {twice[0]} is on the graph {counts[twice[0]]} times '
                    '(started twice?)')
        self.seen.update(n for n in self.names if counts[n])
        lost = [n for n in self.names if n in self.seen and not counts[n]]
        if not lost:
            self._first_loss = None
            return ''
        if self._first_loss is None:
            self._first_loss = now
        if now - self._first_loss < self.settle_s:
            return ''
        return (f'external node{"s" if len(lost) > 1 else ""} {", ".join(lost)} lost: '
                'no longer on the graph (its process, host or link is gone)')

    def missing(self) -> list[str]:
        """External nodes not seen on the graph yet."""
        return [n for n in self.names if n not in self.seen]


def environment_lines(spec: str, env: Mapping[str, str] | None = None) -> list[str]:
    """'export NAME=value' lines for a shell on a host that joins a run over a profile."""
    env = os.environ if env is None else env
    profile = resolve_profile(spec)
    prof = read_profile(profile)
    lines = [f'export {k}={v}' for k, v in dds_environment(profile, env).items()]
    lines += [f'export {v}=...  # set this' for v in prof.variables if not env.get(v)]
    return lines


def main(argv: list[str] | None = None) -> int:
    """python -m aist_selfdiag.runtime.external env PROFILE: the shell lines to export."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2 or args[0] != 'env':
        print('usage: python -m aist_selfdiag.runtime.external env peers|tls|FILE',
              file=sys.stderr)
        return 2
    try:
        print('\n'.join(environment_lines(args[1])))
    except ConfigError as exc:
        print(f'external: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())

"""Network namespaces for tests of the graph across hosts (root and iproute2 needed).

Each ``Host`` is a network namespace of its own with loopback up; ``NetnsLab`` joins its
hosts by veth pairs to a bridge in one more namespace (the "switch"), on a private /24
picked from 10.213.0.0/16 that no interface of this machine uses. Everything is created
under names with this process's PID and removed by ``close()`` (namespaces, and with them
their interfaces), also after a failed test. No traffic leaves the namespaces: they have
no route to the outside.
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = ROOT / '.venv' / 'bin'


def ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = ['ip', *args] if ns is None else ['ip', 'netns', 'exec', ns, 'ip', *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=30)


def available() -> str:
    """'' when namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return 'network namespaces need root'
    if shutil.which('ip') is None:
        return 'iproute2 (ip) not installed'
    name = f'aistprobe{os.getpid()}'
    try:
        ip('netns', 'add', name)
    except subprocess.CalledProcessError as exc:
        return f'ip netns add failed: {exc.stderr.strip()}'
    ip('netns', 'del', name, check=False)
    return ''


def _free_subnet() -> str:
    """'10.213.N' with no address of this machine's namespace in 10.213.N.0/24."""
    used = ip('-4', '-o', 'addr').stdout
    choices = list(range(1, 255))
    random.Random(os.getpid()).shuffle(choices)
    for n in choices:
        if f' 10.213.{n}.' not in used:
            return f'10.213.{n}'
    raise RuntimeError('no free 10.213.N.0/24')


class Host:
    """One namespace on the lab's link: its name, address and veth (in the switch)."""

    def __init__(self, name: str, address: str, port: str):
        self.name = name
        self.address = address
        self.port = port  # its veth's other end, on the switch's bridge

    def popen(self, argv: Sequence[str], env: dict[str, str], log: Path) -> subprocess.Popen:
        """A process in this namespace, output to log (ended by its PID: see stop)."""
        f = open(log, 'w')  # noqa: SIM115 - closed by the caller's stop()
        proc = subprocess.Popen(['ip', 'netns', 'exec', self.name, *argv], env=env,
                                stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                cwd=ROOT)
        proc.log_file = f  # type: ignore[attr-defined]
        return proc


class NetnsLab:
    """Hosts in namespaces of their own, on one switched link that can be cut per host."""

    def __init__(self) -> None:
        self.tag = f'aist{os.getpid() % 100000}'
        self.switch = f'{self.tag}sw'
        self.namespaces: list[str] = []
        self.subnet = _free_subnet()
        self.hosts: dict[str, Host] = {}
        self._add_ns(self.switch)
        ip('link', 'add', 'br0', 'type', 'bridge', ns=self.switch)
        ip('link', 'set', 'br0', 'up', ns=self.switch)

    def _add_ns(self, name: str) -> None:
        ip('netns', 'add', name)
        self.namespaces.append(name)
        ip('link', 'set', 'lo', 'up', ns=name)

    def add_host(self, label: str) -> Host:
        """A namespace with address SUBNET.(k+1)/24 on the link."""
        k = len(self.hosts) + 1
        name = f'{self.tag}{label}'
        self._add_ns(name)
        port = f'p{k}'
        # Both ends made in the switch namespace, then one moved to the host.
        ip('link', 'add', port, 'type', 'veth', 'peer', 'name', 'eth0', ns=self.switch)
        ip('link', 'set', 'eth0', 'netns', name, ns=self.switch)
        ip('link', 'set', port, 'master', 'br0', ns=self.switch)
        ip('link', 'set', port, 'up', ns=self.switch)
        address = f'{self.subnet}.{k + 1}'
        ip('addr', 'add', f'{address}/24', 'dev', 'eth0', ns=name)
        ip('link', 'set', 'eth0', 'up', ns=name)
        host = Host(name, address, port)
        self.hosts[label] = host
        return host

    def cut(self, label: str) -> None:
        """Takes a host's link down (at the switch: the host sees its carrier go)."""
        ip('link', 'set', self.hosts[label].port, 'down', ns=self.switch)

    def close(self) -> None:
        """Removes every namespace made here (their interfaces go with them)."""
        for name in reversed(self.namespaces):
            ip('netns', 'del', name, check=False)
        self.namespaces.clear()


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> int | None:
    """SIGINT, then SIGTERM, then SIGKILL to this process; its log closed."""
    import signal

    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0),
                      (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        try:
            proc.send_signal(sig)
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            break
    log = getattr(proc, 'log_file', None)
    if log is not None:
        log.close()
    return proc.poll()

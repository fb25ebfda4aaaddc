"""Network namespaces for tests of the graph across hosts (root and iproute2 needed).

Each ``Host`` is a network namespace of its own with loopback up; ``NetnsLab`` joins its
hosts by veth pairs to a bridge in one more namespace (the "switch"), on a private /24
picked from 10.213.0.0/16 that no interface of this machine uses. Everything is created
under names with this process's PID (and a count) and removed by ``close()``
(namespaces, and with them their interfaces), also after a failed test. No traffic
leaves the namespaces: they have no route to the outside.
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import time
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = ROOT / '.venv' / 'bin'
PY = str(VENV_BIN / 'python')
EXTERNAL = ('calibrator', 'noise_estimator')  # on host b; the rest of the graph on a
STRIP = ('ROS_', 'FASTRTPS_', 'FASTDDS_', 'AIST_DDS_', 'OPENSSL_CONF', 'RMW_',
         '_ROS_WHEELS_BOOTSTRAP_COMPLETE')


def ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = ['ip', *args] if ns is None else ['ip', 'netns', 'exec', ns, 'ip', *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=30)


@lru_cache(maxsize=1)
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

    made = 0  # labs made by this process (their names differ)

    def __init__(self) -> None:
        NetnsLab.made += 1
        self.tag = f'aist{os.getpid() % 100000}n{NetnsLab.made}'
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


# --- a run split over two hosts ------------------------------------------------------------
def clean_env(**extra: str) -> dict[str, str]:
    """This environment without any ROS or DDS setting, plus extra."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(STRIP)}
    env.update(extra)
    return env


def free_domain() -> int:
    """A ROS_DOMAIN_ID no other run holds now (released at once: the run takes it)."""
    from aist_selfdiag.runtime.processes import DomainLease

    lease = DomainLease()
    dom = lease.domain_id
    lease.release()
    return dom


def log_tail(path: Path, n: int = 5) -> str:
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-n:])
    except OSError:
        return ''


class Lab:
    """A NetnsLab and every process started in it, all ended by close()."""

    def __init__(self, tmp: Path):
        self.net = NetnsLab()
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []

    def start(self, host: Host, argv: list[str], env: dict[str, str],
              log: str) -> subprocess.Popen:
        p = host.popen(argv, env, self.tmp / log)
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in reversed(self.procs):
            stop(p)
        self.net.close()

    def peers_envs(self) -> tuple[dict[str, str], dict[str, str]]:
        """Hosts a and b; a's environment for run_all.py --dds-profile peers and b's for
        its nodes (what `external env peers` prints, with the other host's address)."""
        from aist_selfdiag.runtime.external import dds_dir

        a, b = self.net.add_host('a'), self.net.add_host('b')
        env_a = clean_env(AIST_DDS_PEER=b.address)
        env_b = clean_env(AIST_DDS_PEER=a.address,
                          ROS_AUTOMATIC_DISCOVERY_RANGE='SYSTEM_DEFAULT',
                          FASTRTPS_DEFAULT_PROFILES_FILE=str(dds_dir() / 'peers.xml'))
        return env_a, env_b

    def split_run(self, out: Path, run_args: list[str], env_a: dict[str, str],
                  env_b: dict[str, str], wait_s: float = 120.0) -> tuple[subprocess.Popen,
                                                                         int]:
        """run_all.py on host a waiting for EXTERNAL, those started on host b (the
        console-script entry points) once the run has written params.yaml. Returns the
        run's process (output in run_all.log) and its domain id."""
        a, b = self.net.hosts['a'], self.net.hosts['b']
        dom = free_domain()
        run = self.start(a, [PY, 'scripts/run_all.py', '--no-progress', '--no-figures',
                             '--out', str(out),
                             '--external', ','.join(EXTERNAL), '--external-wait',
                             f'{wait_s:g}', '--domain-id', str(dom), *run_args], env_a,
                         'run_all.log')
        deadline = time.monotonic() + wait_s
        while not (out / 'params.yaml').exists():
            if run.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('no params.yaml: ' + log_tail(self.tmp / 'run_all.log'))
            time.sleep(0.1)
        for name in EXTERNAL:
            self.start(b, [str(VENV_BIN / name), '--ros-args', '--params-file',
                           str(out / 'params.yaml')],
                       {**env_b, 'ROS_DOMAIN_ID': str(dom)}, f'{name}.log')
        return run, dom


def split_quick_seed7(tmp: Path, out: Path) -> subprocess.CompletedProcess:
    """The quick scenario, seed 7, across hosts a and b over peers.xml, to the end; its
    exit code and run_all.py's output (stderr), as run_all() gives them."""
    lab = Lab(tmp)
    try:
        env_a, env_b = lab.peers_envs()
        run, _ = lab.split_run(out, ['--scenario', 'quick', '--seed', '7',
                                     '--dds-profile', 'peers'], env_a, env_b)
        code = run.wait(600)
    finally:
        lab.close()
    text = (tmp / 'run_all.log').read_text(errors='replace')
    return subprocess.CompletedProcess(run.args, code, '', text)

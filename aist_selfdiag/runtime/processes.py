"""Child processes of a run: a private DDS domain, node start-up, and ending them by PID."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LOCK_DIR = Path(tempfile.gettempdir()) / 'aist_selfdiag-domains'
# Writers' heartbeat 0.1 s (see the file); an environment's own profile is kept.
LOCAL_DDS_PROFILE = Path(__file__).resolve().parent.parent / 'config' / 'dds' / 'local.xml'
DOMAIN_IDS = range(1, 101)  # Fast DDS on Linux: 0..101 (port arithmetic); 0 left alone
# Start the composed graph as a fork of this process instead of a new interpreter: set by
# a campaign's warm start (campaign.warm), whose process has the node modules loaded and
# has not started rclpy, so the graph skips its imports. The same code runs either way.
FORK_COMPOSED = False


class DomainLease:
    """An exclusive ROS_DOMAIN_ID for one run, held by an flock'ed file while it lives."""

    def __init__(self, requested: int | None = None):
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        order = [requested] if requested is not None else \
            [DOMAIN_IDS[(os.getpid() + i) % len(DOMAIN_IDS)] for i in range(len(DOMAIN_IDS))]
        for dom in order:
            f = open(LOCK_DIR / f'{dom}.lock', 'w')  # noqa: SIM115 - held for the lease
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            self.domain_id = dom
            self._file = f
            return
        raise RuntimeError('no free ROS_DOMAIN_ID (all 1..100 are in use by other runs)')

    def env(self) -> dict[str, str]:
        """Environment for every process of the run."""
        env = dict(os.environ)
        env['ROS_DOMAIN_ID'] = str(self.domain_id)
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
        env.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(LOCAL_DDS_PROFILE))
        env['PYTHONUNBUFFERED'] = '1'
        return env

    def release(self) -> None:
        self._file.close()


class NodeProcess:
    """One node of the graph in its own Python process."""

    def __init__(self, name: str, params_files: Path | list[Path], log_dir: Path,
                 env: dict[str, str], composed: tuple[str, ...] = ()):
        """Node ``name`` in its own process; with composed, those nodes in one (``name``).

        params_files: one ROS params file or several, loaded in order (the nominal
        parameters, then for plant nodes the truth file).
        """
        self.name = name
        self.log_path = log_dir / f'{name}.log'
        self._log = open(self.log_path, 'w')  # noqa: SIM115 - lives as long as the child
        files = [params_files] if isinstance(params_files, Path) else list(params_files)
        self.params_files = files
        args = [a for f in files for a in ('--params-file', str(f))]
        if composed:
            cmd = [sys.executable, '-m', 'aist_selfdiag.runtime.composed', ','.join(composed),
                   '--ros-args', *args]
        else:
            cmd = [sys.executable, '-m', f'aist_selfdiag.nodes.{name}', '--ros-args', *args,
                   '-r', f'__node:={name}']
        self.cmd = cmd
        if composed and FORK_COMPOSED:
            self.proc = ForkedGraph(cmd, self._log, env)
        else:
            self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, env=env)
        self.pid = self.proc.pid

        self.usage: dict[str, float] | None = None
        self.peak_rss_mb = 0.0
        self.start_cpu_s: float | None = None

    def sample_peak_rss(self) -> None:
        """Record the process's own peak RSS (VmHWM, since its exec) while it runs.

        The rusage of a reaped child is no good for this: a forked child starts with its
        parent's high-water mark.
        """
        try:
            for line in Path(f'/proc/{self.pid}/status').read_text().splitlines():
                if line.startswith('VmHWM:'):
                    self.peak_rss_mb = max(self.peak_rss_mb, int(line.split()[1]) / 1024.0)
                    return
        except OSError:
            pass

    def sample_start_cpu(self) -> None:
        """CPU seconds used so far (start-up: imports, discovery), once the node is ready."""
        try:
            fields = Path(f'/proc/{self.pid}/stat').read_text().rsplit(')', 1)[1].split()
            self.start_cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
        except (OSError, IndexError, ValueError):
            pass

    def poll(self) -> int | None:
        """Exit code once the process has ended (reaped with its resource usage)."""
        if self.proc.returncode is not None:
            return self.proc.returncode
        try:
            pid, status, ru = os.wait4(self.pid, os.WNOHANG)
        except ChildProcessError:
            return self.proc.poll()
        if pid == 0:
            return None
        self.proc.returncode = os.waitstatus_to_exitcode(status)
        self.usage = {'cpu_s': ru.ru_utime + ru.ru_stime,
                      'wakeups': ru.ru_nvcsw, 'preempted': ru.ru_nivcsw}
        return self.proc.returncode

    def wait(self, timeout: float) -> int | None:
        """Wait up to timeout seconds for the process to end."""
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() > deadline:
                return None
            time.sleep(0.02)
        return self.proc.returncode

    def last_error(self) -> str:
        """The last non-empty line of the node's log, for one-line failure messages."""
        try:
            lines = [ln.strip() for ln in self.log_path.read_text().splitlines() if ln.strip()]
        except OSError:
            return ''
        return lines[-1] if lines else ''

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL to this PID only, until it has exited.

        Each is followed by SIGCONT, so a stopped (stalled) process ends too.
        """
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0),
                          (signal.SIGKILL, 3.0)):
            if self.poll() is not None:
                break
            try:
                os.kill(self.pid, sig)
                os.kill(self.pid, signal.SIGCONT)  # a stopped process handles it only then
            except ProcessLookupError:
                break
            if self.wait(wait) is not None:
                break
        self._log.close()
        return self.poll()


class ForkedGraph:
    """The composed graph (``runtime.composed``) in a fork of this process, with what a
    Popen of ``cmd`` would give: pid, returncode, poll(). The child takes the environment
    and the log as stdout and stderr, runs composed.main with cmd's arguments, shows cmd
    as its title (ps) and exits with its code; it never returns into the caller's stack."""

    def __init__(self, cmd: list[str], log, env: dict[str, str]):
        from setproctitle import setproctitle

        from aist_selfdiag.runtime import composed

        sys.stdout.flush()
        sys.stderr.flush()
        self.returncode: int | None = None
        self.pid = os.fork()
        if self.pid:
            return
        code = 1
        try:
            setproctitle(' '.join(cmd))  # before the environment changes (its memory)
            for sig in (signal.SIGINT, signal.SIGTERM):  # run_nodes sets its own
                signal.signal(sig, signal.SIG_DFL)
            os.environ.clear()
            os.environ.update(env)
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.dup2(log.fileno(), 1)
            os.dup2(log.fileno(), 2)
            sys.stdout = open(1, 'w', buffering=1, closefd=False)  # noqa: SIM115
            sys.stderr = open(2, 'w', buffering=1, closefd=False)  # noqa: SIM115
            sys.argv = [composed.__file__, *cmd[3:]]
            try:
                composed.main()
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        except BaseException as exc:  # noqa: BLE001 - the child must not return
            print(f'graph: {type(exc).__name__}: {exc}', file=sys.stderr)
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode


def wait_all(procs: list[NodeProcess], timeout: float) -> None:
    """Wait for every process to exit on its own, up to timeout seconds in total."""
    deadline = time.monotonic() + timeout
    for p in procs:
        p.wait(max(0.0, deadline - time.monotonic()))

"""
Two hosts on one machine: two network namespaces joined by a veth pair (test helper, not product code).

``TwoHosts`` creates the namespaces ``dsm2h-<pid>-<n>-a`` / ``-b`` (host A and host B), one veth pair between
them with a private /29 (A .1, B .2; .3 is left unassigned: an address that does not answer), and ``lo`` up in
each (Fast DDS's LOCALHOST range needs it).  Nothing is routed out of the namespaces: the veth pair is their only
link besides their own loopback.

Every process is started with conftest.NodeProcess behind ``ip netns exec NS`` (same pid, so signals reach the
node itself) with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (from the test session's environment, with its
ROS_DOMAIN_ID) and ROS_STATIC_PEERS = the other host's veth address: unicast discovery only, no multicast.  The
nodes get all of it from the environment, as on a real rig.

``close()`` (the ``two_hosts`` fixture calls it, also when the test failed) stops the processes it started
(SIGINT, then SIGKILL), kills whatever still runs inside either namespace (``ip netns pids``), and deletes the
namespaces, which deletes the veth pair with them.  Namespaces left by a run that was killed (their pid no longer
exists) are removed when the next one starts.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import time

from conftest import NodeProcess
from dsmfnnc_ros.proc import stop_processes

PREFIX = 'dsm2h-'
PROBE = str(Path(__file__).resolve().parent / 'netns_probe.py')
_count = [0]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=10)
    if check and r.returncode != 0:
        raise RuntimeError(f'ip {" ".join(args)}: {r.stderr.strip() or r.returncode}')
    return r


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None if they can)."""
    if shutil.which('ip') is None:
        return 'iproute2 (ip) not found'
    if os.geteuid() != 0:
        return 'network namespaces need root'
    return None


def _netns_names() -> list[str]:
    r = _ip('netns', 'list', check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


def _kill_inside(ns: str) -> None:
    r = _ip('netns', 'pids', ns, check=False)
    for pid in r.stdout.split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass


def _delete(ns: str) -> None:
    _kill_inside(ns)
    for _ in range(50):             # killed processes leave the namespace once reaped
        if not _ip('netns', 'pids', ns, check=False).stdout.split():
            break
        time.sleep(0.05)
    _ip('netns', 'del', ns, check=False)


def remove_stale() -> None:
    """Delete the namespaces of earlier runs whose process no longer exists."""
    for ns in _netns_names():
        if not ns.startswith(PREFIX):
            continue
        try:
            pid = int(ns[len(PREFIX):].split('-')[0])
        except ValueError:
            continue
        if pid != os.getpid() and not Path(f'/proc/{pid}').exists():
            _delete(ns)


class JsonLines:
    """The JSON lines a NodeProcess wrote to its log so far (read incrementally; other lines skipped)."""

    def __init__(self, proc: NodeProcess):
        self.proc = proc
        self._pos = 0
        self._rest = ''
        self.items: list[dict] = []

    def read(self) -> list[dict]:
        self.proc._log.flush()
        with open(self.proc._log.name) as f:
            f.seek(self._pos)
            chunk = f.read()
            self._pos = f.tell()
        lines = (self._rest + chunk).split('\n')
        self._rest = lines.pop()
        for line in lines:
            if line.startswith('{'):
                try:
                    self.items.append(json.loads(line))
                except ValueError:
                    pass
        return self.items

    def topic(self, name: str) -> list[dict]:
        return [e for e in self.read() if e.get('topic') == name]


class Host:
    def __init__(self, label: str, ns: str, dev: str, addr: str, peer: str):
        self.label, self.ns, self.dev, self.addr, self.peer = label, ns, dev, addr, peer

    @property
    def prefix(self) -> list[str]:
        return ['ip', 'netns', 'exec', self.ns]


class TwoHosts:
    def __init__(self):
        remove_stale()
        _count[0] += 1
        n = _count[0]
        tag = f'{os.getpid()}-{n}'
        net = f'10.211.{(os.getpid() + n) % 250}'
        self.net = net
        self.a = Host('A', f'{PREFIX}{tag}-a', f'v{os.getpid()}x{n}a', f'{net}.1', f'{net}.2')
        self.b = Host('B', f'{PREFIX}{tag}-b', f'v{os.getpid()}x{n}b', f'{net}.2', f'{net}.1')
        self.unanswered = f'{net}.3'
        self.procs: list[NodeProcess] = []
        self._made: list[str] = []
        try:
            for h in (self.a, self.b):
                _ip('netns', 'add', h.ns)
                self._made.append(h.ns)
            # the pair is made directly inside the two namespaces: nothing of it ever sits in the root namespace
            _ip('link', 'add', self.a.dev, 'netns', self.a.ns, 'type', 'veth', 'peer', 'name', self.b.dev,
                'netns', self.b.ns)
            for h in (self.a, self.b):
                _ip('-n', h.ns, 'link', 'set', 'lo', 'up')
                _ip('-n', h.ns, 'addr', 'add', f'{h.addr}/29', 'dev', h.dev)
                _ip('-n', h.ns, 'link', 'set', h.dev, 'up')
            # a participant made before the veth is operational (carrier on both ends) announces no locator on
            # it and is never reached from the other host (seen here: no match at all)
            self.wait_operational()
        except BaseException:
            self.close()
            raise

    def operational(self) -> bool:
        return all(' UP ' in _ip('-n', h.ns, '-br', 'link', 'show', 'dev', h.dev).stdout + ' '
                   for h in (self.a, self.b))

    def wait_operational(self, timeout: float = 5.0) -> float:
        """Wait until both ends of the veth pair are operationally up; returns time.monotonic() then."""
        end = time.monotonic() + timeout
        while not self.operational():
            if time.monotonic() > end:
                raise RuntimeError(f'veth pair not up within {timeout} s')
            time.sleep(0.005)
        return time.monotonic()

    def ip(self, which: str, *args: str) -> None:
        """Run ``ip ARGS`` in host ``which``'s namespace (raises with ip's message on failure)."""
        _ip('-n', self.host(which).ns, *args)

    def neigh(self, which: str, name: str, value: int | None = None) -> int:
        """Return net.ipv4.neigh.<dev>.<name> of host ``which``'s veth end (a per-namespace setting), set to value."""
        h = self.host(which)
        path = f'/proc/sys/net/ipv4/neigh/{h.dev}/{name}'
        script = f'cat {path}' if value is None else f'echo {int(value)} > {path} && cat {path}'
        r = subprocess.run([*h.prefix, 'sh', '-c', script], capture_output=True, text=True, timeout=10, check=True)
        return int(r.stdout)

    def arp_retrans_s(self, which: str = 'A') -> float:
        """Return the ARP retransmit interval of host ``which``'s veth end (net.ipv4.neigh.<dev>.retrans_time_ms)."""
        return self.neigh(which, 'retrans_time_ms') * 1e-3

    def host(self, which: str) -> Host:
        return self.a if which.upper() == 'A' else self.b

    def env(self, which: str, peer: str | None = None) -> dict[str, str]:
        """Return the discovery environment of a process in host ``which`` (static peer: the other host or ``peer``)."""
        h = self.host(which)
        return {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': peer or h.peer}

    def start(self, which: str, exe: str, params_file=None, params=None, ros_args=None, cli_args=None,
              peer: str | None = None, nice: int = 0) -> NodeProcess:
        """Start ``exe`` (a conftest.MODULES name or a script path) in host ``which``."""
        p = NodeProcess(exe, params_file, params, ros_args, cli_args, prefix=self.host(which).prefix,
                        env=self.env(which, peer))
        self.procs.append(p)
        if nice:
            try:
                os.setpriority(os.PRIO_PROCESS, p.proc.pid, nice)
            except OSError:
                pass
        return p

    def probe(self, which: str, *topics: tuple[str, str], peer: str | None = None, name: str = 'twohost_probe',
              extra: list[str] | None = None) -> JsonLines:
        """Start netns_probe.py in host ``which`` recording ``topics`` ((name, kind), ...); returns its JSON lines."""
        args = [a for name_kind in topics for a in ('--topic', *name_kind)] + ['--name', name] + (extra or [])
        return JsonLines(self.start(which, PROBE, cli_args=args, peer=peer))

    def set_link(self, up: bool) -> float:
        """Set host A's end of the veth pair up or down; returns time.monotonic() right after the change."""
        self.ip('A', 'link', 'set', self.a.dev, 'up' if up else 'down')
        return time.monotonic()

    def close(self) -> None:
        stop_processes([p.proc for p in self.procs])
        for ns in self._made:
            _delete(ns)
        self._made = []

    def outputs(self, tail: int = 3000) -> str:
        """Return the last ``tail`` characters each process wrote, its JSON lines left out."""
        def text(p):
            return '\n'.join(line for line in p.output().splitlines() if not line.startswith('{'))[-tail:]
        return '\n'.join(f'----- {Path(p.exe).stem} in {p.cmd[3]} -----\n{text(p)}' for p in self.procs)

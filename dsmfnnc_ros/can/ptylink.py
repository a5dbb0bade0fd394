"""
A serial "CAN cable" between two processes without hardware: two pseudo-terminals and a relay.

Each end is a pty whose slave side is reached through a stable symlink (``<dir>/rig``,
``<dir>/bridge``); open them with python-can's ``serial`` interface
(``interface: serial, channel: <dir>/bridge``).  The relay copies bytes both ways.  For fault tests
an end can be *broken* (``vanish``: its pty is closed and the symlink removed, as when a USB adapter
is unplugged; ``silence``: bytes are dropped both ways) and *restored* (a new pty behind the same
symlink).  ``inject(end, data)`` writes raw bytes toward that end's opener, between whole frames of
python-can's serial framing (0xAA, 4 B timestamp, 1 B DLC, 4 B id, data, 0xBB).

Command line (for rehearsing by hand):  ``python -m dsmfnnc_ros.can.ptylink --dir /tmp/seesaw_link``
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import select
import signal
import struct
import sys
import threading
import time
import tty

ENDS = ('rig', 'bridge')


def serial_frame(arbitration_id: int, data: bytes, dlc: int | None = None, timestamp_ms: int = 0) -> bytes:
    """Bytes of one frame in python-can's ``serial`` framing (for injecting test frames)."""
    dlc = len(data) if dlc is None else dlc
    return (b'\xaa' + struct.pack('<I', timestamp_ms & 0xFFFFFFFF) + bytes([dlc & 0xFF])
            + struct.pack('<I', arbitration_id) + bytes(data) + b'\xbb')


class _End:
    def __init__(self, name: str, link_path: Path):
        self.name = name
        self.link_path = link_path
        self.master = self.slave = None
        self.pending = bytearray()   # bytes read from this end, not yet forwarded as whole frames
        self.inject = bytearray()    # bytes queued toward this end's opener
        self.dropped = 0

    def open(self) -> None:  # noqa: A003
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)       # no echo, no line discipline, before anyone opens it
        os.set_blocking(self.master, False)
        tmp = self.link_path.with_name(self.link_path.name + '.tmp')
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.link_path)
        self.pending.clear()

    def close(self) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self.slave = None
        try:
            if self.link_path.is_symlink():
                self.link_path.unlink()
        except OSError:
            pass

    def write(self, data: bytes) -> None:
        if self.master is None or not data:
            self.dropped += len(data)
            return
        try:
            n = os.write(self.master, data)
            if n < len(data):
                self.dropped += len(data) - n
        except (BlockingIOError, OSError):
            self.dropped += len(data)      # nobody reading: a real line loses the bytes too


def _split_frames(buf: bytearray) -> list[bytes]:
    """Take whole serial-framed frames (or single non-frame bytes) off the front of buf."""
    out = []
    while buf:
        if buf[0] != 0xAA:
            out.append(bytes(buf[:1]))
            del buf[:1]
            continue
        if len(buf) < 6:
            break
        dlc = buf[5]
        n = 11 + min(dlc, 8) if dlc <= 8 else 1
        if len(buf) < n:
            break
        out.append(bytes(buf[:n]))
        del buf[:n]
    return out


class PtyLink:
    """Two ptys joined by a relay thread.  Use as a context manager or call start()/close()."""

    def __init__(self, directory: str | os.PathLike):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.ends = {name: _End(name, self.dir / name) for name in ENDS}
        self.silenced = False
        self.relayed = dict.fromkeys(ENDS, 0)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def path(self, end: str) -> str:
        return str(self.ends[end].link_path)

    def start(self) -> 'PtyLink':
        for e in self.ends.values():
            e.open()
        self._thread = threading.Thread(target=self._run, name='ptylink', daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            for e in self.ends.values():
                e.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # -- faults -------------------------------------------------------------------------------------
    def break_link(self, end: str = 'bridge', mode: str = 'vanish') -> None:
        if mode == 'vanish':
            with self._lock:
                self.ends[end].close()
        elif mode == 'silence':
            self.silenced = True
        else:
            raise ValueError(f'mode must be vanish or silence, got {mode!r}')

    def restore(self, end: str = 'bridge') -> None:
        with self._lock:
            e = self.ends[end]
            if e.master is None:
                e.open()
            self.silenced = False

    def inject(self, end: str, data: bytes) -> None:
        """Queue raw bytes toward ``end``'s opener (delivered between whole relayed frames)."""
        with self._lock:
            self.ends[end].inject += data

    # -- relay --------------------------------------------------------------------------------------
    def _run(self) -> None:
        a, b = self.ends['rig'], self.ends['bridge']
        while not self._stop.is_set():
            with self._lock:
                fds = {e.master: e for e in (a, b) if e.master is not None}
            if not fds:
                time.sleep(0.01)
                continue
            try:
                ready, _, _ = select.select(list(fds), [], [], 0.01)
            except (OSError, ValueError):
                continue
            with self._lock:
                for fd in ready:
                    src = fds[fd]
                    if src.master != fd:
                        continue
                    try:
                        data = os.read(fd, 65536)
                    except (BlockingIOError, InterruptedError):
                        continue
                    except OSError:
                        data = b''       # EIO: nobody has the slave open
                    if not data:
                        continue
                    dst = b if src is a else a
                    if self.silenced:
                        continue
                    src.pending += data
                    frames = _split_frames(src.pending)
                    if frames:
                        blob = b''.join(frames)
                        self.relayed[dst.name] += len(blob)
                        dst.write(blob)
                        if dst.inject:
                            dst.write(bytes(dst.inject))
                            dst.inject.clear()
                for e, other in ((a, b), (b, a)):   # injections toward an end with no frame in flight
                    if e.inject and not other.pending:
                        e.write(bytes(e.inject))
                        e.inject.clear()


class PtyLinkProcess:
    """
    The same link run in its own process (``python -m dsmfnnc_ros.can.ptylink --control``).

    Run in its own process so that the relay does not share a GIL or a scheduling priority with the caller; controlled
    by lines on its stdin.  Same methods as PtyLink.  ``fifo_priority``: SCHED_FIFO for all its threads once it runs
    (where allowed), so that the stand-in for a CAN cable is not slower than the loop's real-time threads.
    """

    def __init__(self, directory: str | os.PathLike, nice: int = 0, python: str = sys.executable,
                 env: dict | None = None, fifo_priority: int = 0):
        import subprocess
        self.dir = Path(directory)
        self.proc = subprocess.Popen([python, '-m', 'dsmfnnc_ros.can.ptylink', '--dir', str(self.dir), '--control'],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        if nice:
            try:
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, nice)
            except OSError:
                pass
        line = self.proc.stdout.readline()
        if fifo_priority:            # the cable is hardware: above every thread of the loop (where allowed)
            for tid in os.listdir(f'/proc/{self.proc.pid}/task'):
                try:
                    os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(fifo_priority))
                except OSError:
                    break
        if not line.startswith('ready'):
            self.proc.kill()
            raise RuntimeError(f'ptylink did not start: {line!r}')
        self._lock = threading.Lock()

    def path(self, end: str) -> str:
        return str(self.dir / end)

    def _cmd(self, text: str) -> None:
        with self._lock:
            self.proc.stdin.write(text + '\n')
            self.proc.stdin.flush()
            reply = self.proc.stdout.readline().strip()
        if reply != 'ok':
            raise RuntimeError(f'ptylink: {text.split()[0]}: {reply}')

    def break_link(self, end: str = 'bridge', mode: str = 'vanish') -> None:
        self._cmd(f'break {end} {mode}')

    def restore(self, end: str = 'bridge') -> None:
        self._cmd(f'restore {end}')

    def inject(self, end: str, data: bytes) -> None:
        self._cmd(f'inject {end} {data.hex()}')

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(5)
            except Exception:  # noqa: BLE001
                self.proc.kill()
                self.proc.wait(5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _control(link: PtyLink) -> None:
    """Serve 'break END MODE' / 'restore END' / 'inject END HEX' lines from stdin until EOF."""
    print('ready', flush=True)
    for line in sys.stdin:
        parts = line.split()
        try:
            if parts[0] == 'break':
                link.break_link(parts[1], parts[2] if len(parts) > 2 else 'vanish')
            elif parts[0] == 'restore':
                link.restore(parts[1])
            elif parts[0] == 'inject':
                link.inject(parts[1], bytes.fromhex(parts[2]))
            else:
                raise ValueError(f'unknown command {parts[0]!r}')
            print('ok', flush=True)
        except (IndexError, KeyError, ValueError) as exc:
            print(f'error {exc}', flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='ptylink', description='two ptys joined by a relay: a serial CAN '
                                 'cable for rig_emulator <-> can_bridge (python-can interface "serial")')
    ap.add_argument('--dir', default='/tmp/seesaw_link', help='directory for the rig and bridge symlinks')
    ap.add_argument('--control', action='store_true', help='take break/restore/inject commands on stdin '
                    '(one per line) and stop at EOF')
    args = ap.parse_args(argv)
    link = PtyLink(args.dir).start()
    if args.control:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _control(link)
        link.close()
        return 0
    print(f'rig end:    {link.path("rig")}\nbridge end: {link.path("bridge")}\nCtrl-C to stop', flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    stop.wait()
    link.close()
    return 0


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())

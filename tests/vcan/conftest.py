"""The vcan suite: the gateway on real SocketCAN, as separate processes, with can-utils as peers.

Every test module here sets ``pytestmark = pytest.mark.vcan``.  Run it with ``make test-vcan`` (in a
QEMU guest when the host kernel has no CAN, see docs/vcan-vm.md), or by hand::

    vcan_setup/vcan-run -- env LOADERHIL_TEST_INTERFACE=socketcan LOADERHIL_TEST_CHANNEL=vcan0 \\
        /work/main/.venv/bin/python -m pytest -m vcan -p no:cacheprovider -rfEs tests/vcan

Gating (fixture ``vcan_channel``, autouse for every test in this directory):

* the channel (``LOADERHIL_TEST_CHANNEL``, default ``vcan0``) must accept a bound ``CAN_RAW`` socket, be
  up, and ``candump``/``cansend``/``cangen`` must be on PATH;
* if not, and ``LOADERHIL_TEST_INTERFACE=socketcan`` is set (``make test-vcan`` sets it), every test
  **fails** with the reason: the mandatory suite cannot pass by skipping;
* otherwise (a plain ``pytest`` on a machine without CAN) every test is **skipped** with the reason.

Processes (``loaderhil emulate-ecm``, ``loaderhil run``, candump, cangen, cansend) run in their own
process groups with stdout/stderr in files under the test's ``tmp_path``; every one is waited for
with a timeout and killed in the fixture finalizers, so nothing outlives a test or hangs the suite.

The guest has two vCPUs (one with ``vcan-run`` alone) for the gateway (SCHED_FIFO 50), the emulator,
candump, cangen and pytest, and under host load each vCPU gets only part of a core.  What the suite
gives it, and how it scales (docs/vcan-vm.md, "Pace"):

* ``make test-vcan`` boots the guest with two vCPUs: the gateway (SCHED_FIFO 50) pins itself to the
  last, the emulator (SCHED_FIFO 40, ``Proc.realtime``) goes to CPU 0 with candump, cangen and pytest;
* no process spins: the gateway runs ``--strategy sleep`` at 100 Hz, the emulator
  ``--rate-hz 100 --strategy sleep`` (``GUEST_EMULATOR_ARGS``);
* ``pace`` (module fixture) runs a calibrated pure-Python loop and compares it with the quiet guest
  (``REF_CALIBRATION_S``): ``pace.slowness`` (>= 1) scales every wait timeout and liveness bound, and
  above ``SLOW_GUEST`` the gateway runs at 50 Hz, above ``VERY_SLOW_GUEST`` at 25 Hz
  (``pace.gateway_rate_hz``); ``Pace.measure(loaded=True)`` measures with the other vCPU busy, as in
  a session (the processes session takes it again just before its gateway starts);
* candump may lag seconds behind the bus and SIGINT ends it without reading what is still queued on
  its socket, so a session ends with an end-marker frame (``Procs.stop_candump``);
* the tests assert behaviour (what was sent, received, decoded, rejected, which gears), relative to
  what the senders report they actually did, never latency or a wall-clock duration.  The only timing
  checks are cycle-time medians of the frames candump captured against each message's period as its
  sender schedules it (the DBC cycle time, or the gateway's loop period when that is longer).

Measured figures are collected with ``report()`` and printed at the end of the run under
"vcan suite figures".
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
DBC_PATH = ROOT / "dbc" / "loaderhil.dbc"
INTERFACE = os.environ.get("LOADERHIL_TEST_INTERFACE", "")
CHANNEL = os.environ.get("LOADERHIL_TEST_CHANNEL") or "vcan0"
REQUIRED = INTERFACE == "socketcan"
CAN_UTILS = ("candump", "cansend", "cangen")

CAN_EFF_FLAG = 0x80000000
CAN_ERR_FLAG = 0x20000000

# identifiers (29-bit, without the DBC's extended flag)
TRANS_SOLENOID_STATE = 0x0CFF1003
TRANS_SOLENOID_CURRENT = 0x0CFF1103
ETC2 = 0x18F00503
EEC1 = 0x0CF00400
EEC2 = 0x0CF00300
ETC1 = 0x0CF00280
CCVS1 = 0x18FEF100
OPERATOR_CONTROLS = 0x0CFF2031
GATEWAY_STATUS = 0x18FF3080
#: sent with cansend after a session, when no gateway runs any more: once candump has printed it,
#: candump has read everything before it (it may lag seconds behind in the guest, and SIGINT ends it
#: without reading what is still queued on its socket).  Never in the frame lists of CanLog.
END_MARKER = 0x1FFFFFFF
GATEWAY_TX = (EEC1, ETC1, EEC2, CCVS1, OPERATOR_CONTROLS, GATEWAY_STATUS)
ECM_TX = (TRANS_SOLENOID_STATE, TRANS_SOLENOID_CURRENT, ETC2)
CHECKSUMMED = (TRANS_SOLENOID_STATE, TRANS_SOLENOID_CURRENT)


# ------------------------------------------------------------------------------------------------
# gating

def probe_socketcan(channel: str) -> str | None:
    """None if ``channel`` takes a bound CAN_RAW socket and is up, else why not."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return (f"AF_CAN is unavailable: socket(AF_CAN, SOCK_RAW, CAN_RAW) failed with {exc} "
                "(errno 97: this kernel has no CAN)")
    try:
        s.bind((channel,))
    except OSError as exc:
        return f"cannot bind a CAN_RAW socket to {channel!r}: {exc}"
    finally:
        s.close()
    try:
        flags = int(Path(f"/sys/class/net/{channel}/flags").read_text(), 16)
        if not flags & 0x1:
            return f"{channel} exists but is down (ip link set {channel} up)"
    except (OSError, ValueError):
        pass
    return None


def _gate_reason() -> str | None:
    why = probe_socketcan(CHANNEL)
    if why is None:
        missing = [t for t in CAN_UTILS if shutil.which(t) is None]
        if missing:
            why = f"can-utils missing: {', '.join(missing)} not on PATH (apt-get install can-utils)"
    return why


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    why = _gate_reason()
    if why is not None:
        if REQUIRED:
            pytest.fail(f"LOADERHIL_TEST_INTERFACE=socketcan is set, so the vcan suite is mandatory, "
                        f"but {CHANNEL} is not usable: {why}", pytrace=False)
        pytest.skip(f"vcan suite needs SocketCAN on {CHANNEL}: {why}. Run it with `make test-vcan` "
                    "(vcan_setup/vcan-run boots a QEMU guest when the kernel has no CAN)")
    return CHANNEL


@pytest.fixture(autouse=True)
def _vcan_gate(vcan_channel):
    """Every test in tests/vcan: skip (no CAN here) or fail (CAN required but unusable)."""


# ------------------------------------------------------------------------------------------------
# pace: how fast the guest runs now

#: the median of 7 runs of ``calibration_loop(CALIBRATION_N)`` in the quiet 1-vCPU TCG guest
#: (measured 0.197-0.206 s, docs/vcan-vm.md "Pace"); on the host it takes about 0.025 s
REF_CALIBRATION_S = 0.20
CALIBRATION_N = 200_000
CALIBRATION_RUNS = 7
#: the gateway's rate by the guest's slowness: 100 Hz below ``SLOW_GUEST`` (the guest gets more than
#: half its quiet speed), 50 Hz below ``VERY_SLOW_GUEST``, else 25 Hz.  A gateway cycle costs 1.6-3 ms
#: of the quiet guest's CPU, so about ``3 * slowness`` ms: at each step it fits in well under a period
SLOW_GUEST = 2.0
VERY_SLOW_GUEST = 4.0
#: the same steps for a pace measured with both vCPUs busy (``Pace.measure(loaded=True)``): lower,
#: because the pure-Python loop understates what contention costs the gateway (its cycle is mostly
#: syscalls and vcan deliveries).  Measured on a host busy with two CPU-bound loops: at a loaded pace of
#: 2.39 and 2.42 the gateway's cycles took 18 and 34 ms of guest CPU (1.6-3 ms quiet), and at 50 Hz it
#: ran 287 and 186 of its 400 deadlines
LOADED_SLOW_GUEST = 1.5
LOADED_VERY_SLOW_GUEST = 2.0
GUEST_GATEWAY_ARGS = ("--strategy", "sleep")
#: ``--sensor-lost-ms 2000``: the guest stalls for up to 1.2 s under host load (EEC1 gaps measured), and
#: the ECM's reaction to a lost engine speed (neutral until the lever goes through N) then left the cab
#: session's ECM in neutral for good; that reaction is tested on the host (campaigns), not here
GUEST_EMULATOR_ARGS = ("--rate-hz", "100", "--strategy", "sleep", "--sensor-lost-ms", "2000")
#: below the gateway's SCHED_FIFO 50, above candump, cangen and pytest; on CPU 0 when the guest has two
#: (``make test-vcan`` boots it with ``--cpus 2``; the gateway pins itself to the last CPU)
EMULATOR_FIFO_PRIORITY = 40


def calibration_loop(n: int) -> int:
    x = 0
    for i in range(n):
        x = (x + i * i) % 1_000_003
    return x


@dataclass
class Pace:
    """The guest's speed now, relative to the quiet guest, and what the tests derive from it."""

    calibration_s: float
    slowness: float                 # >= 1: how many times slower than the quiet guest
    loaded: bool = False            # measured with the guest's other CPUs kept busy

    @classmethod
    def measure(cls, loaded: bool = False) -> Pace:
        """``loaded``: with a busy loop on each of the guest's other CPUs while this process measures on
        the first, as in a session (the gateway on the last CPU, the emulator, candump and pytest on
        CPU 0).  Under host load a guest with one busy vCPU runs faster than one with two: QEMU's vCPU
        threads compete with each other and the host's load for the host's cores."""
        loads: list[subprocess.Popen] = []
        restore = None
        try:
            if loaded:
                cpus = sorted(os.sched_getaffinity(0))
                if len(cpus) >= 2:
                    restore = set(cpus)
                    for cpu in cpus[1:]:
                        loads.append(_busy_loop_on(cpu))
                    os.sched_setaffinity(0, {cpus[0]})
                    for p in loads:              # each has started spinning (it says so first)
                        if p.stdout is not None:
                            p.stdout.read(1)
            runs = []
            for _ in range(CALIBRATION_RUNS):
                t = time.perf_counter()
                calibration_loop(CALIBRATION_N)
                runs.append(time.perf_counter() - t)
        finally:
            for p in loads:
                p.kill()
                p.wait(timeout=30)
            if restore is not None:
                os.sched_setaffinity(0, restore)
        med = statistics.median(runs)
        return cls(med, max(1.0, med / REF_CALIBRATION_S), loaded=bool(loads))

    @property
    def gateway_rate_hz(self) -> int:
        slow, very_slow = ((LOADED_SLOW_GUEST, LOADED_VERY_SLOW_GUEST) if self.loaded
                           else (SLOW_GUEST, VERY_SLOW_GUEST))
        if self.slowness < slow:
            return 100
        return 50 if self.slowness < very_slow else 25

    def timeout(self, seconds: float) -> float:
        """A wait timeout (never an assertion on a duration), stretched with the guest's slowness."""
        return seconds * self.slowness

    def describe(self) -> dict:
        return {"calibration_s": round(self.calibration_s, 3), "slowness": round(self.slowness, 2),
                "gateway_rate_hz": self.gateway_rate_hz, "cpus": len(os.sched_getaffinity(0)),
                "loaded": self.loaded}


def _busy_loop_on(cpu: int) -> subprocess.Popen:
    """A CPU-bound child pinned to ``cpu`` (``Pace.measure(loaded=True)``); it writes one byte once it
    spins.  The caller kills it."""
    return subprocess.Popen([sys.executable, "-S", "-c",
                             f"import os, sys; os.sched_setaffinity(0, {{{cpu}}}); sys.stdout.write('r'); "
                             "sys.stdout.flush()\nwhile True: pass"],
                            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, start_new_session=True)


@pytest.fixture(scope="module")
def pace(request) -> Pace:
    """Measured at the start of each module's session (the host's load changes during the suite)."""
    p = Pace.measure()
    report(f"pace at {request.module.__name__.rsplit('.', 1)[-1]}", p.describe())
    return p


def grid_period(frames: list[Frame], expect_ms: float) -> dict:
    """The period of the absolute schedule ``frames`` were sent on, near ``expect_ms``.

    Both senders keep an absolute schedule (deadline ``t0 + k*period``) and send late when the guest
    delays them: a frame ``L`` late makes one period ``L`` longer and the next ``L`` shorter, and a
    skipped slot (the senders count them: the gateway's ``skipped_deadlines``, the emulator's
    ``skipped_polls``) makes one period a multiple.  Each period is counted as the number of
    schedule slots it spans, ``max(1, floor(d / expect + 0.25))`` (one slot up to 1.75x), and the
    schedule's period is the frames' time span over the slots.  A late frame thus costs nothing as
    long as it is less than 0.75 of a period late; the median of the periods up to 1.5x, used
    before, dropped the long period of a late pair and kept the short one, and read 7.5 ms for a
    10 ms schedule in a guest that delayed one cycle in five (quiet fresh clone, EEC1: p10 5.0 ms,
    p90 16.3 ms).  ``one_slot_share`` is the share of periods that span one slot: a message sent at
    twice its period has almost none."""
    ts = [f.ts for f in frames]
    d = [(b - a) * 1000.0 for a, b in zip(ts, ts[1:])]
    slots = [max(1, math.floor(x / expect_ms + 0.25)) for x in d]
    return {"n": len(d), "slots": sum(slots),
            "one_slot_share": round(slots.count(1) / len(d), 3) if d else 0.0,
            "grid_period_ms": round((ts[-1] - ts[0]) * 1000.0 / sum(slots), 3) if d else None}


#: the gateway summary's figures of its receive socket (``rx``): what the kernel dropped, the buffer, and
#: what the drains left, discarded at start or read after the loop
SOCKET_FIGURES = ("socket_drops", "socket_rcvbuf", "drained_at_stop", "drain_budget_ended", "stale_discarded_at_start")


def socket_figures(summary: dict) -> dict:
    """:data:`SOCKET_FIGURES` from a gateway's JSON summary (None where it has none)."""
    return {k: summary["rx"].get(k) for k in SOCKET_FIGURES}


def sender_period_ms(dbc_ms: float, loop_hz: float | None) -> float:
    """The period a message actually has when its sender runs a loop at ``loop_hz``: its DBC cycle
    time, or the loop period if that is longer (a 10 ms message from a 50 Hz loop goes every 20 ms)."""
    if not loop_hz:
        return float(dbc_ms)
    return max(float(dbc_ms), 1000.0 / loop_hz)


# ------------------------------------------------------------------------------------------------
# processes

def loaderhil_cmd() -> list[str]:
    """The installed ``loaderhil`` entry point of this interpreter's environment (else ``-m``)."""
    exe = Path(sys.executable).with_name("loaderhil")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "gateway.cli"]


class Proc:
    """A child process in its own process group; stdout/stderr go to files in ``workdir``."""

    def __init__(self, name: str, argv: list[str], workdir: Path):
        self.name = name
        self.argv = [str(a) for a in argv]
        self.out_path = workdir / f"{name}.out"
        self.err_path = workdir / f"{name}.err"
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.p = subprocess.Popen(self.argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                      cwd=workdir, start_new_session=True)
        self.t_start = time.monotonic()
        self.rc: int | None = None
        self.scheduling = "default"

    @property
    def alive(self) -> bool:
        return self.p.poll() is None

    def renice(self, value: int = -10) -> bool:
        """Set the process's nice value (lower = more CPU), if permitted (the fallback of
        :meth:`realtime` where SCHED_FIFO is refused)."""
        try:
            os.setpriority(os.PRIO_PROCESS, self.p.pid, value)
            return True
        except OSError:
            return False

    def realtime(self, priority: int = EMULATOR_FIFO_PRIORITY) -> str:
        """SCHED_FIFO ``priority`` for the process (the ECM emulator: on the bench it has its own CPU;
        in the guest it must not wait behind candump, cangen and pytest), and CPU 0 when there are
        several (the gateway takes the last one).  Falls back to nice -10."""
        where = ""
        try:
            cpus = sorted(os.sched_getaffinity(0))
            if len(cpus) >= 2:
                os.sched_setaffinity(self.p.pid, {cpus[0]})
                where = f" on CPU {cpus[0]}"
        except (OSError, AttributeError):
            pass
        try:
            os.sched_setscheduler(self.p.pid, os.SCHED_FIFO, os.sched_param(priority))
            return f"SCHED_FIFO {priority}{where}"
        except (OSError, AttributeError):
            return ("nice -10" if self.renice(-10) else "unchanged") + where

    def send_signal(self, sig: int) -> None:
        if self.alive:
            self.p.send_signal(sig)

    def wait(self, timeout: float) -> int:
        """Exit status; on timeout the process group is killed and the test fails."""
        try:
            self.rc = self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"{self.name} did not exit within {timeout:.0f} s; killed. "
                        f"stderr tail:\n{self.stderr()[-2000:]}", pytrace=False)
        return self.rc

    def stop(self, sig: int = signal.SIGINT, timeout: float = 60.0) -> int:
        self.send_signal(sig)
        return self.wait(timeout)

    def kill(self) -> None:
        """SIGKILL its process group (the process and its children) if it still runs."""
        if self.p.poll() is not None:
            return                          # reaped: its pid (= process group id) may be reused
        try:
            os.killpg(self.p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass

    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace")

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def json(self) -> dict:
        text = self.stdout()
        try:
            return json.loads(text)
        except ValueError:
            pytest.fail(f"{self.name}: no JSON summary on stdout (rc {self.rc}).\nstdout tail:\n"
                        f"{text[-1500:]}\nstderr tail:\n{self.stderr()[-2500:]}", pytrace=False)


class Procs:
    """Owns the processes of one session; ``close()`` kills whatever is still running."""

    def __init__(self, workdir: Path, channel: str):
        self.workdir = workdir
        self.channel = channel
        self.procs: list[Proc] = []

    def start(self, name: str, argv: list[str]) -> Proc:
        p = Proc(name, argv, self.workdir)
        self.procs.append(p)
        return p

    def candump(self, name: str = "candump") -> Proc:
        # -L log format (kernel timestamps), -d report drops, -r: a large receive buffer so a
        # starved candump does not lose frames; data frames and all error frames
        return self.start(name, ["candump", "-L", "-d", "-r", "8388608", f"{self.channel},0:0,#FFFFFFFF"])

    def emulator(self, *extra: str, name: str = "emulator", realtime: bool = True) -> Proc:
        """``loaderhil emulate-ecm`` at the guest's timing (``GUEST_EMULATOR_ARGS``), at SCHED_FIFO 40
        (``realtime=False``: nice 19 for now, while a gateway starts; ``Proc.realtime()`` later)."""
        p = self.start(name, loaderhil_cmd() + ["emulate-ecm", "--interface", "socketcan",
                                                "--channel", self.channel, "--json", *GUEST_EMULATOR_ARGS,
                                                *extra])
        if realtime:
            p.scheduling = p.realtime()
        else:
            p.renice(19)
            p.scheduling = "nice 19"
        return p

    def gateway(self, *extra: str, name: str = "gateway") -> Proc:
        """``loaderhil run`` on the channel (SCHED_FIFO 50, its default) with ``--strategy sleep``.

        Measured before (quiet guest, 100 Hz): the default hybrid wake-up (a 700 us spin before each
        deadline) and ``sleep`` gave the same missed cycles, but a spin at SCHED_FIFO takes the one
        vCPU from the emulator exactly when its frames are due, so nothing in the guest spins.
        """
        return self.start(name, loaderhil_cmd() + ["run", "--interface", "socketcan", "--channel", self.channel,
                                                   "--json", *GUEST_GATEWAY_ARGS, *extra])

    def stop_candump(self, dump: Proc, log: CanLog, timeout: float = 180.0) -> int:
        """Send the end marker, wait until candump has printed it, then stop candump (SIGINT)."""
        r = subprocess.run(["cansend", self.channel, f"{END_MARKER:08X}#"], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0, f"cansend end marker: {r.stderr}"
        t_end = time.monotonic() + timeout
        while not log.refresh().end_seen:
            if not dump.alive:
                pytest.fail(f"candump exited early (rc {dump.p.poll()}): {dump.stderr()[-1000:]}",
                            pytrace=False)
            if time.monotonic() > t_end:
                pytest.fail(f"candump did not catch up with the bus within {timeout:.0f} s", pytrace=False)
            time.sleep(0.2)
        rc = dump.stop(signal.SIGINT, timeout=30)
        log.refresh()
        return rc

    def close(self) -> None:
        for p in reversed(self.procs):
            p.kill()
        keep_artifacts(self.workdir)


#: a host-visible directory (the guest shares the host's root file system): every session's work
#: directory (candump log, the processes' stdout/stderr and JSON, MCAP) is copied there when it ends
KEEP_ENV = "LOADERHIL_VCAN_KEEP"


def keep_artifacts(workdir: Path) -> Path | None:
    """Copy ``workdir`` to ``$LOADERHIL_VCAN_KEEP/<name>-<time>`` if that variable is set (the guest's
    own directories vanish with it).  Never fails the session."""
    dest_root = os.environ.get(KEEP_ENV)
    if not dest_root:
        return None
    dest = Path(dest_root) / f"{workdir.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        shutil.copytree(workdir, dest, dirs_exist_ok=True)
    except OSError as exc:
        print(f"{KEEP_ENV}: could not copy {workdir} to {dest}: {exc}", file=sys.stderr)
        return None
    return dest


# ------------------------------------------------------------------------------------------------
# candump -L parsing

@dataclass
class Frame:
    ts: float
    can_id: int            # 11 or 29 bits, no flags; error class bits for error frames
    ext: bool
    data: bytes
    rtr: bool = False
    fd: bool = False
    err: bool = False


def parse_candump_line(line: str) -> Frame | None:
    """One ``candump -L`` line: ``(1797074313.702865) vcan0 0CFF1003#1000000000000000``."""
    parts = line.split()
    if len(parts) != 3 or not parts[0].startswith("("):
        return None
    ts = float(parts[0][1:-1])
    ident, _, rest = parts[2].partition("#")
    raw = int(ident, 16)
    ext = len(ident) == 8
    if ext and raw & CAN_ERR_FLAG:
        return Frame(ts, raw & 0x1FFFFFFF, True, bytes.fromhex(rest), err=True)
    if rest.startswith("#"):                          # CAN FD: ID##<flags><data>
        return Frame(ts, raw, ext, bytes.fromhex(rest[2:]), fd=True)
    if rest.startswith("R"):
        return Frame(ts, raw, ext, b"", rtr=True)
    return Frame(ts, raw, ext, bytes.fromhex(rest))


class CanLog:
    """candump's output, re-read as it grows (``refresh``); ``drops`` from its -d reports."""

    def __init__(self, path: Path):
        self.path = path
        self.frames: list[Frame] = []
        self.drops = 0
        self.end_seen = False
        self._pos = 0
        self._tail = ""

    def refresh(self) -> CanLog:
        try:
            with open(self.path, errors="replace") as f:
                f.seek(self._pos)
                chunk = f.read()
                self._pos = f.tell()
        except FileNotFoundError:
            return self
        text = self._tail + chunk
        lines = text.split("\n")
        self._tail = lines.pop()                      # an incomplete last line waits
        for line in lines:
            if line.startswith("DROPCOUNT"):
                # "DROPCOUNT: dropped 3 CAN frames on 'vcan0' socket (total drops 3)"
                try:
                    self.drops = int(line.rsplit("total drops", 1)[1].strip(" )"))
                except (IndexError, ValueError):
                    self.drops += 1
                continue
            fr = parse_candump_line(line)
            if fr is None:
                continue
            if fr.ext and fr.can_id == END_MARKER and not fr.err:
                self.end_seen = True
                continue
            self.frames.append(fr)
        return self

    def of(self, can_id: int, ext: bool = True) -> list[Frame]:
        return [f for f in self.frames if f.can_id == can_id and f.ext == ext and not f.err and not f.fd]

    def wait_for(self, can_id: int, n: int = 1, timeout: float = 90.0, since: float = 0.0,
                 what: str = "", proc: Proc | None = None) -> list[Frame]:
        """Wait until ``n`` frames of ``can_id`` with ts >= ``since`` were captured."""
        t_end = time.monotonic() + timeout
        while True:
            got = [f for f in self.refresh().of(can_id) if f.ts >= since]
            if len(got) >= n:
                return got
            if proc is not None and not proc.alive:
                pytest.fail(f"{proc.name} exited (rc {proc.p.poll()}) before {what or hex(can_id)} "
                            f"appeared on the bus.\nstderr tail:\n{proc.stderr()[-2500:]}", pytrace=False)
            if time.monotonic() > t_end:
                pytest.fail(f"no {what or hex(can_id)} frame on the bus within {timeout:.0f} s",
                            pytrace=False)
            time.sleep(0.2)


def bus_time() -> float:
    """The clock candump's (kernel, CLOCK_REALTIME) timestamps use."""
    return time.time()


# ------------------------------------------------------------------------------------------------
# DBC, checksum, statistics

@pytest.fixture(scope="session")
def dbc():
    import cantools  # noqa: PLC0415

    return cantools.database.load_file(str(DBC_PATH))


def tsc1_checksum(can_id: int, data: bytes) -> int:
    """dbc/README.md "Alive counter and checksum", written out again independently of gateway code."""
    s = sum(data[:7]) + (data[7] & 0x0F) + sum((can_id >> sh) & 0xFF for sh in (0, 8, 16, 24))
    return ((s >> 4) + s) & 0x0F


def checksum_ok(can_id: int, data: bytes) -> bool:
    return len(data) == 8 and (data[7] >> 4) == tsc1_checksum(can_id, data)


def decode_in_range(db, fr: Frame) -> tuple[str, dict, list[str]]:
    """Decode with cantools; return (message name, values, out-of-range signal descriptions)."""
    msg = db.get_message_by_frame_id(fr.can_id)
    values = msg.decode(fr.data, decode_choices=False, scaling=True)
    bad = []
    for sig in msg.signals:
        v = values[sig.name]
        lo = sig.minimum if sig.minimum is not None else -float("inf")
        hi = sig.maximum if sig.maximum is not None else float("inf")
        if not (lo - 1e-9 <= v <= hi + 1e-9):
            bad.append(f"{msg.name}.{sig.name}={v} outside [{lo}, {hi}]")
    return msg.name, values, bad


def period_stats(frames: list[Frame]) -> dict:
    ts = [f.ts for f in frames]
    d = sorted((b - a) * 1000.0 for a, b in zip(ts, ts[1:]))
    if not d:
        return {"n": len(ts)}

    def q(p):
        return round(d[min(len(d) - 1, int(p * (len(d) - 1)))], 2)

    return {"n": len(ts), "median_ms": round(statistics.median(d), 2), "p10_ms": q(0.10),
            "p90_ms": q(0.90), "p99_ms": q(0.99), "max_ms": round(d[-1], 1)}


_FIGURES: list[tuple[str, str]] = []


def report(title: str, data) -> None:
    """A measured figure for the log: printed at the end of the run ("vcan suite figures")."""
    _FIGURES.append((title, json.dumps(data, default=str)))


def pytest_terminal_summary(terminalreporter):
    if _FIGURES:
        terminalreporter.section("vcan suite figures")
        for title, text in _FIGURES:
            terminalreporter.write_line(f"{title}: {text}")


def write_scenario(path: Path, name: str, duration_s: float, accel: tuple[list, list],
                   events: list[tuple[float, str]], brake: tuple[list, list] | None = None) -> Path:
    """A scenario file in the format of scenarios/README.md (operator events, pedal timelines)."""
    def arr(xs):
        return "[" + ", ".join(repr(x) if not isinstance(x, str) else f'"{x}"' for x in xs) + "]"

    lines = ["[scenario]", f'name = "{name}"', f"duration_s = {duration_s}",
             'source = "tests/vcan: operator events for the multi-process SocketCAN tests"', "",
             "[accel_pedal_pct]", f"time_s = {arr(accel[0])}", f"value  = {arr(accel[1])}", ""]
    if brake is not None:
        lines += ["[brake_pedal_pct]", f"time_s = {arr(brake[0])}", f"value  = {arr(brake[1])}", ""]
    lines += ["[operator]", f"time_s = {arr([t for t, _ in events])}",
              f"event  = {arr([e for _, e in events])}", ""]
    path.write_text("\n".join(lines))
    return path


@dataclass
class DrivingSession:
    """What :func:`start_driving_in_1f` started: candump, the gateway, the emulator."""

    dump: Any
    log: CanLog
    gateway: Any
    emulator: Any
    t_gateway: float                # bus time when the gateway was started


def start_driving_in_1f(procs: Procs, workdir: Path, name: str, duration_s: float, rate_hz: int,
                        pace: Pace) -> DrivingSession:
    """The flood modules' session set-up: candump, then the gateway at ``rate_hz`` playing a scenario that
    puts the lever in F at 0.3 s and presses the accelerator (recording to ``flood.mcap``), then, once its
    EEC1 is on the bus, the emulator (it latches the lever the gateway's OPERATOR_CONTROLS have said since
    0.3 s); returns once the emulator's solenoid frames are on the bus.  The gateway goes first: it starts
    faster alone, and holds the fail-safe until the ECM speaks."""
    scen = write_scenario(workdir / "drive_1f.toml", name, duration_s, ([0.0, 0.3, 0.8], [0.0, 0.0, 40.0]),
                          [(0.0, "mode_manual"), (0.0, "lever_N"), (0.3, "lever_F")])
    dump = procs.candump()
    log = CanLog(dump.out_path)
    gw = procs.gateway("--rate-hz", str(rate_hz), "--scenario", str(scen), "--log", str(workdir / "flood.mcap"))
    t_gw = bus_time()
    log.wait_for(EEC1, n=5, since=t_gw, timeout=pace.timeout(240), what="the gateway's EEC1", proc=gw)
    emu = procs.emulator()
    log.wait_for(TRANS_SOLENOID_STATE, n=5, since=bus_time(), timeout=pace.timeout(120),
                 what="the emulator's frames", proc=emu)
    return DrivingSession(dump, log, gw, emu, t_gw)


def dedupe(xs) -> list:
    """Consecutive repeats collapsed: [1, 1, 2, 2, 1] -> [1, 2, 1]."""
    out: list = []
    for x in xs:
        if not out or out[-1] != x:
            out.append(x)
    return out


def non_neutral(gears) -> list:
    """The gears a run went through, without neutral (named "N" or numeric 0): the model passes
    through neutral between two gears (the off-going clutch is released first), and the fail-safe
    after an ECM silence is neutral too."""
    return dedupe([g for g in gears if g not in ("N", 0)])


@pytest.fixture(scope="session")
def tools():
    """This module's helpers, for the test modules (conftest is not imported directly)."""
    return sys.modules[__name__]

"""``loaderhil emulate-ecm``: a stand-in transmission ECM on a CAN bus (optionally a faulty one).

    loaderhil emulate-ecm --interface socketcan --channel vcan0 [--duration S] [--fault KIND[:START[:DUR[:EVERY]]]]
                          [--rate-hz HZ] [--strategy hybrid|sleep|spin] [--spin-us US]

Reads OPERATOR_CONTROLS and the speed frames, runs manual/automatic shift logic, drives the six
solenoids per thesis table 1 with the configured timing, and publishes TRANS_SOLENOID_STATE,
TRANS_SOLENOID_CURRENT and ETC2 at their DBC cycle times with alive counter and checksum.

Faults (repeatable): silent, repeat_counter, skip_counter, bad_checksum, wrong_dlc, out_of_range,
tieup, stop_solenoids; e.g. ``--fault silent:5:0.5`` (silent from 5 s for 0.5 s),
``--fault bad_checksum:0:inf:10`` (every 10th frame, for ever).

Ctrl-C or SIGTERM stops it: the summary is printed and the exit status is 130.

Timing (gateway/ecm/runner.py): the emulator polls the bus on an absolute grid of ``--rate-hz``
(1-10000 Hz, default 1000) and waits for each grid point with ``--strategy`` (``hybrid``: sleep, then
spin ``--spin-us`` (0-5000 us, default 100) before it; ``sleep``: no spin, the choice on a machine with
one CPU; ``spin``: a whole core).  Its frames keep their DBC cycle times while the rate is a multiple
of their frequency (100, 200, 500, 1000 Hz); the summary's ``timing`` says how many polls ran late or
were skipped.

(The ``virtual`` interface only connects buses of one process: use ``loaderhil demo`` or
``loaderhil run --with-emulator`` there.)
"""
from __future__ import annotations

import argparse
import json
import sys

from gateway import rt
from gateway.cli import argtypes
from gateway.cli.commands import HELP
from gateway.cli.common import add_bus_arguments, add_mapping_arguments, load_mapping, open_bus
from gateway.ecm import EcmEmulator, FaultPlan, ShiftConfig
from gateway.ecm.diagnostics import DiagConfig
from gateway.ecm.runner import DEFAULT_RATE_HZ, DEFAULT_SPIN_US, SPIN_US_MAX, EmulatorTiming, run_until_signal

#: how long a speed input may go without a frame before the ECM judges it lost (gateway/ecm/diagnostics.py)
sensor_lost_ms = argtypes.number(10.0, 60_000.0, what="a time in ms")
#: the emulator's spin before each poll: at most 5 ms (a poll period is 1 ms at the default rate)
spin_us = argtypes.number(0.0, SPIN_US_MAX, what="a time in us")


def add_shift_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("shift timing and schedule")
    g.add_argument("--offgoing-lead-ms", type=float, default=20.0,
                   help="release the off-going clutch this long before the on-coming one (default 20)")
    g.add_argument("--overlap-ms", type=float, default=0.0,
                   help="instead: energise the on-coming clutch first and release the off-going one "
                        "this much later (clutch overlap)")
    g.add_argument("--settle-ms", type=float, default=600.0, help="shift in process / minimum time between shifts")
    g.add_argument("--on-current-ma", type=float, default=1000.0, help="commanded current of an energised solenoid")
    g.add_argument("--current-ramp-ms", type=float, default=0.0, help="ramp the on-coming current over this time")
    g.add_argument("--overspeed-rpm", type=float, default=2250.0, help="no downshift above this turbine speed")
    g.add_argument("--reversal-max-gear", type=int, default=2, help="speed gear for a directional shift")
    g.add_argument("--sensor-lost-ms", type=sensor_lost_ms, default=DiagConfig().lost_timeout_s * 1000, metavar="MS",
                   help="a speed input with no frame this long is lost (engine speed: limp to neutral), "
                        "10-60000 ms (default 250)")


def shift_config(args) -> ShiftConfig:
    return ShiftConfig(offgoing_lead_ms=args.offgoing_lead_ms, overlap_ms=args.overlap_ms,
                       shift_settle_ms=args.settle_ms, on_current_mA=args.on_current_ma,
                       current_ramp_ms=args.current_ramp_ms, overspeed_rpm=args.overspeed_rpm,
                       reversal_max_gear=args.reversal_max_gear)


def add_subparser(subparsers):
    p = subparsers.add_parser("emulate-ecm", help=HELP["emulate-ecm"],
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    add_mapping_arguments(p)
    add_shift_arguments(p)
    p.add_argument("--duration", type=argtypes.duration_s, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND[:START[:DUR[:EVERY]]]",
                   help="inject a fault (repeatable); see above")
    add_timing_arguments(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def add_timing_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("timing of the emulator's own loop")
    g.add_argument("--rate-hz", type=argtypes.rate_hz, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help=f"poll the bus this often, 1-10000 Hz (default {DEFAULT_RATE_HZ:g})")
    g.add_argument("--strategy", choices=rt.STRATEGIES, default="hybrid",
                   help="wake strategy: hybrid = absolute sleep then spin (default), sleep, spin")
    g.add_argument("--spin-us", type=spin_us, default=DEFAULT_SPIN_US, metavar="US",
                   help=f"spin before each poll, 0-{SPIN_US_MAX:g} us (default {DEFAULT_SPIN_US:g}; hybrid only)")


def run(args) -> int:
    prog = "loaderhil emulate-ecm"
    try:
        faults = FaultPlan(args.fault)
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    timing = EmulatorTiming(args.rate_hz, args.strategy, args.spin_us)
    mapping = load_mapping(args)
    bus = open_bus(args)
    try:
        emu = EcmEmulator(bus, mapping, shift_config(args), faults,
                          diagnostics=DiagConfig(lost_timeout_s=args.sensor_lost_ms / 1000))
        summary = run_until_signal(emu, args.duration, timing, start_delay_ns=emu.start_delay_ns)
    finally:
        bus.shutdown()
    t = summary["timing"]
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        sent = ", ".join(f"{k} {v}" for k, v in summary["sent"].items()) or "nothing"
        applied = ", ".join(f"{k} {v}" for k, v in summary["faults_applied"].items()) or "none"
        print(f"{prog}: {summary['ticks']} ECM cycles, sent {sent}; read {summary['rx_frames']} "
              f"frames ({summary['rx_bad']} bad), {summary['shifts']} shift sequences, "
              f"refused downshifts {summary['refused_downshifts']}, faults applied: {applied}")
        print(f"{prog}: {t['polls']} polls at {t['rate_hz']:g} Hz ({t['strategy']}), "
              f"{t['skipped_polls']} skipped, wake-up late p99 {t['late_p99_us']} us")
    if summary.get("interrupted_by"):
        if not args.json:
            print(f"{prog}: interrupted ({summary['interrupted_by']}) after {t['wall_s']:.1f} s")
        return 130                                     # the exit status of every command stopped by Ctrl-C
    return 0

"""``loaderhil run --foxglove`` / ``demo --foxglove``: a real Foxglove WebSocket client (python
``websockets``) subscribes to a channel and decodes the signals the gateway serves live.

The client offers the subprotocols the Foxglove app offers, ``foxglove.sdk.v1`` and
``foxglove.websocket.v1``: the foxglove-sdk (0.30) server negotiates ``foxglove.sdk.v1``, the
successor of ``foxglove.websocket.v1`` with the same messages used here (serverInfo, advertise,
subscribe, binary MessageData), and refuses a client that offers only ``foxglove.websocket.v1``."""
from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gateway.cli import build_parser
from gateway.recording.foxglove_live import exposure_warning

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

REPO = Path(__file__).resolve().parents[1]
URL = re.compile(r"Foxglove live view on (ws://127\.0\.0\.1:\d+)")


def _start(args):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    found = threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line)
            if URL.search(line):
                found.set()
    threading.Thread(target=read, daemon=True).start()
    assert found.wait(60), "".join(lines)
    url = next(URL.search(ln).group(1) for ln in lines if URL.search(ln))
    return proc, url, lines


async def _subscribe(url: str, topic: str, n: int = 3, timeout: float = 30.0) -> list[dict]:
    """Foxglove WebSocket protocol v1: serverInfo, advertise; subscribe; binary MessageData frames
    (opcode 1, u32 subscription id, u64 log time, payload)."""
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None,
                                  open_timeout=timeout) as ws:
        assert ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        channels: dict[str, dict] = {}
        got: list[dict] = []
        deadline = time.monotonic() + timeout
        subscribed = False
        while len(got) < n:
            msg = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(msg, str):
                d = json.loads(msg)
                if d.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in d["channels"]})
                if not subscribed and topic in channels:
                    await ws.send(json.dumps({"op": "subscribe",
                                              "subscriptions": [{"id": 7, "channelId": channels[topic]["id"]}]}))
                    subscribed = True
            else:
                op, sub_id, t_ns = struct.unpack_from("<BIQ", msg)
                if op == 1 and sub_id == 7:
                    got.append({"log_time_ns": t_ns, "schema": json.loads(channels[topic]["schema"]),
                                **json.loads(msg[13:])})
        return got


def _subscribe_reconnecting(proc, url: str, topic: str, n: int = 3, lines: list[str] | None = None,
                            patience_s: float = 90.0) -> list[dict]:
    """:func:`_subscribe` as the Foxglove app does it: it reconnects when the server closes the connection
    or refuses it, for as long as the served command runs (here up to ``patience_s``).  foxglove-sdk drops a
    client whose control queue fills (a slow client on a loaded machine: close code 1005, seen in full
    suite runs for ``demo`` and for ``run``), and a reconnect right after that can be refused.  When it
    gives up, the command's state and the end of its stderr (``lines``) are in the message."""
    deadline = time.monotonic() + patience_s
    attempts = 0
    while True:
        attempts += 1
        try:
            return asyncio.run(_subscribe(url, topic, n=n))
        except (websockets.exceptions.ConnectionClosed, ConnectionRefusedError) as exc:
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = "".join((lines or [])[-20:])
                raise AssertionError(f"{topic}: {type(exc).__name__} ({exc}) after {attempts} attempts; the "
                                     f"command's exit code: {proc.poll()}; its stderr ends:\n{tail}") from exc
            time.sleep(0.5)


def test_run_serves_decoded_signals_live(tmp_path):
    # long enough for a slow client on a loaded machine to subscribe twice (a busy fresh clone: the 20 s
    # this ran for ended while the first subscriber, dropped by the server, reconnected); the SIGINT below
    # ends it as soon as both have their messages
    proc, url, lines = _start(["run", "-i", "virtual", "-c", f"fox-{os.getpid()}", "--with-emulator",
                               "--scenario", str(REPO / "scenarios" / "reversal_run1.toml"), "--duration", "120",
                               "--no-realtime", "--foxglove", "127.0.0.1:0", "--log", str(tmp_path / "live.mcap")])
    try:
        engine = _subscribe_reconnecting(proc, url, "/signals/EEC1", lines=lines)             # sent by the gateway
        solenoids = _subscribe_reconnecting(proc, url, "/signals/TRANS_SOLENOID_STATE", lines=lines)  # from the ECM
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    for m in engine:
        assert isinstance(m["EngSpeed"], (int, float)) and 0 <= m["EngSpeed"] <= 8031.875
        assert "EngSpeed" in m["schema"]["properties"]
    for m in solenoids:
        assert all(m[f"Solenoid{k}State"] in (0, 1) for k in range(1, 7)) and 0 <= m["AliveCounter"] <= 15
    assert proc.returncode == 130, err                 # stopped by the SIGINT above: interrupted
    assert (tmp_path / "live.mcap").exists()


def test_demo_serves_live_across_its_scenarios(tmp_path):
    # at the loop's real-time pace: a --no-realtime demo can finish (and close the server) before a
    # client on a busy machine has subscribed
    proc, url, lines = _start(["demo", "--only", "shift_reversal", "--foxglove", "127.0.0.1:0"])
    try:
        got = _subscribe_reconnecting(proc, url, "/model/state", n=2, lines=lines)
    finally:
        proc.kill()
        proc.wait(30)
    assert all(isinstance(m["engine_speed_rpm"], float) for m in got)


def test_foxglove_option_parses_and_warns_off_loopback():
    p = build_parser(only="run")
    assert p.parse_args(["run", "--foxglove", "8765"]).foxglove == "8765"
    for bad in ("host:port", "1:99999", "nan", "example.com:8765"):
        with pytest.raises(SystemExit):
            p.parse_args(["run", "--foxglove", bad])
    assert exposure_warning("8765") is None and exposure_warning("127.0.0.1:8765") is None
    w = exposure_warning("0.0.0.0:8765")
    assert "reachable from other machines" in w and "no authentication" in w
    assert build_parser(only="demo").parse_args(["demo", "--foxglove", ":9000"]).foxglove == ":9000"

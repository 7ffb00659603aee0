"""Lockstep speed of the paper's simulation, and what one control cycle costs.

    python benchmarks/bench_lockstep.py [CONFIG] [--duration S] [--live] [--mcap] [--repeat N] [--no-parts]

Runs CONFIG (default configs/sim_mva.yaml: 10 kHz, telemetry on at every cycle) and prints the
simulated seconds per wall-clock second, then times each part of the cycle in isolation
(best of 3 x 20000 calls). Rates and ratios only: the machines are shared, so read the numbers
as of the machine they were taken on.

``--live``: also with the live view (``teleop.live``) served on 127.0.0.1 to one subscribed
client, a process of its own (this script with ``--client URL``) that reads every message;
``--mcap``: also with ``telemetry.format: mcap`` (the rate, and how long the recorder took to
finish after the loop). Each variant is printed beside the CSV rate; ``--repeat`` runs the
variants that many times in turn.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import platform
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from teleop.config import ConfigError, load_config
from teleop.native import compiled_modules
from teleop.service import Service


def _best_us(fn, calls: int = 20000, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return best * 1e6


def client(url: str) -> None:
    """``--client URL``: a Foxglove WebSocket client (subprotocol foxglove.sdk.v1) that subscribes
    to every channel, prints "subscribed", reads every message until the server closes, then
    prints how many it read.

    Written on a bare socket (RFC 6455 framing: the server's frames unmasked, the client's masked),
    counting the message frames without decoding them, so that it costs the machine little: it
    stands in for a viewer, which would run on another machine, and on two cores a client in
    Python that decodes every frame took as much CPU as the loop it watched.
    """
    host, _, port = url.removeprefix("ws://").rpartition(":")
    sock = socket.create_connection((host.strip("[]"), int(port)), timeout=30)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                  "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
    buffer = bytearray()
    while b"\r\n\r\n" not in buffer:
        buffer += sock.recv(65536)
    response, _, rest = bytes(buffer).partition(b"\r\n\r\n")
    if not response.startswith(b"HTTP/1.1 101"):
        raise RuntimeError(f"no WebSocket upgrade: {response[:80]!r}")
    buffer = bytearray(rest)
    at = 0  # where the next frame starts in buffer
    channels: dict[int, str] = {}
    subscribed = False
    messages = 0
    sock.settimeout(600)
    while True:
        while True:  # every whole frame in the buffer
            if len(buffer) - at < 2:
                break
            opcode, length, head = buffer[at] & 0x0F, buffer[at + 1] & 0x7F, 2
            if length == 126:
                if len(buffer) - at < 4:
                    break
                length, head = struct.unpack_from(">H", buffer, at + 2)[0], 4
            elif length == 127:
                if len(buffer) - at < 10:
                    break
                length, head = struct.unpack_from(">Q", buffer, at + 2)[0], 10
            if len(buffer) - at < head + length:
                break
            payload_at = at + head
            if opcode == 2 and buffer[payload_at] == 1:  # a binary frame, op 1: a message
                messages += 1
            elif opcode == 1 and not subscribed:
                frame = json.loads(bytes(buffer[payload_at:payload_at + length]))
                if frame["op"] == "advertise":
                    channels.update({c["id"]: c["topic"] for c in frame["channels"]})
                if "/teleop/faults" in channels.values():
                    subscribe = json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": i, "channelId": channel} for i, channel in enumerate(channels)]}).encode()
                    sock.sendall(_masked_text_frame(subscribe))
                    subscribed = True
                    print("subscribed", flush=True)
            elif opcode == 8:  # close
                print(f"{messages} messages", flush=True)
                return
            at += head + length
        del buffer[:at]
        at = 0
        try:
            chunk = sock.recv(1 << 20)
        except (TimeoutError, ConnectionError):
            chunk = b""
        if not chunk:
            print(f"{messages} messages", flush=True)
            return
        buffer += chunk


def _masked_text_frame(payload: bytes) -> bytes:
    """A client's text frame (RFC 6455: FIN, opcode 1, masked)."""
    mask = os.urandom(4)
    size = len(payload)
    head = bytes([0x81, 0x80 | size]) if size < 126 else bytes([0x81, 0x80 | 126]) + struct.pack(">H", size)
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


@contextlib.contextmanager
def subscribed_live(service: Service) -> Iterator[Any]:
    """The live view of ``service``'s run on 127.0.0.1, with one client subscribed (a process of
    its own: it shares no GIL with the loop); the client's count printed when the view closes."""
    from teleop.live import serve_run

    server = serve_run("127.0.0.1", 0, service)
    reader = subprocess.Popen([sys.executable, __file__, "--client", server.url], stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout is not None
        if reader.stdout.readline().strip() != "subscribed":
            raise RuntimeError("the benchmark's live client did not subscribe")
        yield server.publisher
    finally:
        server.close()
        out, _ = reader.communicate(timeout=60)
        published, dropped = server.publisher.published, server.publisher.dropped
        throttled = server.publisher.throttled
        print(f"    live: {published} rows published ({dropped} dropped, {throttled} held back by the wall-clock "
              f"rate bound), the client read {out.strip()}")


def timed_run(loaded: Any, tmp: str, variant: str) -> tuple[Any, float]:
    """One run of a variant ("csv", "off", "live", "mcap"); its result and the seconds from the loop's
    end until the telemetry was finished (the recorder's drain, for MCAP)."""
    service = Service(loaded)
    path = None if variant == "off" else Path(tmp) / f"telemetry.{'mcap' if variant == 'mcap' else 'csv'}"
    path is not None and path.unlink(missing_ok=True)
    with service:
        start = time.perf_counter()
        if variant == "live":
            with subscribed_live(service) as publisher:
                start = time.perf_counter()
                result = service.run(path, None, publisher)
        else:
            result = service.run(path)
        finish_s = time.perf_counter() - start - result.wall_s
    return result, finish_s


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("config", nargs="?", default="configs/sim_mva.yaml")
    parser.add_argument("--duration", type=float, default=None, help="override duration_s")
    parser.add_argument("--live", action="store_true", help="also with the live view and one subscribed client")
    parser.add_argument("--mcap", action="store_true", help="also with telemetry.format: mcap")
    parser.add_argument("--repeat", type=int, default=1, help="run the variants this many times in turn")
    parser.add_argument("--no-parts", action="store_true", help="skip timing the parts of the cycle")
    parser.add_argument("--client", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.client is not None:
        return client(args.client)
    overrides = [f"duration_s={args.duration}"] if args.duration else []
    loaded = load_config(args.config, overrides)
    run = loaded.run
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
          f"{__import__('os').cpu_count()} CPUs")
    compiled, interpreted = compiled_modules()
    print(f"per-cycle modules compiled (mypyc): {len(compiled)} of {len(compiled) + len(interpreted)}"
          + (f"; interpreted: {', '.join(interpreted)}" if interpreted else ""))
    variants = ["csv", "off", *(["live"] if args.live else []), *(["mcap"] if args.mcap else [])]
    labels = {"csv": "telemetry on ", "off": "telemetry off", "live": "csv + live   ", "mcap": "mcap         "}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            rates = {}
            for variant in variants:
                result, finish_s = timed_run(loaded, tmp, variant)
                rates[variant] = rate = result.sim_time_s / result.wall_s
                versus = f"; {rate / rates['csv']:.3f} of the CSV rate" if variant in ("live", "mcap") else ""
                drained = f"; the recording finished {finish_s:.2f} s after the loop" if variant == "mcap" else ""
                print(f"{labels[variant]}: {run.duration_s:g} s at {run.controller.rate_hz:g} Hz in {result.wall_s:.2f} s wall: "
                      f"{rate:.2f} simulated s per wall s, "
                      f"{1e6 * result.wall_s / result.cycles:.2f} us per cycle{versus}{drained}", flush=True)
    if args.no_parts:
        return

    # What the cycle costs, part by part (the robots are moving, as in a run).
    service = Service(load_config(args.config, ["duration_s=1"]))
    service.build()
    service.start()
    service.run(None)
    s = service
    states = (s.master.read_state(), s.slave.read_state(), s.master_sensor.read_wrench(), s.slave_sensor.read_wrench(),
              s.heart_tracker.read_position() if s.heart_tracker else None)
    commands = s.controller.update(0.0, *states)
    period = run.controller.period_s
    parts = {
        "read 2 robots": _best_us(lambda: (s.master.read_state(), s.slave.read_state())),
        "read 2 sensors": _best_us(lambda: (s.master_sensor.read_wrench(), s.slave_sensor.read_wrench())),
        "read heart tracker": _best_us(s.heart_tracker.read_position) if s.heart_tracker else 0.0,
        "controller update": _best_us(lambda: s.controller.update(0.0, *states)),
        "write 2 commands": _best_us(lambda: (s.master.write_command(commands[0]), s.slave.write_command(commands[1]))),
    }
    if s.supervisor is not None:
        cycle = [0]

        def supervise() -> None:  # a full check every check_rate_hz, the NaN guard in between, as in a run
            cycle[0] += 1
            s.supervisor.check(0.0, cycle[0], *states)
            s.supervisor.after_update(0.0, cycle[0])

        parts["safety supervisor"] = _best_us(supervise)
    bus_note = ""
    if s.transports and s.firmware is not None:
        def can_cycle() -> None:  # the bus traffic of one cycle: SYNC, the nodes answer, the reads drain
            for transport in s.transports:
                transport.cycle_start()
            s.firmware.poll()
            s.master.read_state(), s.slave.read_state(), s.master_sensor.read_wrench(), s.slave_sensor.read_wrench()
            if s.heart_tracker:
                s.heart_tracker.read_position()

        parts["SYNC, nodes answer, proxies read (transports)"] = _best_us(can_cycle, calls=2000)
        ports = [port for transport in s.transports for port in getattr(transport, "ports", {}).values()]
        before = sum(port.sent + port.received for port in ports)
        can_cycle()
        frames = sum(port.sent + port.received for port in ports) - before  # the host's side: SYNC out, answers in
        bus_note = (f"bus: {frames} frames per cycle at the host's ports (SYNC sent, answers received), "
                    f"{parts['SYNC, nodes answer, proxies read (transports)'] / max(frames, 1):.2f} us per frame "
                    "end to end (encode, E2E, virtual bus, decode, E2E check, dispatch)")
    if s.world is not None:
        parts["world step (plants, tissue, operator, sensors)"] = _best_us(lambda: s.world.step(period))
    service.shutdown()
    total = sum(parts.values())
    print("cycle cost by part (us, best of 3):")
    for name, cost in parts.items():
        print(f"  {name:48s} {cost:6.2f}  ({100 * cost / total:4.1f}%)")
    print(f"  {'sum':48s} {total:6.2f}  -> {1e6 * period / total:.1f}x real time at {run.controller.rate_hz:g} Hz without telemetry")
    if bus_note:
        print(f"  {bus_note}")


if __name__ == "__main__":
    try:
        main()
    except ConfigError as exc:  # the user's configuration: its message and exit 2, as teleop run says it
        print(exc, file=sys.stderr)
        sys.exit(2)

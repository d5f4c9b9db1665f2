#!/usr/bin/env python3
"""Reference receiver for the crank_sim UDP stream (standard library + numpy, no crank_sim).

Start the stream with ``crank_sim run --udp 127.0.0.1:5005`` (or the simulator node's
``udp_target`` parameter), then::

    python3 examples/udp_receiver.py --port 5005 --duration 10

It prints one JSON line of counts: samples received, samples lost (jumps of the
sample index), out-of-order or duplicate datagrams, edges and edges lost.

Datagram layout (little-endian; README "Feeding HIL rigs and monitoring tools")::

    u32 magic     0x4B4E5243 "CRNK" (samples; count 0 = JSON description)
                  0x454E5243 "CRNE" (wheel edges: rows t, signal, tooth as float64)
    u16 version   1
    u16 channels  C
    u64 first     index of the first row: sample n is at t = n / rate s after epoch_ns
                  (edges: running edge number)
    u32 count     rows
    f64 rate      sample rate, Hz
    payload       count x C values, row-major, float32 or float64 (description: "dtype")
"""

from __future__ import annotations

import argparse
import json
import socket
import struct
import sys
import time

import numpy as np

HEADER = struct.Struct("<IHHQId")
MAGIC_SAMPLES = 0x4B4E5243
MAGIC_EDGES = 0x454E5243


class Receiver:
    """Decode datagrams and account for every sample index (loss = index jumps).

    Feed each datagram to :meth:`feed`. Sample rows are kept in :attr:`chunks` when
    ``keep`` is true (as (first, rows) pairs). Until the first description arrives,
    sample datagrams cannot be decoded (the dtype is in the description) and are
    counted in :attr:`before_description`.
    """

    def __init__(self, keep: bool = False) -> None:
        self.keep = keep
        self.description: dict | None = None
        self.descriptions = 0
        self.next_index: int | None = None
        self.samples = self.lost = self.out_of_order = self.before_description = 0
        self.edges = self.edges_lost = 0
        self.next_edge: int | None = None
        self.bad = 0
        self.chunks: list[tuple[int, np.ndarray]] = []
        self.edge_rows: list[np.ndarray] = []

    def feed(self, data: bytes) -> None:
        """Account for one datagram."""
        if len(data) < HEADER.size:
            self.bad += 1
            return
        magic, version, channels, first, count, rate = HEADER.unpack_from(data)
        payload = data[HEADER.size:]
        if magic == MAGIC_SAMPLES and count == 0:
            desc = json.loads(payload.decode("utf-8"))
            if self.description is not None and desc["epoch_ns"] != self.description["epoch_ns"]:
                self.next_index = None  # a new stream (restarted node): start counting again
            self.description = desc
            self.descriptions += 1
            return
        if magic == MAGIC_EDGES:
            rows = np.frombuffer(payload, dtype="<f8").reshape(count, channels)
            if self.next_edge is not None and first > self.next_edge:
                self.edges_lost += first - self.next_edge
            self.next_edge = first + count
            self.edges += count
            if self.keep:
                self.edge_rows.append(rows.copy())
            return
        if magic != MAGIC_SAMPLES:
            self.bad += 1
            return
        if self.description is None:
            self.before_description += count
            return
        dtype = "<f4" if self.description["dtype"] == "float32" else "<f8"
        if len(payload) != count * channels * np.dtype(dtype).itemsize:
            self.bad += 1
            return
        if self.next_index is not None:
            if first > self.next_index:
                self.lost += first - self.next_index
            elif first < self.next_index:
                self.out_of_order += 1
                return
        self.next_index = first + count
        self.samples += count
        if self.keep:
            self.chunks.append((first, np.frombuffer(payload, dtype=dtype).reshape(count,
                                                                                   channels)))

    def report(self) -> dict:
        """The counts as a dict."""
        return {"samples": self.samples, "lost": self.lost, "out_of_order": self.out_of_order,
                "before_description": self.before_description, "edges": self.edges,
                "edges_lost": self.edges_lost, "descriptions": self.descriptions,
                "bad": self.bad,
                "channels": self.description["channels"] if self.description else None}


def open_socket(host: str, port: int, buffer_bytes: int = 8 << 20) -> socket.socket:
    """A UDP socket bound to (host, port) with a large receive buffer (rides out stalls)."""
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, buffer_bytes)
    sock.bind((host, port))
    return sock


def receive(sock: socket.socket, receiver: Receiver, duration: float, idle: float = 2.0,
            stop=None) -> None:
    """Feed datagrams for ``duration`` s, or until ``idle`` s pass without one after the
    first, or until ``stop()`` is true and no datagram comes for 0.2 s."""
    sock.settimeout(0.2)
    end = time.monotonic() + duration
    last = None
    while time.monotonic() < end:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            now = time.monotonic()
            if (last is not None and now - last > idle) or (stop is not None and stop()):
                return
            continue
        last = time.monotonic()
        receiver.feed(data)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=5005)
    p.add_argument("--duration", type=float, default=10.0, help="s to listen")
    args = p.parse_args(argv)
    receiver = Receiver()
    with open_socket(args.host, args.port) as sock:
        receive(sock, receiver, args.duration)
    print(json.dumps(receiver.report()))
    return 0 if receiver.lost == 0 else 1


if __name__ == "__main__":
    sys.exit(main())

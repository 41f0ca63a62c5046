"""A minimal Foxglove WebSocket protocol client on the standard library, for the tests: an
RFC 6455 handshake, masked client frames, the server's frames read whole (fragments
joined, pings answered). It speaks what the Foxglove app speaks to a server: it reads
``serverInfo`` and ``advertise``, sends ``subscribe`` and decodes the binary
message-data frames (opcode 0x01, subscription id u32, log time u64, payload) — written
from the protocol's specification, not with the SDK, so a test through it checks the
server as a Foxglove client sees it."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import socket
import struct
import time

GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01
# every wait is for an event (a frame, a channel, a message) and ends when it comes: long
# enough for a server on a machine loaded on every core
TIMEOUT_S = 60.0


class FoxgloveClient:
    def __init__(self, host: str, port: int, timeout_s: float = TIMEOUT_S) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((
            f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            f"Sec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        head, self._buffer = head.split(b"\r\n\r\n", 1)
        lines = head.decode("latin-1").split("\r\n")
        if " 101 " not in lines[0]:
            raise ConnectionError(f"no upgrade: {lines[0]}")
        fields = {k.strip().lower(): v.strip() for k, _, v in
                  (line.partition(":") for line in lines[1:])}
        expected = base64.b64encode(hashlib.sha1((key + GUID).encode()).digest()).decode()
        if fields.get("sec-websocket-accept") != expected:
            raise ConnectionError("bad Sec-WebSocket-Accept")
        self.subprotocol = fields.get("sec-websocket-protocol")
        self.channels: dict[int, dict] = {}
        self.server_info: dict | None = None

    # ------------------------------------------------------------------ frames
    def _read(self, n: int) -> bytes:
        while len(self._buffer) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self._buffer += chunk
        out, self._buffer = self._buffer[:n], self._buffer[n:]
        return out

    def _frame(self) -> tuple[bool, int, bytes]:
        b0, b1 = self._read(2)
        length = b1 & 0x7F
        if length == 126:
            (length,) = struct.unpack(">H", self._read(2))
        elif length == 127:
            (length,) = struct.unpack(">Q", self._read(8))
        mask = self._read(4) if b1 & 0x80 else None
        payload = self._read(length)
        if mask:
            payload = bytes(c ^ mask[k % 4] for k, c in enumerate(payload))
        return bool(b0 & 0x80), b0 & 0x0F, payload

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[k % 4] for k, c in enumerate(payload)))

    def receive(self) -> tuple[str, object]:
        """The next message: ("text", parsed JSON) or ("binary", bytes)."""
        parts: list[bytes] = []
        kind = 0
        while True:
            fin, opcode, payload = self._frame()
            if opcode == 0x9:                       # ping
                self._send(0xA, payload)
                continue
            if opcode == 0x8:
                raise ConnectionError("the server closed")
            if opcode in (0x1, 0x2):
                kind = opcode
            parts.append(payload)
            if fin:
                data = b"".join(parts)
                if kind == 0x1:
                    message = json.loads(data)
                    self._note(message)
                    return "text", message
                return "binary", data

    def _note(self, message: dict) -> None:
        if message.get("op") == "serverInfo":
            self.server_info = message
        elif message.get("op") == "advertise":
            for ch in message["channels"]:
                self.channels[int(ch["id"])] = ch
        elif message.get("op") == "unadvertise":
            for cid in message["channelIds"]:
                self.channels.pop(int(cid), None)

    # ---------------------------------------------------------------- protocol
    def wait_for_topics(self, topics: set[str], timeout_s: float = TIMEOUT_S
                        ) -> dict[str, dict]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            have = {c["topic"]: c for c in self.channels.values()}
            if topics <= set(have):
                return have
            self.receive()
        raise TimeoutError(f"not advertised within {timeout_s} s: "
                           f"{topics - {c['topic'] for c in self.channels.values()}}")

    def subscribe(self, subscription_id: int, channel_id: int) -> None:
        self._send(0x1, json.dumps({"op": "subscribe", "subscriptions": [
            {"id": subscription_id, "channelId": channel_id}]}).encode())

    def messages(self, subscription_id: int, count: int, timeout_s: float = TIMEOUT_S
                 ) -> list[tuple[int, bytes]]:
        """``count`` (log time ns, payload) of one subscription."""
        out: list[tuple[int, bytes]] = []
        end = time.monotonic() + timeout_s
        while len(out) < count:
            if time.monotonic() > end:
                raise TimeoutError(f"{len(out)} of {count} messages in {timeout_s} s")
            kind, data = self.receive()
            if kind == "binary" and isinstance(data, bytes) and data[0] == MESSAGE_DATA:
                sub, t_ns = struct.unpack_from("<IQ", data, 1)
                if sub == subscription_id:
                    out.append((t_ns, data[13:]))
        return out

    def close(self) -> None:
        try:
            self._send(0x8, b"")
        except OSError:
            pass
        self.sock.close()

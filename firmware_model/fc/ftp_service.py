"""MAVLink FTP (FILE_TRANSFER_PROTOCOL, id 110), vehicle side: one read-only file.

The FC serves ``@PARAM/param.pck`` (its parameters packed as ArduPilot does,
``firmware_model.fc.param_pack``; ``?withdefaults=1`` adds the defaults), which MAVProxy
fetches at connect instead of the PARAM_VALUE stream; everything else is refused at once so
that clients fall back instead of timing out. Replies follow the FTP spec: ``seq`` + 1, the
session, ``req_opcode`` = the request's opcode, addressed to the requester
(``target_network`` 0); a NAK carries its error code in ``data[0]`` (size 1).

* OpenFileRO (4) of ``@PARAM/param.pck``: a snapshot of the parameters is taken, a new
  session opened under the client's session number, as ArduPilot does (MAVProxy routes the
  replies by the number it chose; it replaces an open one: one session, never locked by a
  client that left), ACK with the file size (uint32, size 4). Any other path: NAK FileNotFound (10).
* ReadFile (5): ACK with up to ``size`` (at most 239) bytes at ``offset``; BurstReadFile
  (15): such ACKs from ``offset`` to the end of the file (at most ``MAX_BURST_PACKETS``),
  the last with ``burst_complete`` 1. Past the end: NAK EOF (6); another session: NAK
  InvalidSession (4).
* TerminateSession (1), ResetSessions (2): the session closes; ACK, size 0.
* ListDirectory (3): NAK FileNotFound (there are no directories to list).
* Replies (ACK 128, NAK 129): ignored (a server never answers a reply).
* Every other opcode: NAK UnknownCommand (7).

A repeated request (same sender, ``seq`` and header) gets the reply it got before, as the
spec asks, without acting twice.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from firmware_model.mavlink import Message, dialect

PAYLOAD_BYTES = 251
HEADER = struct.Struct("<HBBBBBBI")
"""seq, session, opcode, size, req_opcode, burst_complete, padding, offset (12 bytes)."""
DATA_BYTES = PAYLOAD_BYTES - HEADER.size  # 239

TERMINATE_SESSION = 1
RESET_SESSIONS = 2
LIST_DIRECTORY = 3
OPEN_FILE_RO = 4
READ_FILE = 5
BURST_READ_FILE = 15
ACK = 128
NAK = 129

ERR_INVALID_SESSION = 4
ERR_EOF = 6
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10

PARAM_FILE = "@PARAM/param.pck"
MAX_BURST_PACKETS = 16
"""A burst ends after this many packets (``burst_complete`` 1 there; the client asks for
the rest): one request never makes an unbounded answer (``size`` 1 on a 500-byte file)."""

Snapshot = Callable[[bool], bytes]
"""The packed parameter file now; the argument: with defaults."""


class FtpServer:
    """The FC's FTP server: one session on ``@PARAM/param.pck``."""

    def __init__(self, param_file: Snapshot) -> None:
        self._param_file = param_file
        self._session: int | None = None
        self._file = b""
        self._last: tuple[tuple[int, ...], list[Message]] | None = None

    @property
    def session_open(self) -> bool:
        return self._session is not None

    def handle(self, msg: Message) -> list[Message]:
        """The answer to one FILE_TRANSFER_PROTOCOL request addressed to this FC."""
        payload = bytes(msg.payload)[:PAYLOAD_BYTES].ljust(PAYLOAD_BYTES, b"\x00")
        header = HEADER.unpack_from(payload)
        seq, session, opcode, size, _, _, _, offset = header
        if opcode in (ACK, NAK):
            return []
        key = (msg.get_srcSystem(), msg.get_srcComponent(), *header)
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        data = payload[HEADER.size : HEADER.size + min(size, DATA_BYTES)]
        replies = [
            dialect.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(body)
            )
            for body in self._answer(seq, session, opcode, size, offset, data)
        ]
        self._last = (key, replies)
        return replies

    # ---- opcodes

    def _answer(
        self, seq: int, session: int, opcode: int, size: int, offset: int, data: bytes
    ) -> list[bytes]:
        def reply(kind: int, body: bytes = b"", *, sess: int = session, at: int = 0,
                  complete: int = 0, step: int = 1) -> bytes:  # fmt: skip
            head = HEADER.pack(
                (seq + step) & 0xFFFF, sess, kind, len(body), opcode, complete, 0, at
            )
            return (head + body).ljust(PAYLOAD_BYTES, b"\x00")

        def nak(error: int) -> list[bytes]:
            return [reply(NAK, bytes([error]))]

        if opcode in (TERMINATE_SESSION, RESET_SESSIONS):
            if opcode == RESET_SESSIONS or session == self._session:
                self._session = None
            return [reply(ACK)]
        if opcode == LIST_DIRECTORY:
            return nak(ERR_FILE_NOT_FOUND)
        if opcode == OPEN_FILE_RO:
            path, _, query = data.split(b"\x00", 1)[0].decode("latin-1").partition("?")
            if path != PARAM_FILE or query not in ("", "withdefaults=0", "withdefaults=1"):
                return nak(ERR_FILE_NOT_FOUND)
            self._file = self._param_file(query == "withdefaults=1")
            self._session = session  # the client's number (ArduPilot; MAVProxy routes by it)
            return [reply(ACK, struct.pack("<I", len(self._file)), sess=self._session)]
        if opcode in (READ_FILE, BURST_READ_FILE):
            if session != self._session:
                return nak(ERR_INVALID_SESSION)
            if offset >= len(self._file):
                return nak(ERR_EOF)
            chunk = min(size, DATA_BYTES) or DATA_BYTES
            if opcode == READ_FILE:
                return [reply(ACK, self._file[offset : offset + chunk], at=offset)]
            starts = range(offset, len(self._file), chunk)[:MAX_BURST_PACKETS]
            return [
                reply(
                    ACK,
                    self._file[at : at + chunk],
                    at=at,
                    complete=int(k == len(starts) - 1),
                    step=k + 1,
                )
                for k, at in enumerate(starts)
            ]
        return nak(ERR_UNKNOWN_COMMAND)

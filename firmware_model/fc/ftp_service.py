"""MAVLink FTP (FILE_TRANSFER_PROTOCOL, id 110), vehicle side: a server with no files.

The FC has no file system to offer, but clients ask anyway (MAVProxy opens
``@PARAM/param.pck`` at connect, QGroundControl asks for component metadata). An
unanswered request costs them their retry timeouts (MAVProxy: ~11 s before it falls back
to PARAM_REQUEST_LIST); a NAK lets them fall back at once. Replies follow the FTP spec:
``seq`` + 1, the same ``session``, ``req_opcode`` = the request's opcode, addressed to the
requester (``target_network`` 0); a NAK carries its error code in ``data[0]`` (size 1).

* OpenFileRO (4), ListDirectory (3): NAK FileNotFound (10) (nothing exists).
* TerminateSession (1), ResetSessions (2): ACK, size 0 (no session is open; nothing to do).
* Replies (ACK 128, NAK 129): ignored (a server never answers a reply).
* Every other opcode: NAK UnknownCommand (7).

The server keeps no state, so a repeated request (same ``seq``) gets the same reply
again, as the spec asks. The FTP capability bit is not claimed: there are no files.
"""

from __future__ import annotations

import struct

from firmware_model.mavlink import Message, dialect

PAYLOAD_BYTES = 251
HEADER = struct.Struct("<HBBBBBBI")
"""seq, session, opcode, size, req_opcode, burst_complete, padding, offset (12 bytes)."""

TERMINATE_SESSION = 1
RESET_SESSIONS = 2
LIST_DIRECTORY = 3
OPEN_FILE_RO = 4
ACK = 128
NAK = 129

ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10


def ftp_reply(msg: Message) -> list[Message]:
    """The answer to one FILE_TRANSFER_PROTOCOL request addressed to this FC (none to a
    reply)."""
    payload = bytes(msg.payload)[:PAYLOAD_BYTES].ljust(PAYLOAD_BYTES, b"\x00")
    seq, session, opcode, _, _, _, _, _ = HEADER.unpack_from(payload)
    if opcode in (ACK, NAK):
        return []
    if opcode in (TERMINATE_SESSION, RESET_SESSIONS):
        kind, data = ACK, b""
    elif opcode in (OPEN_FILE_RO, LIST_DIRECTORY):
        kind, data = NAK, bytes([ERR_FILE_NOT_FOUND])
    else:
        kind, data = NAK, bytes([ERR_UNKNOWN_COMMAND])
    header = HEADER.pack((seq + 1) & 0xFFFF, session, kind, len(data), opcode, 0, 0, 0)
    reply = (header + data).ljust(PAYLOAD_BYTES, b"\x00")
    return [
        dialect.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)
        )
    ]

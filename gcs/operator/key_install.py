"""Install a MAVLink 2 signing key on vehicles: SETUP_SIGNING, confirmed under the new key.

For each vehicle: SETUP_SIGNING (addressed to it, the new key, the timestamp now), signed
with the *current* key (None: unsigned, which only a vehicle without a key takes), then a
REQUEST_MESSAGE for FORMATION_SIGNING_STATUS signed with the *new* key. The install counts
as done when that status comes back signed with the new key and naming its id (for a
removal: unsigned, key id 0); a STATUSTEXT refusal ("SETUP_SIGNING: refused while armed")
is reported. Each attempt resends both, so a lost packet costs one attempt; a vehicle that
already took the key answers the request alone.

SETUP_SIGNING is not encrypted: anyone who sees it learns the key. Send it over loopback
(the SITL) or a wired link, never over a radio (docs/protocol.md, "Signing").
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Mapping
from dataclasses import dataclass

from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram
from firmware_model.mavlink.signing import KEY_LEN, SigningKey, SigningState, signing_timestamp
from firmware_model.mavlink.statustext_join import StatusTextJoiner
from gcs.mavlink_link import MAX_DATAGRAM, cli_link_id
from gcs.operator.connection import GCS_COMPID, GCS_SYSID, VEHICLE_COMPID

Address = tuple[str, int]
SIGNING_STATUS = dialect.MAVLINK_MSG_ID_FORMATION_SIGNING_STATUS


@dataclass(frozen=True)
class KeyInstallResult:
    """One vehicle's outcome."""

    ok: bool
    detail: str


def install_key(
    vehicles: Mapping[int, Address],
    new_key: SigningKey | None,
    current_key: SigningKey | None,
    *,
    attempts: int = 5,
    timeout_s: float = 0.5,
    bind: Address = ("127.0.0.1", 0),
) -> dict[int, KeyInstallResult]:
    """Give every vehicle ``new_key`` (None: signing off); a result per system id."""
    link_id = cli_link_id()
    current = SigningState(current_key, time.time, link_id=link_id, accept_unsigned=True)
    new = SigningState(new_key, time.time, link_id=link_id)
    mav = make_mav(GCS_SYSID, GCS_COMPID)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(bind)
        return {
            sysid: _install_one(sock, mav, sysid, addr, new_key, current, new, attempts, timeout_s)
            for sysid, addr in vehicles.items()
        }
    finally:
        sock.close()


def _install_one(
    sock: socket.socket,
    mav: dialect.MAVLink,
    sysid: int,
    addr: Address,
    new_key: SigningKey | None,
    current: SigningState,
    new: SigningState,
    attempts: int,
    timeout_s: float,
) -> KeyInstallResult:
    secret = list(new_key.secret) if new_key is not None else [0] * KEY_LEN
    want_id = new_key.key_id if new_key is not None else 0
    refusal = ""
    rx = make_mav(GCS_SYSID, 0)
    texts = StatusTextJoiner()
    for _ in range(attempts):
        stamp = signing_timestamp(time.time()) if new_key is not None else 0
        setup = dialect.MAVLink_setup_signing_message(sysid, VEHICLE_COMPID, secret, stamp)
        request = dialect.MAVLink_command_long_message(
            sysid, VEHICLE_COMPID, dialect.MAV_CMD_REQUEST_MESSAGE, 0, SIGNING_STATUS,
            0, 0, 0, 0, 0, 0,
        )  # fmt: skip
        for msg, signer in ((setup, current), (request, new)):
            sock.sendto(encode(msg, mav, signer), addr)
            mav.seq = (mav.seq + 1) % 256
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            if not select.select([sock], [], [], left)[0]:
                break
            data, source = sock.recvfrom(MAX_DATAGRAM)
            if (str(source[0]), int(source[1])) != addr:
                continue
            messages, _ = parse_datagram(rx, data)
            for msg in messages:
                if msg.get_srcSystem() != sysid or msg.get_srcComponent() != VEHICLE_COMPID:
                    continue
                kind = msg.get_type()
                frame = msg.get_msgbuf()
                if kind == "FORMATION_SIGNING_STATUS" and msg.key_id == want_id:
                    if not new.verify(frame, msg.get_msgId(), sysid, VEHICLE_COMPID):
                        state = f"key {new_key.key_id_hex}" if new_key is not None else "off"
                        return KeyInstallResult(True, f"signing {state} (confirmed)")
                elif kind == "STATUSTEXT":
                    text = texts.add(msg)  # (a long refusal comes in chunks)
                    if text is not None and text.startswith("SETUP_SIGNING:"):
                        refusal = text
        if refusal:
            return KeyInstallResult(False, refusal)
    return KeyInstallResult(
        False,
        "no confirmation under the new key (no answer, or the vehicle has a key other "
        "than the current one: --signing-key names the current key)",
    )

"""The FC's MAVLink 2 signing: its key in flash, SETUP_SIGNING, the link rule, its status.

Pure: the real-time clock (Unix seconds; the SITL passes the host clock, tests a fake) is
injected, the key lives in the FC's flash (``firmware_model.fc.flash.SigningFlash``,
``fc{sysid}_signing.json``, written atomically like the parameters). docs/protocol.md,
section "Signing", is the reference; in short:

* **Boot.** The stored key (if any) is used; the FC's clock starts at
  ``max(rtc, stored timestamp + 1)``. A stored record that cannot be read is moved aside
  and the FC stays **locked**: it accepts nothing but SETUP_SIGNING until a key is
  installed (never a silent fall-back to unsigned).
* **Keyed.** Everything the FC sends is signed (link id 0: its one channel, the ESP32 UART);
  inbound packets must be signed with the key (``firmware_model.mavlink.signing``: unsigned
  and MAVLink 1 packets, bad signatures and replays are dropped and counted). No message is
  accepted unsigned: the FC has no use for RADIO_STATUS, the spec's usual exception, and an
  unsigned GCS HEARTBEAT would defeat the GCS-loss failsafe.
* **Link rule** (``wrong_link``, keyed only, judged from the header before the signature, so
  a relayed copy never uses up a genuine packet's timestamp): on the group (neighbour) path
  only other FCs' FORMATION_NEIGHBOUR_STATE; on the unicast path (GCS link, API port)
  nothing in another FC's name.
* **SETUP_SIGNING** (unicast only, the link rule sees to that) installs a key: addressed to
  this FC (``target_system`` = its id, ``target_component`` 0 or its own), disarmed, and,
  once a key is set, signed with the current key (the verifier sees to that). The record is
  stored before the key is used; if it cannot be stored the old key stays. An all-zero key
  turns signing off. The answer is a STATUSTEXT, signed with the new key.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from enum import Enum

from firmware_model.fc.flash import SigningFlash
from firmware_model.fc.statustext import statustext
from firmware_model.mavlink import Message, dialect
from firmware_model.mavlink.signing import SigningKey, SigningState, signing_timestamp

log = logging.getLogger(__name__)

Msg = Message
SIGNING_STATUS = dialect.MAVLINK_MSG_ID_FORMATION_SIGNING_STATUS


class LinkPath(Enum):
    """How a datagram reached the FC (the ESP32 bridge tells group frames from unicast)."""

    UNICAST = "unicast"
    """From the GCS link or the API port (the UDP edge)."""
    NEIGHBOUR = "neighbour"
    """A neighbour's broadcast relayed by the access point."""


def _no_rtc() -> float:
    """The clock of an FC without a real-time clock: timestamps then only grow by one per
    packet from the stored one (the spec's rule for a system without an RTC)."""
    return 0.0


class SigningService:
    """One FC's signing state across boots."""

    def __init__(
        self,
        sysid: int,
        compid: int,
        store: SigningFlash,
        rtc_s: Callable[[], float] | None = None,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.store = store
        self.rtc_s = rtc_s or _no_rtc
        self.state = SigningState(None, self.rtc_s)
        self.locked = False
        """The stored record was unreadable: only SETUP_SIGNING is accepted."""

    def boot(self) -> None:
        """Load the key from flash; counters and streams start afresh."""
        record = self.store.load()
        self.locked = record.corrupt
        if record.corrupt:
            log.error(
                "FC %d: the signing record %s is unreadable: accepting only SETUP_SIGNING",
                self.sysid,
                self.store.flash.describe(self.store.name),
            )
        self.state = SigningState(record.key, self.rtc_s, timestamp=record.timestamp + 1)

    def persist(self) -> None:
        """Store the key and the current timestamp (before a reboot); errors are logged."""
        if self.state.key is None:
            return
        try:
            self.store.save(self.state.key, self.state.timestamp)
        except (OSError, ValueError) as exc:
            log.error("FC %d: signing timestamp not stored: %s", self.sysid, exc)

    @property
    def keyed(self) -> bool:
        return self.state.keyed

    # ------------------------------------------------------------------ inbound rule

    def admit(self, msg: Msg, path: LinkPath) -> str:
        """The link rule, from the header: "" or the cause (``wrong_link``, ``unsigned``)."""
        if self.locked and not self.state.keyed:
            if path is LinkPath.UNICAST and msg.get_type() == "SETUP_SIGNING":
                return ""
            self.state.counts.unsigned += 1
            return "unsigned"
        if not self.state.keyed:
            return ""
        other_fc = msg.get_srcComponent() == self.compid and msg.get_srcSystem() != self.sysid
        if path is LinkPath.NEIGHBOUR:
            ok = other_fc and msg.get_type() == "FORMATION_NEIGHBOUR_STATE"
        else:
            ok = not other_fc
        if ok:
            return ""
        self.state.counts.wrong_link += 1
        return "wrong_link"

    # ------------------------------------------------------------------ SETUP_SIGNING

    def on_setup(self, msg: Msg, armed: bool) -> list[Msg]:
        """Install (or, with the zero key, remove) the key; the STATUSTEXT answer."""
        if msg.target_system != self.sysid or msg.target_component not in (0, self.compid):
            return self._refuse("not addressed to this FC")
        if armed:
            return self._refuse("refused while armed")
        key = SigningKey(bytes(msg.secret_key))
        new_key = None if key.is_zero else key
        if new_key is None and not self.state.keyed and not self.locked:
            return [*statustext("Signing: already off", dialect.MAV_SEVERITY_INFO)]
        stamp = max(
            int(msg.initial_timestamp), self.state.timestamp, signing_timestamp(self.rtc_s())
        )
        try:
            self.store.save(new_key, stamp)
        except (OSError, ValueError) as exc:
            log.error("FC %d: signing key not stored (old key kept): %s", self.sysid, exc)
            return self._refuse("key not stored, old key kept")
        self.state.set_key(new_key, stamp)
        self.locked = False
        if new_key is None:
            log.warning("FC %d: signing turned off", self.sysid)
            return [*statustext("Signing off", dialect.MAV_SEVERITY_NOTICE)]
        log.info("FC %d: signing on, key %s", self.sysid, new_key.key_id_hex)
        return [*statustext(f"Signing on, key {new_key.key_id_hex}", dialect.MAV_SEVERITY_NOTICE)]

    def _refuse(self, why: str) -> list[Msg]:
        self.state.counts.setup_refused += 1
        log.warning("FC %d: SETUP_SIGNING %s", self.sysid, why)
        return [*statustext(f"SETUP_SIGNING: {why}")]

    # ------------------------------------------------------------------ status

    def status_message(self, time_boot_ms: int) -> Msg:
        """FORMATION_SIGNING_STATUS now."""
        state, counts = self.state, self.state.counts
        flags = dialect.FORMATION_SIGNING_FLAGS_ON if state.keyed else 0
        if self.locked:
            flags |= dialect.FORMATION_SIGNING_FLAGS_STORAGE_ERROR
        u32 = 0xFFFFFFFF
        return dialect.MAVLink_formation_signing_status_message(
            time_boot_ms,
            state.key.key_id if state.key is not None else 0,
            flags,
            min(counts.accepted, u32),
            min(counts.unsigned, u32),
            min(counts.bad_signature, u32),
            min(counts.replay, u32),
            min(counts.wrong_link, u32),
            min(counts.setup_refused, 0xFFFF),
            min(state.streams, 0xFF),
        )

    def report(self) -> dict[str, int | str | None]:
        """The SITL report's entry: key id and counts by cause."""
        state = self.state
        return {
            "key_id": state.key.key_id_hex if state.key is not None else None,
            "locked": int(self.locked),
            "streams": state.streams,
            **state.counts.as_dict(),
        }

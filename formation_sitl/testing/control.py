"""Fault injection from a test: the SITL control channel (docs/web_view.md, "SITL control
channel"), one method per command.

Each call is one request (retried on loss) whose reply says what changed; a refusal (a
system id outside the fleet, a killed vehicle killed again, an unknown profile) raises
:class:`~gcs.web.sitl_client.SitlControlError` with the SITL's reason. A command applies at
the simulated time at which the SITL loop reads it.
"""

from __future__ import annotations

from gcs.web.sitl_client import SitlControlClient, SitlControlError

__all__ = ["FleetControl", "SitlControlError"]


class FleetControl(SitlControlClient):
    """The control channel of one fleet (its port is the fleet's ``control_port``)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        super().__init__(port, host, timeout_s=1.0, retries=5)

    def partition(self, vehicle: int, duration_s: float | None = None) -> dict:
        """Take ``vehicle`` off the air: for ``duration_s`` of simulated time, or until
        :meth:`heal` (None)."""
        if duration_s is None:
            return self.set_link_down(vehicle, True)
        return self.request("partition", vehicle=int(vehicle), duration_s=float(duration_s))

    def heal(self, vehicle: int) -> dict:
        """Put ``vehicle`` back on the air (after an open-ended :meth:`partition`)."""
        return self.set_link_down(vehicle, False)

    def set_link_loss(self, vehicle: int, loss: float, profile: str | None = None) -> dict:
        """``vehicle``'s links restart on ``profile`` (None: the current one) with
        independent loss ``loss`` (0-1) per datagram instead of the profile's bursts."""
        args: dict[str, object] = {"vehicle": int(vehicle), "loss": float(loss)}
        if profile is not None:
            args["profile"] = profile
        return self.request("link_profile", **args)

    def kill(self, vehicle: int) -> dict:
        """Cut ``vehicle``'s power: its FC and bridge stop, it drops to the floor."""
        return self.request("kill", vehicle=int(vehicle))

    def restart(self, vehicle: int) -> dict:
        """Power a killed ``vehicle`` on: it boots from the flash it left."""
        return self.request("restart", vehicle=int(vehicle))

    def freeze(self, frozen: bool = True) -> dict:
        """Stop simulated time (the sockets are still served); ``freeze(False)`` resumes."""
        return self.request("freeze", frozen=bool(frozen))

    def unfreeze(self) -> dict:
        return self.freeze(False)

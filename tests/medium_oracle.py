"""The Wi-Fi medium's poll as it was before its schedule (a test oracle, issue 18).

``ScanningMedium`` polls by scanning every link with something in flight, in index order,
after each poll sweeping the broadcast tags of every such link: the reference the heap-driven
:meth:`sitl.links.medium.WifiMedium.poll` must match delivery for delivery.
"""

from __future__ import annotations

import math

from sitl.links.medium import (
    TAG_HORIZON_S,
    Delivery,
    DeliveryKind,
    WifiMedium,
    split_frames,
)


class ScanningMedium(WifiMedium):
    """A :class:`WifiMedium` whose poll visits every active link (the pre-issue-18 scan)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.active: list[dict[int, float]] = [{}, {}, {}]
        self.links_visited = 0

    def to_fc(self, index: int, now_s: float, datagram: bytes) -> None:
        self.downlinks[index].send(now_s, datagram)
        self.active[1][index] = -math.inf

    def from_fc(self, index: int, now_s: float, packet: bytes, broadcast: bool = False) -> None:
        if broadcast:
            self._up_tags[index][packet] = now_s
            self.broadcasts_sent[index] += 1
        self.uplinks[index].send(now_s, packet)
        self.active[0][index] = -math.inf

    def next_event_s(self) -> float | None:
        links = (self.uplinks, self.downlinks, self.grouplinks)
        times = [links[k][i].next_event_s() for k, act in enumerate(self.active) for i in act]
        times = [t for t in times if t is not None]
        return min(times) if times else None

    def poll(self, now_s: float) -> list[Delivery]:
        out: list[Delivery] = []
        horizon = now_s - TAG_HORIZON_S
        active_up, active_down, active_group = self.active
        relays = []
        for i in sorted(active_up):
            self.links_visited += 1
            tags = self._up_tags[i]
            if active_up[i] <= now_s:
                link = self.uplinks[i]
                for t, data in link.poll(now_s):
                    out.append(Delivery(t, DeliveryKind.TO_EDGE, i, data))
                    if tags:
                        frames = [f for f in split_frames(data) if tags.pop(f, None) is not None]
                        if frames:
                            relays.append((t, i, b"".join(frames), len(frames)))
                _due(active_up, i, link)
            while tags and next(iter(tags.values())) < horizon:
                del tags[next(iter(tags))]
        relays.sort(key=lambda r: r[0])
        for t, src, data, count in relays:
            self.broadcasts_relayed[src] += count
            for j in self.listeners[src]:
                t_send = max(t, self._group_last[j])
                self.grouplinks[j].send(t_send, data)
                self._group_last[j] = t_send
                self._group_tags[j][data] = [src, count, t_send, False]
                active_group[j] = -math.inf
        for j in sorted(active_down):
            self.links_visited += 1
            if active_down[j] <= now_s:
                link = self.downlinks[j]
                for t, data in link.poll(now_s):
                    out.append(Delivery(t, DeliveryKind.TO_FC, j, data))
                _due(active_down, j, link)
        for j in sorted(active_group):
            self.links_visited += 1
            relayed = self._group_tags[j]
            if active_group[j] <= now_s:
                link = self.grouplinks[j]
                for t, data in link.poll(now_s):
                    hit = relayed.get(data)
                    src = -1
                    if hit is not None:
                        src = hit[0]
                        if not hit[3]:
                            hit[3] = True
                            self.broadcasts_delivered[src][j] += hit[1]
                    out.append(Delivery(t, DeliveryKind.TO_LISTENER, j, data, src))
                _due(active_group, j, link)
            self._group_last[j] = now_s
            while relayed and next(iter(relayed.values()))[2] < horizon:
                del relayed[next(iter(relayed))]
        out.sort(key=lambda d: d.t_s)
        return out


def _due(active: dict[int, float], index: int, link) -> None:
    t = link.next_event_s()
    if t is None:
        del active[index]
    else:
        active[index] = t

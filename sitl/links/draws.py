"""The randomness of one link, drawn in blocks from its own Generator.

:class:`LinkDraws` holds, for each of the next ``block`` transmitted datagrams, whether it
is lost (a Gilbert-Elliott chain: the transition first, then the loss draw of the new
state), its latency (base plus a lognormal jitter body with a Pareto tail, capped), its
reordering delay, whether it is duplicated, and the DTIM wakes a dozing station misses.
Drawing in blocks of numpy arrays makes the per-datagram cost a list lookup; the order of
the draws is fixed, so a seed gives the same link whatever the traffic's timing.
"""

from __future__ import annotations

import numpy as np

from sitl.links.profile import LinkProfile


class LinkDraws:
    """Pre-drawn per-datagram randomness of one link (module docstring)."""

    def __init__(
        self, profile: LinkProfile, rng: np.random.Generator, block: int, dtim_s: float
    ) -> None:
        p = profile
        self.profile = profile
        self._rng = rng
        self._block = int(block)
        self._dtim_s = dtim_s
        pi_bad = (
            p.ge_p_good_to_bad / (p.ge_p_good_to_bad + p.ge_r_bad_to_good)
            if p.ge_p_good_to_bad > 0
            else 0.0
        )
        self._ge_bad = bool(rng.random() < pi_bad)  # the chain's stationary start
        self._next = self._block  # (drawn at the first datagram)
        self.lost: list[bool] = []
        self.latency_s: list[float] = []
        self.reorder_s: list[float] = []
        self.duplicate: list[bool] = []
        self.missed_wakes_s: list[float] = []

    def take(self) -> int:
        """The row of the next transmitted datagram (a new block when one is used up)."""
        i = self._next
        if i >= self._block:
            self._refill()
            i = 0
        self._next = i + 1
        return i

    def _refill(self) -> None:
        """Draw the randomness of the next ``block`` transmitted datagrams."""
        p = self.profile
        n = self._block
        rng = self._rng
        u = rng.random((5, n))
        z = rng.standard_normal(n)
        tail_u = rng.random(n)
        jit = p.jitter_median_ms * np.exp(p.jitter_log_sigma * z)
        if p.tail_prob > 0.0:
            pareto = p.tail_scale_ms * (1.0 - tail_u) ** (-1.0 / p.tail_alpha)
            jit = np.where(u[4] < p.tail_prob, pareto, jit)
        lat = (p.base_latency_ms + np.minimum(jit, p.jitter_max_ms)) * 1e-3
        self.latency_s = lat.tolist()
        self.reorder_s = np.where(u[2] < p.reorder_prob, p.reorder_delay_ms * 1e-3, 0.0).tolist()
        self.duplicate = (u[3] < p.duplicate_prob).tolist()
        if p.powersave_miss_prob > 0.0:
            misses = rng.geometric(1.0 - p.powersave_miss_prob, n) - 1
            self.missed_wakes_s = (misses * self._dtim_s).tolist()
        else:
            self.missed_wakes_s = [0.0] * n
        # Gilbert-Elliott chain: transition first, then the loss draw of the new state.
        pgb, rbg = p.ge_p_good_to_bad, p.ge_r_bad_to_good
        lg, lb = p.ge_loss_good, p.ge_loss_bad
        bad = self._ge_bad
        lost: list[bool] = []
        append = lost.append
        for ug, ul in zip(u[0].tolist(), u[1].tolist(), strict=True):
            if bad:
                if ug < rbg:
                    bad = False
            elif ug < pgb:
                bad = True
            append(ul < (lb if bad else lg))
        self._ge_bad = bad
        self.lost = lost

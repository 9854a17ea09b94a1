"""Communication topologies of the follower graph (docs/control.md, topology).

A topology is the follower adjacency ``A`` (``a_ij`` > 0 when follower i listens to
follower j) and the leader weights ``b`` (``b_i`` > 0 when follower i knows the leader).
Indices are 0-based followers (F1 = 0); the matrix that governs consensus is ``L + B``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

LEADER = -1  # endpoint index of the (virtual) leader in an edge list


@dataclass(frozen=True)
class Topology:
    """Follower adjacency ``adjacency[i, j] = a_ij``, leader weights ``leader_weights[i] = b_i``."""

    name: str
    adjacency: np.ndarray
    leader_weights: np.ndarray

    def __post_init__(self) -> None:
        a = np.asarray(self.adjacency, dtype=float)
        b = np.asarray(self.leader_weights, dtype=float)
        n = b.shape[0]
        if a.shape != (n, n):
            raise ValueError(f"topology {self.name}: adjacency must be {n}x{n}, got {a.shape}")
        if np.any(a < 0) or np.any(b < 0):
            raise ValueError(f"topology {self.name}: weights must be non-negative")
        if np.any(np.diag(a) != 0):
            raise ValueError(f"topology {self.name}: self-loops are not allowed")
        object.__setattr__(self, "adjacency", a)
        object.__setattr__(self, "leader_weights", b)
        m = self.laplacian_plus_b()
        if np.min(np.real(np.linalg.eigvals(m))) <= 1e-9:
            raise ValueError(
                f"topology {self.name}: L+B is singular; "
                "every follower needs a path from the leader"
            )

    @property
    def size(self) -> int:
        """Number of followers."""
        return int(self.leader_weights.shape[0])

    @property
    def degrees(self) -> np.ndarray:
        """``deg_i = sum_j a_ij + b_i``."""
        return self.adjacency.sum(axis=1) + self.leader_weights

    def laplacian_plus_b(self) -> np.ndarray:
        """The matrix ``L + B`` with ``L = D - A``."""
        a = self.adjacency
        return np.diag(a.sum(axis=1)) - a + np.diag(self.leader_weights)

    def neighbours(self, i: int) -> list[int]:
        """Followers that follower ``i`` listens to."""
        return [int(j) for j in np.flatnonzero(self.adjacency[i])]

    def listeners(self, j: int) -> list[int]:
        """Followers that listen to follower ``j``'s broadcasts."""
        return [int(i) for i in np.flatnonzero(self.adjacency[:, j])]


def from_edges(
    name: str, n_followers: int, edges: Iterable[tuple[int, int, float]], directed: bool = False
) -> Topology:
    """Build a topology from ``(i, j, weight)`` edges, 0-based, ``LEADER`` (-1) for the leader.

    A directed edge ``(i, j, w)`` means follower ``i`` listens to ``j``. Undirected edges are
    mirrored; an edge to the leader always sets ``b_i``.
    """
    a = np.zeros((n_followers, n_followers))
    b = np.zeros(n_followers)
    for i, j, w in edges:
        if w <= 0:
            raise ValueError(f"topology {name}: edge ({i}, {j}) has non-positive weight {w}")
        for k in (i, j):
            if not (k == LEADER or 0 <= k < n_followers):
                raise ValueError(f"topology {name}: edge ({i}, {j}) names unknown vehicle {k}")
        if i == j:
            raise ValueError(f"topology {name}: self-loop on {i}")
        if j == LEADER or i == LEADER:
            b[i if j == LEADER else j] = w
            continue
        a[i, j] = w
        if not directed:
            a[j, i] = w
    return Topology(name, a, b)


def paper() -> Topology:
    """The printed L+B of Section 5: edges 1-2, 1-3, 2-3, 2-4 with weight 2; b = (1, 1, 0, 0)."""
    edges = [(0, 1, 2.0), (0, 2, 2.0), (1, 2, 2.0), (1, 3, 2.0), (0, LEADER, 1.0), (1, LEADER, 1.0)]
    return from_edges("paper", 4, edges)


def table1() -> Topology:
    """Table 1's unit weights on the same graph (the printed matrix is 2 L_T1 + B)."""
    edges = [(0, 1, 1.0), (0, 2, 1.0), (1, 2, 1.0), (1, 3, 1.0), (0, LEADER, 1.0), (1, LEADER, 1.0)]
    return from_edges("table1", 4, edges)


def chain() -> Topology:
    """Directed chain Leader -> F1 -> F2 -> F3 -> F4 -> F1 (each listens to its predecessor)."""
    edges = [(1, 0, 1.0), (2, 1, 1.0), (3, 2, 1.0), (0, 3, 1.0), (0, LEADER, 1.0)]
    return from_edges("chain", 4, edges, directed=True)


NAMED = {"paper": paper, "table1": table1, "chain": chain}


def by_name(name: str) -> Topology:
    """One of the named topologies: ``paper``, ``table1`` or ``chain``."""
    try:
        return NAMED[name]()
    except KeyError:
        raise ValueError(f"unknown topology {name!r}; choose one of {sorted(NAMED)}") from None

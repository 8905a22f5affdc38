"""Communication graphs (paper section III-A): adjacency builders, Laplacian, strong connectivity.

Convention: ``a_ij > 0`` means agent i receives agent j's information state (i listens to j),
so row i of the adjacency lists i's in-neighbours, as in eq. (1).
"""

from __future__ import annotations

import numpy as np

from fleet.control.errors import ControlError

__all__ = [
    "adjacency",
    "complete_graph",
    "cycle_graph",
    "explicit_graph",
    "in_neighbours",
    "is_balanced",
    "is_strongly_connected",
    "laplacian",
    "line_graph",
]


def cycle_graph(n: int) -> np.ndarray:
    """Directed cycle: agent i listens to agent i+1 (mod n), as the paper's Fig. 1."""
    _check_n(n)
    a = np.zeros((n, n))
    if n > 1:
        a[np.arange(n), (np.arange(n) + 1) % n] = 1.0
    return a


def complete_graph(n: int) -> np.ndarray:
    """Every agent listens to every other."""
    _check_n(n)
    return np.ones((n, n)) - np.eye(n)


def line_graph(n: int) -> np.ndarray:
    """Undirected path 1 - 2 - ... - n (each edge both ways)."""
    _check_n(n)
    a = np.zeros((n, n))
    idx = np.arange(n - 1)
    a[idx, idx + 1] = 1.0
    a[idx + 1, idx] = 1.0
    return a


def explicit_graph(matrix: object) -> np.ndarray:
    """An adjacency matrix given in full; the diagonal is ignored.

    Raises:
        ControlError: not square, negative or non-finite entries.
    """
    a = np.array(matrix, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise ControlError(f"adjacency must be a non-empty square matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ControlError("adjacency entries must be finite and >= 0")
    np.fill_diagonal(a, 0.0)
    return a


def adjacency(kind: str, n: int, matrix: object | None = None) -> np.ndarray:
    """Adjacency of ``kind`` (cycle, complete, line, explicit) for ``n`` agents.

    Raises:
        ControlError: unknown kind, or a bad explicit matrix.
    """
    builders = {"cycle": cycle_graph, "complete": complete_graph, "line": line_graph}
    if kind == "explicit":
        if matrix is None:
            raise ControlError("graph 'explicit' needs a matrix")
        a = explicit_graph(matrix)
        if a.shape[0] != n:
            raise ControlError(f"adjacency is {a.shape[0]}x{a.shape[0]}, expected {n}x{n}")
        return a
    if kind not in builders:
        raise ControlError(f"unknown graph {kind!r}; known: cycle, complete, line, explicit")
    return builders[kind](n)


def laplacian(a: np.ndarray) -> np.ndarray:
    """Graph Laplacian L = D - A with D the diagonal of row sums (in-degrees)."""
    a = np.asarray(a, dtype=float)
    return np.diag(a.sum(axis=1)) - a


def _reach(a: np.ndarray, start: int) -> np.ndarray:
    n = a.shape[0]
    seen = np.zeros(n, dtype=bool)
    seen[start] = True
    frontier = seen.copy()
    for _ in range(n):
        nxt = (a[frontier].sum(axis=0) > 0) & ~seen
        if not nxt.any():
            break
        seen |= nxt
        frontier = nxt
    return seen


def is_strongly_connected(a: np.ndarray) -> bool:
    """Every agent's information reaches every other (then 0 is a simple eigenvalue of L)."""
    a = np.asarray(a, dtype=float)
    if a.shape[0] <= 1:
        return True
    pos = (a > 0).astype(float)
    return bool(_reach(pos, 0).all() and _reach(pos.T, 0).all())


def is_balanced(a: np.ndarray, atol: float = 1e-12) -> bool:
    """In-degree equals out-degree at every node (then the left eigenvector is uniform)."""
    a = np.asarray(a, dtype=float)
    return bool(np.allclose(a.sum(axis=0), a.sum(axis=1), atol=atol))


def in_neighbours(a: np.ndarray, i: int) -> dict[int, float]:
    """Index -> weight a_ij of the agents agent ``i`` listens to (0-based indices)."""
    row = np.asarray(a, dtype=float)[i]
    return {int(j): float(row[j]) for j in np.flatnonzero(row > 0) if j != i}


def _check_n(n: int) -> None:
    if n < 1:
        raise ControlError(f"a graph needs at least one agent, got {n}")

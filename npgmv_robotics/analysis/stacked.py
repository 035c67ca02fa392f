"""The closed loops of many (plant, controller, delay, alpha) at once, and the margin searches
run in lockstep over them (issue 22: the analysis at its floor).

The margins of analysis/margins.py and analysis/robust.py are searches: the delay margin doubles
and bisects the extra delay, the inertia margin steps and bisects alpha, and every step asks
for the pole radius of one closed loop (`margins.closed_loop`: the ZOH plant of eq. (2)'s
double integrators through H(q*), the actuation delay line, the controller linearised at the
pose). Asked one at a time, the Python around each small eigenvalue problem costs more than the
problem. Here each search is a generator that yields the loops it needs next (a list of
`Loop`) and is sent their pole radii, or yields a `Fork` of searches to run side by side;
`Loops.run` advances every search of every pose and corner one step together, and
`Loops.radii` answers all their requests at once:

- the plants' ZOH samplings it has not yet made (one per plant and alpha, reused for every
  delay) in one stacked matrix exponential (`expm`: a truncated Taylor series for the small
  norms of short samples, else scaling and squaring with the Padé approximant scipy.linalg.expm
  chooses, vectorised over the stack), from each plant's offline parts
  (`margins.SampledPlant.offline`: H^-1, H^-1 dg/dq, H^-1 B, once per plant);
- the closed-loop matrices assembled in stacked arrays, one stack per matrix size, from the
  samplings and the controllers' [[A, B], [C, D]] stored once;
- one `np.linalg.eigvals` call per stack; a loop asked twice (the same plant, controller, delay
  and alpha) is solved once.

The searches ask for the loops their one-at-a-time forms asked for, so the results are those
of `closed_loop` and `np.linalg.eigvals` to round-off (tests/test_analysis_batched.py keeps that
reference); where several loops decide one step together (the robust inertia margin's delays
0..D at one alpha), they are asked for together.
"""

from __future__ import annotations

from collections.abc import Generator, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple, TypeVar

import numpy as np

from npgmv_robotics.loop.interfaces import LinearController

if TYPE_CHECKING:  # margins imports this module
    from npgmv_robotics.analysis.margins import SampledPlant

__all__ = ["Loop", "Loops", "Fork", "Search", "together", "solve_alone", "zoh", "expm"]

T = TypeVar("T")


class Loop(NamedTuple):
    """One closed loop: `plant` (a margins.SampledPlant) under `controller` with `extra_delay`
    samples beyond the plant's own delay and alpha on H^-1 (as `margins.closed_loop`)."""

    plant: SampledPlant
    controller: LinearController
    extra_delay: int = 0
    alpha: float = 1.0


class Fork(NamedTuple):
    """What a search yields to run `searches` side by side; it is sent their results."""

    searches: Sequence[Any]


#: a search: yields the loops it needs next and is sent their pole radii (or yields a Fork and
#: is sent the forked searches' results); returns its result
Search = Generator[list[Loop] | Fork, Any, T]


def together(searches: Sequence[Search[Any]]) -> Search[list[Any]]:
    """One search that runs `searches` side by side (each step of `Loops.run` asks for every
    unfinished search's next loops at once); returns their results in order."""
    results = yield Fork(list(searches))
    return results


class _Node:
    """A search being run: where its result goes, and the results of what it forked."""

    __slots__ = ("search", "parent", "index", "results", "remaining")

    def __init__(self, search: Search[Any], parent: _Node | None, index: int) -> None:
        self.search, self.parent, self.index = search, parent, index
        self.results: list[Any] = []
        self.remaining = 0


def solve_alone(search: Search[T]) -> T:
    """The result of a search whose stable() never asks for a loop (a plain callable wrapped as
    a search); a TypeError when it asks for one."""
    try:
        next(search)
    except StopIteration as stop:
        return stop.value
    raise TypeError("the search asked for closed loops: run it with Loops.run")


class _Rows:
    """Matrices of one shape, added in batches, taken by row number."""

    def __init__(self) -> None:
        self._all: np.ndarray | None = None
        self.count = 0

    def add(self, block: np.ndarray) -> int:
        """Add a stack of matrices; returns the row of its first."""
        first, k = self.count, block.shape[0]
        if self._all is None or first + k > self._all.shape[0]:
            grown = np.empty((2 * (first + k), *block.shape[1:]))
            if self._all is not None:
                grown[:first] = self._all[:first]
            self._all = grown
        self._all[first : first + k] = block
        self.count += k
        return first

    def take(self, rows: np.ndarray) -> np.ndarray:
        assert self._all is not None
        return self._all[rows]


#: a loop's identity: (id of its plant, id of its controller, extra delay, alpha)
_Key = tuple[int, int, int, float]


class Loops:
    """Pole radii of closed loops, asked for in batches, each loop solved once (per instance:
    make one per analysis; it holds the plants and controllers it has seen, and each plant's
    ZOH sampling at each alpha it was asked about)."""

    def __init__(self) -> None:
        self._radius: dict[_Key, float] = {}
        self._held: list[Any] = []  # keeps the plants and controllers the keys' ids name alive
        self._plant_row: dict[tuple[int, float], int] = {}  # (plant, alpha) -> row of _sampled
        self._sampled: dict[int, _Rows] = {}  # n -> [[Ad, Bd], [0, I]] (3n x 3n) of each
        self._controller_row: dict[int, int] = {}  # controller -> row of _controllers
        self._controllers: dict[tuple[int, int], _Rows] = {}  # (n, nc) -> [[A, B], [C, D]]
        # (plant, controller) -> (n, the plant's delay, nc, the controller's row)
        self._pairs: dict[tuple[int, int], tuple[int, int, int, int]] = {}

    def run(self, search: Search[T]) -> T:
        """Drive `search` (and every search it forks) to its end: each step gathers the loops
        every unfinished search asks for next and answers them in one batch (`radii`)."""
        done: list[Any] = []
        waiting: list[tuple[_Node, list[Loop]]] = []

        def advance(node: _Node, value: Any) -> None:
            """Resume `node` with `value`, and whatever its end or its fork resumes."""
            work = [(node, value)]
            while work:
                node, value = work.pop()
                try:
                    asked = node.search.send(value)
                except StopIteration as stop:
                    parent = node.parent
                    if parent is None:
                        done.append(stop.value)
                        continue
                    parent.results[node.index] = stop.value
                    parent.remaining -= 1
                    if not parent.remaining:
                        work.append((parent, parent.results))
                    continue
                if isinstance(asked, Fork):
                    node.results = [None] * len(asked.searches)
                    node.remaining = len(asked.searches)
                    if not node.remaining:
                        work.append((node, []))
                    for j in range(len(asked.searches) - 1, -1, -1):  # started in order
                        work.append((_Node(asked.searches[j], node, j), None))
                else:
                    waiting.append((node, asked))

        advance(_Node(search, None, 0), None)
        while waiting:
            batch = waiting[:]
            waiting.clear()
            flat: list[Loop] = []
            for _, loops in batch:
                flat += loops
            radii = self.radii(flat)
            at = 0
            for node, loops in batch:
                asked_for = len(loops)
                answer = radii[at : at + asked_for]
                at += asked_for
                try:  # the common case inline: the search asks for its next loops
                    asked = node.search.send(answer)
                except StopIteration as stop:
                    if node.parent is None:
                        done.append(stop.value)
                        continue
                    parent = node.parent
                    parent.results[node.index] = stop.value
                    parent.remaining -= 1
                    if not parent.remaining:
                        advance(parent, parent.results)
                    continue
                if isinstance(asked, list):
                    waiting.append((node, asked))
                else:  # a fork: its searches start now
                    node.results = [None] * len(asked.searches)
                    node.remaining = len(asked.searches)
                    if not node.remaining:
                        advance(node, [])
                    for j, child in enumerate(asked.searches):
                        advance(_Node(child, node, j), None)
        return done[0]

    def radii(self, loops: Sequence[Loop]) -> list[float]:
        """The pole radius (largest eigenvalue modulus) of each loop."""
        radius = self._radius
        keys = [(id(lp.plant), id(lp.controller), lp.extra_delay, lp.alpha) for lp in loops]
        todo = {key: lp for key, lp in zip(keys, loops, strict=True) if key not in radius}
        if todo:
            for members, A in self._stacks(list(todo.items())):
                if A.shape[1]:
                    found = np.max(np.abs(np.linalg.eigvals(A)), axis=-1).tolist()
                else:
                    found = [0.0] * len(members)
                for key, r in zip(members, found, strict=True):
                    radius[key] = r
        return [radius[key] for key in keys]

    def eig(self, loops: Sequence[Loop]) -> list[tuple[np.ndarray, np.ndarray]]:
        """(eigenvalues, right eigenvectors) of each loop's closed-loop matrix, stacked by size
        as `radii`; the pole radii are recorded."""
        out: dict[_Key, tuple[np.ndarray, np.ndarray]] = {}
        for members, A in self._stacks(self._items(loops)):
            values, vectors = np.linalg.eig(A)
            for j, key in enumerate(members):
                out[key] = (values[j], vectors[j])
                self._radius[key] = float(np.max(np.abs(values[j]))) if values[j].size else 0.0
        return [out[key] for key, _ in self._items(loops)]

    def matrices(self, loops: Sequence[Loop]) -> list[np.ndarray]:
        """The closed-loop matrix of each loop (as `margins.closed_loop`)."""
        out: dict[_Key, np.ndarray] = {}
        for members, A in self._stacks(self._items(loops)):
            for j, key in enumerate(members):
                out[key] = A[j]
        return [out[key] for key, _ in self._items(loops)]

    # -- assembly ---------------------------------------------------------------------------

    @staticmethod
    def _items(loops: Sequence[Loop]) -> list[tuple[_Key, Loop]]:
        return [((id(lp.plant), id(lp.controller), lp.extra_delay, lp.alpha), lp) for lp in loops]

    def _stacks(self, items: list[tuple[_Key, Loop]]) -> list[tuple[list[_Key], np.ndarray]]:
        """The loops (key, loop) grouped by closed-loop shape, each group's keys and matrices
        stacked (the plants sampled and the controllers stored first where they are new)."""
        plant_row, pairs = self._plant_row, self._pairs
        new: dict[tuple[int, float], Loop] = {}
        by_shape: dict[tuple[int, int, int], list[tuple[_Key, int]]] = {}
        for key, lp in items:
            at = (key[0], key[3])
            if at not in plant_row:
                new.setdefault(at, lp)
            pair = pairs.get((key[0], key[1]))
            if pair is None:
                pair = self._pair(key, lp)
            n, delay, nc, row = pair
            by_shape.setdefault((n, delay + key[2], nc), []).append((key, row))
        if new:
            self._sample(new)
        return [
            ([key for key, _ in members], self._assemble(members, *shape))
            for shape, members in by_shape.items()
        ]

    def _sample(self, new: dict[tuple[int, float], Loop]) -> None:
        """Sample each (plant, alpha) of `new`, one stacked expm per plant size."""
        by_size: dict[int, list[tuple[tuple[int, float], Loop]]] = {}
        for at, lp in new.items():
            by_size.setdefault(lp.plant.H.shape[0], []).append((at, lp))
        for n, group in by_size.items():
            block = zoh([(lp.plant, lp.alpha) for _, lp in group])
            first = self._sampled.setdefault(n, _Rows()).add(block)
            for j, (at, lp) in enumerate(group):
                self._plant_row[at] = first + j
                self._held.append(lp.plant)

    def _pair(self, key: _Key, lp: Loop) -> tuple[int, int, int, int]:
        """(n, the plant's delay, the controller's states, its row) of a plant and controller,
        the controller stored as [[A, B], [C, D]] when it is new."""
        lin = lp.controller
        n, nc = lin.D.shape[0], lin.A.shape[0]
        row = self._controller_row.get(key[1])
        if row is None:
            packed = np.block([[lin.A, lin.B], [lin.C, lin.D]]).astype(float)[None]
            row = self._controllers.setdefault((n, nc), _Rows()).add(packed)
            self._controller_row[key[1]] = row
            self._held.append(lin)
        pair = self._pairs[(key[0], key[1])] = (lp.plant.H.shape[0], lp.plant.delay, nc, row)
        return pair

    def _assemble(self, items: list[tuple[_Key, int]], n: int, d: int, nc: int) -> np.ndarray:
        """The closed-loop matrices of loops (key, controller row) of one shape (plant 2n, delay
        line d n, controller nc), stacked: the layout and loop order of `margins.closed_loop`."""
        k, size = len(items), 2 * n + d * n + nc
        plant_row = self._plant_row
        E = self._sampled[n].take(np.array([plant_row[key[0], key[3]] for key, _ in items]))
        K = self._controllers[(n, nc)].take(np.array([row for _, row in items]))
        Ad, Bd = E[:, : 2 * n, : 2 * n], E[:, : 2 * n, 2 * n :]
        A = np.zeros((k, size, size))
        p, c = 2 * n, 2 * n + d * n  # the plant's and the controller's first rows
        A[:, c:, :n] = K[:, :nc, nc:]  # the controller (B) reads dq = [I 0] x_p
        A[:, c:, c:] = K[:, :nc, :nc]
        A[:, :p, :p] = Ad
        if d == 0:  # the command acts at once: Bd [Cc Dc] in one product
            command = Bd @ K[:, nc:, :]
            A[:, :p, c:] = command[:, :, :nc]
            A[:, :p, :n] += command[:, :, nc:]
            return A
        A[:, :p, p : p + n] = Bd  # the oldest command acts now
        rows = np.arange(p, p + (d - 1) * n)
        A[:, rows, rows + n] = 1.0  # the line shifts by one
        A[:, c - n : c, :n] = K[:, nc:, nc:]  # the newest command (C x_c + D dq) enters the line
        A[:, c - n : c, c:] = K[:, nc:, :nc]
        return A


def zoh(pairs: Sequence[tuple[SampledPlant, float]]) -> np.ndarray:
    """The ZOH samplings of (plant, alpha) pairs of one plant size n (margins.SampledPlant),
    stacked: exp([[A_c, B_c], [0, 0]] Ts) (3n x 3n) with A_c = [[0, I], [-alpha H^-1 dg/dq,
    -alpha H^-1 B]] and B_c = [0; alpha H^-1], whose top 2n rows are [Ad, Bd]
    (`margins.PlantModel.discrete`), from each plant's offline parts (`SampledPlant.offline`),
    in one stacked matrix exponential (`expm`)."""
    n = pairs[0][0].H.shape[0]
    fresh = list({id(p): p for p, _ in pairs if not p._offline}.values())
    if len(fresh) > 1:  # their offline parts in one batch (the arithmetic of `offline`, cached
        # where it caches them)
        Hinv = np.linalg.inv(np.stack([p.H for p in fresh]))
        stiffness = Hinv @ np.stack([p.dg_dq for p in fresh])
        damping = Hinv * np.stack([p.damping for p in fresh])[:, None, :]
        rows = np.concatenate([-stiffness, -damping, Hinv], axis=-1)
        rows *= np.array([p.ts for p in fresh])[:, None, None]
        for p, row in zip(fresh, rows, strict=True):
            p._offline.append(row)
    M = np.zeros((len(pairs), 3 * n, 3 * n))
    alpha = np.array([a for _, a in pairs], float)[:, None, None]
    M[:, n : 2 * n, :] = alpha * np.stack([plant.offline() for plant, _ in pairs])
    M[:, :n, n : 2 * n] = np.array([plant.ts for plant, _ in pairs])[:, None, None] * np.eye(n)
    return expm(M)


# Padé approximants of degree 3, 5, 7, 9 and 13 and the 1-norms up to which each is accurate
# to double precision (Higham 2005, "The scaling and squaring method for the matrix
# exponential revisited", table 2.3 and eq. 2.3; as scipy.linalg.expm)
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (
        17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0,
        2162160.0, 110880.0, 3960.0, 90.0, 1.0,
    ),
    13: (
        64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
        129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
        40840800.0, 960960.0, 16380.0, 182.0, 1.0,
    ),
}  # fmt: skip
_THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
          9: 2.097847961257068e0, 13: 5.371920351148152e0}  # fmt: skip


_TAYLOR_NORM = 0.25  # up to this 1-norm a truncated Taylor series (no solve) is the cheaper


def expm(M: np.ndarray) -> np.ndarray:
    """exp of each matrix of a stack (k, m, m) to double precision: up to a 1-norm of
    _TAYLOR_NORM the Taylor series truncated where its remainder bound
    ||M||^(m+1) / (m+1)! is below the unit round-off, beyond it scaling and squaring with the
    Padé approximant scipy.linalg.expm first chooses for the matrix's 1-norm (Higham 2005);
    the matrices that share a method in one stacked computation."""
    if not M.size:
        return np.zeros_like(M) + np.eye(M.shape[-1])
    norms = np.abs(M).sum(axis=-2).max(axis=-1)
    small = norms <= _TAYLOR_NORM
    if small.all():
        return _taylor(M, float(norms.max()))
    degrees = np.array((3, 5, 7, 9, 13))[
        np.searchsorted([_THETA[m] for m in (3, 5, 7, 9)], norms, side="left")
    ]
    squarings = np.where(
        degrees == 13, np.ceil(np.log2(np.maximum(norms, _THETA[13]) / _THETA[13])), 0
    ).astype(int)
    E = np.empty_like(M)
    if small.any():
        E[small] = _taylor(M[small], float(norms[small].max()))
    plan = np.where(small, -1, 100 * squarings + degrees)
    for code in np.unique(plan[~small]).tolist():
        members = plan == code
        E[members] = _pade(M[members], code % 100, code // 100)
    return E


def _taylor(M: np.ndarray, norm: float) -> np.ndarray:
    """exp(M) (stacked, every 1-norm at most `norm`) by its Taylor series, Horner's scheme."""
    terms, bound = 1, norm
    while bound > 2.0**-53 and terms < 30:
        terms += 1
        bound *= norm / terms
    eye = np.eye(M.shape[-1])
    E = M / terms
    E += eye
    work = np.empty_like(M)
    for k in range(terms - 1, 0, -1):  # E <- I + M E / k, in place
        np.matmul(M, E, out=work)
        work /= k
        work += eye
        E, work = work, E
    return E


def _pade(M: np.ndarray, degree: int, squarings: int) -> np.ndarray:
    """exp(M) (stacked) by the Padé approximant of `degree` of M / 2^squarings, squared back."""
    if squarings:
        M = M / 2.0**squarings
    b = _PADE[degree]
    eye = np.eye(M.shape[-1])
    M2 = M @ M
    if degree == 13:
        M4 = M2 @ M2
        M6 = M4 @ M2
        U = M @ (
            M6 @ (b[13] * M6 + b[11] * M4 + b[9] * M2)
            + b[7] * M6 + b[5] * M4 + b[3] * M2 + b[1] * eye
        )  # fmt: skip
        V = (
            M6 @ (b[12] * M6 + b[10] * M4 + b[8] * M2)
            + b[6] * M6 + b[4] * M4 + b[2] * M2 + b[0] * eye
        )  # fmt: skip
    else:
        powers = [eye, M2]
        while len(powers) <= degree // 2:
            powers.append(powers[-1] @ M2)
        U = M @ sum(b[2 * i + 1] * P for i, P in enumerate(powers))
        V = sum(b[2 * i] * P for i, P in enumerate(powers))
    E = np.linalg.solve(V - U, V + U)
    for _ in range(squarings):
        E = E @ E
    return E

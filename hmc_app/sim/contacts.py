"""Ground-truth contact queries on MjData.

`ContactTable` reads the active contacts of one state once: their geom pairs, points,
frames and forces, in one compiled pass over MuJoCo's contact list. The simulator refreshes
it after every step, and everything that asks about contacts in that state (the task's
checks and metrics, the true palm forces, the contact normals) reads the same table instead
of scanning the list again. `contacts_between` and `contact_force` are the same queries
straight from MjData and `mujoco.mj_contactForce`, for code that holds no table.

Conventions (MuJoCo's): a contact's frame has the normal as its first row, pointing from
geom1 to geom2; its force, in that frame (normal, tangential 1, tangential 2) [N], is the
force geom1 applies to geom2; world-frame forces here are that force on geom2.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

__all__ = ["ContactTable", "contacts_between", "contact_force"]

_EMPTY = np.zeros(0, dtype=int)


def contacts_between(data: mujoco.MjData, geoms_a: np.ndarray, geoms_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Active contacts between a geom of set A and a geom of set B (boolean masks over geom
    ids). Returns (contact indices, the A-side geom id of each)."""
    n = data.ncon
    if n == 0:
        return _EMPTY, _EMPTY
    con = data.contact
    pairs = con.geom[:n]
    in_a, in_b = geoms_a[pairs], geoms_b[pairs]
    ab = in_a[:, 0] & in_b[:, 1]
    ba = in_a[:, 1] & in_b[:, 0]
    hit = ab | ba
    if not hit.any():
        return _EMPTY, _EMPTY
    idx = np.flatnonzero(hit & (con.efc_address[:n] >= 0))
    return idx, np.where(ab[idx], pairs[idx, 0], pairs[idx, 1])


def contact_force(model: mujoco.MjModel, data: mujoco.MjData, index: int, out: np.ndarray | None = None) -> np.ndarray:
    """Force of one contact in its contact frame: (normal, tangential 1, tangential 2) [N]."""
    f = np.zeros(6) if out is None else out
    mujoco.mj_contactForce(model, data, int(index), f)
    return f[:3]


class ContactTable:
    """The active contacts (those with constraint rows) of one MjData state, row k for
    contact `index[k]` of `data.contact`: geom (n, 2) ids, pos (n, 3) [m], frame (n, 3, 3)
    (rows: normal, tangent 1, tangent 2), force (n, 3) in the contact frame [N] (what
    `mj_contactForce` gives) and force_world (n, 3), the force on geom2 [N, world frame].
    The arrays are views of preallocated buffers, valid until the next `refresh`."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self._elliptic = model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
        self._alloc(64)
        self._set_rows(0)
        self._f6 = np.zeros(6)

    def _alloc(self, size: int) -> None:
        self._index = np.zeros(size, dtype=np.int64)
        self._geom = np.zeros((size, 2), dtype=np.int64)
        self._pos = np.zeros((size, 3))
        self._frame = np.zeros((size, 3, 3))
        self._force = np.zeros((size, 3))
        self._force_world = np.zeros((size, 3))
        self._rows = np.zeros(size, dtype=np.int64)
        self._side = np.zeros(size)
        self._a_geom = np.zeros(size, dtype=np.int64)

    def _set_rows(self, n: int) -> None:
        self.n = n
        self.index, self.geom, self.pos = self._index[:n], self._geom[:n], self._pos[:n]
        self.frame, self.force, self.force_world = self._frame[:n], self._force[:n], self._force_world[:n]

    def refresh(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Read the contacts of `data`'s current state."""
        ncon = data.ncon
        if ncon > self._index.shape[0]:
            self._alloc(2 * ncon)
        if ncon == 0:
            self._set_rows(0)
            return
        con = data.contact
        n = _fill(
            con.geom[:ncon],
            con.efc_address[:ncon],
            con.dim[:ncon],
            con.pos[:ncon],
            con.frame[:ncon],
            data.efc_force,
            self._elliptic,
            self._index,
            self._geom,
            self._pos,
            self._frame,
            self._force,
            self._force_world,
        )
        self._set_rows(n)
        if not self._elliptic:  # a pyramidal cone's forces need MuJoCo's conversion
            for k in range(n):
                mujoco.mj_contactForce(model, data, int(self._index[k]), self._f6)
                self._force[k] = self._f6[:3]
                self._force_world[k] = self._frame[k].T @ self._f6[:3]

    def between(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows of contacts between a geom of set A and a geom of set B (boolean masks
        over geom ids), in contact order: (rows, the A-side geom id of each, +1 where that
        geom is the contact's geom2 (the world force is on it) else -1). The arrays are
        valid until the next call."""
        k = _between(self._geom, self.n, geoms_a, geoms_b, self._rows, self._side, self._a_geom)
        return self._rows[:k], self._a_geom[:k], self._side[:k]

    def normal_sum(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> float:
        """Sum of |normal force| [N] over the contacts between set A and set B (as `between`
        finds them), added in contact order."""
        return float(_sum_between(self._geom, self.n, geoms_a, geoms_b, self._force, False))

    def normal_sum_of(self, rows: np.ndarray) -> float:
        """Sum of the normal forces [N] of the contacts at `rows` (as `between` returns
        them), added in the order given."""
        return float(_sum_rows(self._force, rows))

    def touches(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> bool:
        """Whether any contact is between a geom of set A and a geom of set B."""
        return bool(_touches(self._geom, self.n, geoms_a, geoms_b))

    def magnitude_sum(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> float:
        """Sum of the contact forces' magnitudes |f| [N] (normal and friction) over the
        contacts between set A and set B, added in contact order."""
        return float(_sum_between(self._geom, self.n, geoms_a, geoms_b, self._force, True))

    def force_on(self, geoms_a: np.ndarray, geoms_b: np.ndarray, group: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Add to `out[group[g]]` the world force [N] on each A-side geom g of the contacts
        between set A and set B (as `between` finds them, in contact order) and return
        `out` ((groups, 3); `group` maps geom ids to rows of `out`)."""
        _force_on(self._geom, self.n, geoms_a, geoms_b, group, self._force_world, out)
        return out


@njit(cache=True)
def _fill(
    geom, efc_address, dim, pos, frame, efc_force, elliptic, index, out_geom, out_pos, out_frame, out_force, out_world
):
    k = 0
    for i in range(geom.shape[0]):
        adr = efc_address[i]
        if adr < 0:
            continue
        index[k] = i
        out_geom[k, 0] = geom[i, 0]
        out_geom[k, 1] = geom[i, 1]
        for a in range(3):
            out_pos[k, a] = pos[i, a]
            for b in range(3):
                out_frame[k, a, b] = frame[i, 3 * a + b]
        if elliptic:
            # mj_contactForce's elliptic case: the constraint force rows, in the contact frame
            f0 = efc_force[adr]
            f1 = efc_force[adr + 1] if dim[i] > 1 else 0.0
            f2 = efc_force[adr + 2] if dim[i] > 1 else 0.0
        else:
            f0 = f1 = f2 = 0.0  # filled by the caller
        out_force[k, 0] = f0
        out_force[k, 1] = f1
        out_force[k, 2] = f2
        for a in range(3):
            out_world[k, a] = frame[i, a] * f0 + frame[i, 3 + a] * f1 + frame[i, 6 + a] * f2
        k += 1
    return k


@njit(cache=True)
def _between(geom, n, geoms_a, geoms_b, rows, side, a_geom):
    k = 0
    for r in range(n):
        g1, g2 = geom[r, 0], geom[r, 1]
        if geoms_a[g1] and geoms_b[g2]:
            rows[k], side[k], a_geom[k] = r, -1.0, g1
            k += 1
        elif geoms_a[g2] and geoms_b[g1]:
            rows[k], side[k], a_geom[k] = r, 1.0, g2
            k += 1
    return k


@njit(cache=True)
def _force_on(geom, n, geoms_a, geoms_b, group, force_world, out):
    # the contact frame's normal points from geom1 to geom2: the force on geom2 is +f
    for r in range(n):
        g1, g2 = geom[r, 0], geom[r, 1]
        if geoms_a[g1] and geoms_b[g2]:
            sign, g = -1.0, g1
        elif geoms_a[g2] and geoms_b[g1]:
            sign, g = 1.0, g2
        else:
            continue
        h = group[g]
        for a in range(3):
            out[h, a] += sign * force_world[r, a]


@njit(cache=True)
def _sum_between(geom, n, geoms_a, geoms_b, force, magnitude):
    total = 0.0
    for r in range(n):
        g1, g2 = geom[r, 0], geom[r, 1]
        if (geoms_a[g1] and geoms_b[g2]) or (geoms_a[g2] and geoms_b[g1]):
            f0 = force[r, 0]
            if magnitude:
                f1, f2 = force[r, 1], force[r, 2]
                total += np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            else:
                total += abs(f0)
    return total


@njit(cache=True)
def _sum_rows(force, rows):
    total = 0.0
    for r in rows:
        total += force[r, 0]
    return total


@njit(cache=True)
def _touches(geom, n, geoms_a, geoms_b):
    for r in range(n):
        g1, g2 = geom[r, 0], geom[r, 1]
        if (geoms_a[g1] and geoms_b[g2]) or (geoms_a[g2] and geoms_b[g1]):
            return True
    return False

"""Ground-truth contact queries on MjData, vectorised over the contact list (a task checks
them every control tick, so a Python loop over all foot contacts would cost more than the
physics step)."""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["contacts_between", "contact_force"]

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

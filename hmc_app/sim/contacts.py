"""Ground-truth contact queries on MjData, vectorised over the contact list (a task checks
them every control tick, so a Python loop over all foot contacts would cost more than the
physics step)."""

from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["contacts_between", "contact_force"]


def contacts_between(data: mujoco.MjData, geoms_a: np.ndarray, geoms_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Active contacts between a geom of set A and a geom of set B (boolean masks over geom
    ids). Returns (contact indices, the A-side geom id of each)."""
    n = data.ncon
    if n == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    con = data.contact
    g1, g2 = con.geom1[:n], con.geom2[:n]
    ab = geoms_a[g1] & geoms_b[g2]
    ba = geoms_a[g2] & geoms_b[g1]
    idx = np.flatnonzero((ab | ba) & (con.efc_address[:n] >= 0))
    return idx, np.where(ab[idx], g1[idx], g2[idx])


def contact_force(model: mujoco.MjModel, data: mujoco.MjData, index: int, out: np.ndarray | None = None) -> np.ndarray:
    """Force of one contact in its contact frame: (normal, tangential 1, tangential 2) [N]."""
    f = np.zeros(6) if out is None else out
    mujoco.mj_contactForce(model, data, int(index), f)
    return f[:3]

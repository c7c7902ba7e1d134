"""One episode's training samples: the sampling grid, the masked unified action, the router
target, the proprioception and the images (the format is in `hmc_app.dataset.dataset`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmc_app.dataset.action_layout import ACTION_LAYOUT, EXPERTS, WHOLE_BODY_FIELDS, rotation_to_6d
from hmc_app.dataset.dataset import PROPRIO_SIZE
from hmc_app.errors import DatasetError

__all__ = ["intervention_segments", "SampleSettings", "episode_samples", "router_target", "resize_image", "phase_at"]

_EPS = 1e-9  # [s] tolerance when matching sample times to tick times


def router_target(times: np.ndarray, modality: np.ndarray, tau: float, n_experts: int = len(EXPERTS)) -> np.ndarray:
    """The router's training target per tick: onehot(modality) through a first-order
    low-pass filter with time constant `tau` [s], run forward from the first tick (which
    starts at its own one-hot). times (T,) [s], modality (T,) ids -> (T, n_experts)."""
    times = np.asarray(times, dtype=float)
    modality = np.asarray(modality, dtype=int)
    onehot = np.zeros((len(modality), n_experts))
    onehot[np.arange(len(modality)), modality] = 1.0
    if tau <= 0 or len(modality) == 0:
        return onehot
    alpha = 1.0 - np.exp(-np.diff(times) / tau)
    out = np.empty_like(onehot)
    g = onehot[0].copy()
    out[0] = g
    for i in range(1, len(modality)):
        g += alpha[i - 1] * (onehot[i] - g)
        out[i] = g
    return out


def intervention_segments(ep, times: np.ndarray) -> list[tuple[int, int]]:
    """The operator's corrections of a policy, as index ranges [lo, hi) into `times` [s]:
    the runs of samples at which the recording's ``control`` events say the operator drives
    and the owner before was a policy (a takeover, or the operator going on after the policy
    stopped), each until the next change of owner. Samples before the first ``control``
    event, the operator's driving before any policy, and the policy's own samples are not
    corrections. Runs shorter than two samples are dropped."""
    events = [e for e in ep.events if e.kind == "control" and "owner" in e.data]
    if not events:
        return []
    t = np.array([e.time for e in events])
    owners = [str(e.data["owner"]) for e in events]
    correcting = np.array([o == "operator" and i > 0 and owners[i - 1] == "policy" for i, o in enumerate(owners)])
    k = np.searchsorted(t, np.asarray(times) + _EPS, side="right") - 1
    inside = (k >= 0) & correcting[np.clip(k, 0, None)]
    out = []
    i, n = 0, len(inside)
    while i < n:
        if not inside[i]:
            i += 1
            continue
        j = i
        while j < n and inside[j] and k[j] == k[i]:
            j += 1
        if j - i >= 2:
            out.append((i, j))
        i = j
    return out


def phase_at(ep, times: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The scripted phase in force at each of `times` [s], as indices into the returned
    phase names: the recording's phase plan (metadata ``phase_plan``, the script's order),
    extended by any phase its ``phase`` events name that the plan does not; -1 before the
    first phase event and in recordings without any (teleoperation, policy rollouts)."""
    import json

    names: list[str] = []
    plan = ep.meta.get("phase_plan")
    if plan:
        try:
            names = [str(row["phase"]) for row in json.loads(plan)]
        except (ValueError, TypeError, KeyError):
            raise DatasetError(f"{ep.path}: metadata phase_plan is not a JSON list of phases") from None
    events = [e for e in ep.events if e.kind == "phase" and "phase" in e.data]
    for e in events:
        if str(e.data["phase"]) not in names:
            names.append(str(e.data["phase"]))
    out = np.full(len(times), -1, dtype=np.int16)
    if events:
        t = np.array([e.time for e in events])
        idx = np.array([names.index(str(e.data["phase"])) for e in events], dtype=np.int16)
        k = np.searchsorted(t, np.asarray(times) + _EPS, side="right") - 1
        out = np.where(k >= 0, idx[np.clip(k, 0, None)], -1).astype(np.int16)
    return out, names


@dataclass
class SampleSettings:
    """How `episode_samples` samples an episode (the build settings of `build_dataset`)."""

    rate: float
    image_size: int
    chunk: int
    position_only: bool
    recover: bool
    router_tau: float
    successful_only: bool = False
    interventions_only: bool = False


def resize_image(img: np.ndarray, size: int) -> np.ndarray:
    """An (H, W, 3) uint8 image resized to (size, size, 3), bilinear (the policy's input;
    rollouts use the same function so training and acting see the same pixels)."""
    from PIL import Image

    if img.shape[0] == size and img.shape[1] == size:
        return img
    return np.asarray(Image.fromarray(img).resize((size, size), Image.Resampling.BILINEAR))


def episode_samples(ep, s: SampleSettings) -> dict[str, Any] | None:
    """Arrays of one episode (None: no operator command, nothing to learn from)."""
    t_state = np.asarray(ep.state.time, dtype=float)
    if len(ep.command) == 0 or len(t_state) == 0:
        return None
    t0 = float(ep.command.time[0])
    t_end = float(t_state[-1])
    if t_end + _EPS < t0:
        return None
    n = int(math.floor((t_end - t0) * s.rate + 1e-6)) + 1
    grid = t0 + np.arange(n) / s.rate
    tick = np.clip(np.searchsorted(t_state, grid + _EPS, side="right") - 1, 0, None)
    ts = t_state[tick]

    cmd = ep.command.at(ts)
    prof = ep.profiles.at(ts)
    wb = ep.whole_body.at(ts)
    modality = np.asarray(cmd["modality"], dtype=np.int64)
    weights = np.asarray(cmd["weights"], dtype=float)

    L = ACTION_LAYOUT
    # The palm pose targets: /operator/palm_targets (foxglove.PosesInFrame) in recordings of
    # schema version 2, /operator/command in version 1; read_episode gives both alike.
    values = {
        "palm_position": cmd["palm_position"],
        "palm_rotation_6d": rotation_to_6d(cmd["palm_rotation"]),
        "q_d": cmd["q_d"],
        "position.kp": prof["position.kp"],
        "position.kd": prof["position.kd"],
        "joint_impedance.stiffness": prof["joint_impedance.stiffness"],
        "joint_impedance.damping": prof["joint_impedance.damping"],
        "cartesian_impedance.stiffness": prof["cartesian_impedance.stiffness"],
        "cartesian_impedance.damping": prof["cartesian_impedance.damping"],
        "hybrid.task_frame_6d": rotation_to_6d(prof["hybrid.task_frame"]),
        "hybrid.force_selection": prof["hybrid.force_selection"],
        "hybrid.force": prof["hybrid.force"],
        "hybrid.stiffness": prof["hybrid.stiffness"],
        "hybrid.damping": prof["hybrid.damping"],
        "weights": weights,
        "whole_body": np.stack([np.asarray(wb[k], dtype=float) for k in WHOLE_BODY_FIELDS], axis=-1),
    }
    action = L.join(values, batch_shape=(n,))
    onehot = np.zeros((n, len(EXPERTS)), dtype=bool)
    onehot[np.arange(n), modality] = True
    applies = (weights > 0) | onehot
    non_position = int(applies[:, 1:].any(axis=1).sum())
    if s.position_only:
        applies = np.zeros_like(applies)
        applies[:, 0] = True
    mask = L.mask(applies, router=not s.position_only)
    action *= mask

    # Router target at the control rate, from the first command's tick on.
    first = int(np.searchsorted(t_state, t0 - _EPS, side="left"))
    if s.position_only:
        target = np.zeros((n, len(EXPERTS)))
        target[:, 0] = 1.0
    else:
        tick_modality = np.asarray(ep.status.modality, dtype=np.int64)[first:]
        tick_modality = np.where(tick_modality < 0, modality[0], tick_modality)
        target = router_target(t_state[first:], tick_modality, s.router_tau)[tick - first]

    st = ep.state
    idx = tick
    proprio = np.concatenate(
        [
            np.asarray(st.q, dtype=float)[idx],
            np.asarray(st.dq, dtype=float)[idx],
            np.asarray(st.imu_quat, dtype=float)[idx],
            np.asarray(st.imu_gyro, dtype=float)[idx],
            np.asarray(ep.wrench_estimate.left, dtype=float)[idx],
            np.asarray(ep.wrench_estimate.right, dtype=float)[idx],
        ],
        axis=1,
    )
    if proprio.shape[1] != PROPRIO_SIZE:
        raise DatasetError(
            f"{ep.path}: proprioception has {proprio.shape[1]} entries, expected {PROPRIO_SIZE} "
            "(a robot with another joint count?)"
        )

    phase, phases = phase_at(ep, ts)

    images = np.zeros((n, s.image_size, s.image_size, 3), dtype=np.uint8)
    img_times = np.asarray(ep.images.times, dtype=float)
    img_idx = np.searchsorted(img_times, ts + _EPS, side="right") - 1 if len(img_times) else np.full(n, -1)
    image_valid = img_idx >= 0
    cache: dict[int, np.ndarray] = {}
    for k in np.flatnonzero(image_valid):
        j = int(img_idx[k])
        if j not in cache:
            cache.clear()  # indices only go up
            cache[j] = resize_image(ep.images[j], s.image_size)
        images[k] = cache[j]

    return {
        "image": images,
        "image_valid": image_valid,
        "proprio": proprio.astype(np.float32),
        "action": action.astype(np.float32),
        "action_mask": mask.astype(bool),
        "modality": modality,
        "router_target": target.astype(np.float32),
        "router_valid": np.full(n, not s.position_only),
        "whole_body": values["whole_body"].astype(np.float32),
        "time": ts.astype(np.float64),
        "frame_index": np.arange(n, dtype=np.int32),
        "position_only": np.full(n, s.position_only),
        "phase": phase,
        "_non_position": np.array(non_position),
        "_phases": phases,
    }

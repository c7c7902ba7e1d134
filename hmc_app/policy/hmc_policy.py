"""HMC-Policy: shared Transformer trunk, modality-specific expert heads, soft router, and a
whole-body commander head (the paper's "Learning Algorithm" section).

    v_t = f_vis(o_vis) in R^{N_v x d}        (small CNN over the head camera, a grid of tokens)
    p_t = f_prop(o_prop) in R^{N_p x d}      (MLP over proprioception, split into tokens)
    tau_t = f_time(phi(t)) in R^{1 x d}      (optional: MLP over a Fourier encoding of the
                                              episode time t, `time_features`)
    z_t = f_trunk([cls, v_t, p_t, tau_t])[cls]  (Transformer encoder, read at a learned token)
    a_{t,i} = g_i(z_t),  i in experts         (one MLP per expert, a chunk of K unified actions)
    g_t = softmax(r(z_t))                     (router; one belief per chunk step)
    a_hat_t = sum_i g_{t,i} a_{t,i},  a_wbc = h(z_t)

Actions and proprioception are normalised with the dataset's statistics (stored in the
model as buffers, so a checkpoint carries them); blending normalised actions equals blending
raw ones because the weights sum to one. Each expert head predicts only its own fields of
the unified action (`expert_masks`): the others are zero, as in the zero-padded data.

Losses (L1 over the entries the data marks valid, mean over them):

* stage "pretrain": L_pos = |a_pos - a_gt|_1 over the position expert's fields + |a_wbc - a_wbc_gt|_1
* stage "finetune"/"scratch": lambda_action |a_hat - a_gt|_1 + |a_wbc - a_wbc_gt|_1
  + lambda_router KL(g_gt || g)

The interface follows lerobot's: `forward(batch) -> (loss, info)`, `select_action(obs)`,
`reset()`.
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from hmc_app.policy.config import STAGES, HMCPolicyConfig

__all__ = ["HMCPolicy", "STAGES", "TIME_BASE_PERIOD", "time_features"]


#: Shortest period of the time encoding [s]; frequency k has period TIME_BASE_PERIOD * 2^k.
TIME_BASE_PERIOD = 0.5


def time_features(t: torch.Tensor, n: int) -> torch.Tensor:
    """Fourier encoding of times t [s] (shape (B,)): (B, 2n) with entries
    sin(2 pi t / P_k), cos(2 pi t / P_k), P_k = TIME_BASE_PERIOD * 2^k, k = 0..n-1 (n = 8
    spans 0.5 to 64 s). A script's phase boundaries are steps in time; a sum of sinusoids
    at these periods places them within a fraction of the shortest period, which one
    normalised scalar through an MLP resolves only coarsely."""
    periods = TIME_BASE_PERIOD * 2.0 ** torch.arange(n, dtype=torch.float32, device=t.device)
    phase = 2.0 * torch.pi * t.float()[:, None] / periods
    return torch.cat([torch.sin(phase), torch.cos(phase)], 1)


def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(d_in, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, d_out)
    )


class VisualTokenizer(nn.Module):
    """(B, H, W, 3) uint8 image -> (B, vis_grid^2, d) tokens."""

    def __init__(self, d: int, grid: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 5, stride=2, padding=2),
            nn.GELU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(64, 128, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(128, d, 3, stride=1, padding=1),
            nn.GELU(),
            nn.AdaptiveAvgPool2d(grid),
        )

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.permute(0, 3, 1, 2).float() / 255.0 - 0.5
        return self.net(x).flatten(2).transpose(1, 2)


class HMCPolicy(nn.Module):
    """The HMC-Policy (or, with `single_head`, the ACT-style baselines)."""

    # Buffers (`register_buffer` in __init__), declared for the type checker: nn.Module's
    # __getattr__ is typed Tensor | Module.
    expert_masks: torch.Tensor
    position_mask: torch.Tensor
    proprio_mean: torch.Tensor
    proprio_std: torch.Tensor
    action_mean: torch.Tensor
    action_std: torch.Tensor
    wbc_mean: torch.Tensor
    wbc_std: torch.Tensor
    action_stats_valid: torch.Tensor

    def __init__(self, config: HMCPolicyConfig) -> None:
        super().__init__()
        self.config = c = config
        d = c.d_model
        self.vis = VisualTokenizer(d, c.vis_grid)
        self.prop = nn.Sequential(
            nn.Linear(c.proprio_dim, c.head_hidden), nn.GELU(), nn.Linear(c.head_hidden, c.n_prop_tokens * d)
        )
        n_tokens = 1 + c.vis_grid**2 + c.n_prop_tokens + int(c.time_token > 0)
        if c.time_token:
            self.time_embed = nn.Sequential(
                nn.Linear(2 * c.time_token, c.head_hidden), nn.GELU(), nn.Linear(c.head_hidden, d)
            )
        self.cls = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.randn(1, n_tokens, d) * 0.02)
        layer = nn.TransformerEncoderLayer(
            d, c.n_heads, c.ff_dim, c.dropout, batch_first=True, norm_first=True, activation="gelu"
        )
        self.trunk = nn.TransformerEncoder(layer, c.n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        n_heads = 1 if c.single_head else c.n_experts
        self.experts = nn.ModuleList(_mlp(d, c.head_hidden, c.chunk * c.action_dim) for _ in range(n_heads))
        self.router = _mlp(d, c.head_hidden, c.chunk * c.n_experts)
        self.wbc = _mlp(d, c.head_hidden, c.chunk * c.wbc_dim)
        masks = torch.tensor(c.expert_masks, dtype=torch.float32)
        self.register_buffer("expert_masks", masks if not c.single_head else masks.amax(0, keepdim=True))
        self.register_buffer("position_mask", masks[0])
        for name, size in (("proprio", c.proprio_dim), ("action", c.action_dim), ("wbc", c.wbc_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))
        # 1 where the action statistics came from data (an entry the training data never
        # marked valid keeps mean 0, std 1 until a later dataset supplies them).
        self.register_buffer("action_stats_valid", torch.zeros(c.action_dim))
        self._queue: list[dict[str, torch.Tensor]] = []
        self._chunks: list[tuple[int, dict[str, torch.Tensor]]] = []  # (step it was predicted at, chunk)
        self._step = 0

    # -- normalisation -----------------------------------------------------------------------
    def set_normalization(self, stats: dict[str, tuple], *, action_valid=None, only_unseen: bool = False) -> None:
        """stats: {"proprio"|"action"|"wbc": (mean, std)}; std is floored at 1e-3.
        action_valid: which action entries the statistics cover (default all).
        only_unseen: change only the action entries whose statistics no dataset gave yet
        (fine-tuning: the pretrained heads keep the scale they learned; fields the
        pretraining data never held, e.g. impedance gains, take the new data's scale), and
        leave proprio and WBC statistics as they are."""
        valid = torch.ones(self.config.action_dim) if action_valid is None else torch.as_tensor(action_valid).float()
        for name, (mean, std) in stats.items():
            mean = torch.as_tensor(mean, dtype=torch.float32)
            std = torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-3)
            if only_unseen:
                if name != "action":
                    continue
                take = (self.action_stats_valid == 0) & (valid > 0)
                self.action_mean[take] = mean[take]
                self.action_std[take] = std[take]
                self.action_stats_valid[take] = 1.0
                continue
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(std)
            if name == "action":
                self.action_stats_valid.copy_(valid)

    # -- the network ------------------------------------------------------------------------
    def encode(self, image: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        c = self.config
        b = image.shape[0]
        prop = (proprio.float() - self.proprio_mean) / self.proprio_std
        parts = [self.cls.expand(b, -1, -1), self.vis(image), self.prop(prop).view(b, c.n_prop_tokens, c.d_model)]
        if c.time_token:  # the raw time [s], the last proprioception entry
            parts.append(self.time_embed(time_features(proprio[:, -1], c.time_token))[:, None])
        tokens = torch.cat(parts, 1)
        return self.norm(self.trunk(tokens + self.pos_embed)[:, 0])

    def heads(self, z: torch.Tensor) -> dict[str, torch.Tensor]:
        """Normalised per-expert actions (B, E, K, A), router logits (B, K, E), WBC (B, K, W)."""
        c = self.config
        b = z.shape[0]
        actions = torch.stack([head(z).view(b, c.chunk, c.action_dim) for head in self.experts], 1)
        actions = actions * self.expert_masks[None, :, None, :]
        logits = self.router(z).view(b, c.chunk, c.n_experts)
        wbc = self.wbc(z).view(b, c.chunk, c.wbc_dim)
        return {"expert_actions": actions, "router_logits": logits, "wbc": wbc}

    def blend(self, out: dict[str, torch.Tensor], *, mode: str | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(blended normalised action (B, K, A), weights (B, K, E)) under soft or argmax routing."""
        weights = F.softmax(out["router_logits"], -1)
        mode = mode or self.config.router
        if mode == "argmax":
            weights = F.one_hot(weights.argmax(-1), self.config.n_experts).float()
        elif mode == "position":
            weights = torch.zeros_like(weights)
            weights[..., 0] = 1.0
        acts = out["expert_actions"]
        if acts.shape[1] == 1:  # single head: the router only names the mode
            return acts[:, 0], weights
        return torch.einsum("bke,beka->bka", weights, acts), weights

    # -- training ---------------------------------------------------------------------------
    def forward(
        self, batch: dict[str, torch.Tensor], *, stage: str = "finetune"
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """batch: image (B,H,W,3) uint8, proprio (B,P), action (B,K,A), action_mask (B,K,A),
        wbc (B,K,W), chunk_mask (B,K) (chunk steps whose router target is valid), optional
        wbc_mask (B,K) (chunk steps that exist), router_target (B,K,E). Returns (loss, info)."""
        if stage not in STAGES:
            raise ValueError(f"stage must be one of {STAGES}")
        out = self.heads(self.encode(batch["image"], batch["proprio"]))
        action = (batch["action"].float() - self.action_mean) / self.action_std
        wbc = (batch["wbc"].float() - self.wbc_mean) / self.wbc_std
        chunk_mask = batch["chunk_mask"].float()
        wbc_mask = batch.get("wbc_mask", batch["chunk_mask"]).float()
        wbc_loss = _masked_l1(out["wbc"], wbc, wbc_mask[..., None].expand_as(wbc))
        info: dict[str, float] = {"wbc_l1": float(wbc_loss.detach())}
        if stage == "pretrain":
            mask = batch["action_mask"].float() * self.position_mask
            pos_loss = _masked_l1(out["expert_actions"][:, 0], action, mask)
            loss = pos_loss + wbc_loss
            info["position_l1"] = float(pos_loss.detach())
        else:
            blended, _ = self.blend(out, mode="soft")
            action_loss = _masked_l1(blended, action, batch["action_mask"].float())
            target = batch["router_target"].float()
            log_g = F.log_softmax(out["router_logits"], -1)
            kl = (target * (torch.log(target.clamp_min(1e-8)) - log_g)).sum(-1)
            router_loss = (kl * chunk_mask).sum() / chunk_mask.sum().clamp_min(1.0)
            loss = self.config.lambda_action * action_loss + wbc_loss + self.config.lambda_router * router_loss
            info.update(action_l1=float(action_loss.detach()), router_kl=float(router_loss.detach()))
        info["loss"] = float(loss.detach())
        return loss, info

    # -- acting -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget queued actions and past chunks (call at the start of an episode)."""
        self._queue.clear()
        self._chunks.clear()
        self._step = 0

    @property
    def queued(self) -> int:
        """Chunk steps still queued: 0 means the next `select_action` predicts a new chunk."""
        return len(self._queue)

    @torch.no_grad()
    def predict_chunk(self, image: torch.Tensor, proprio: torch.Tensor) -> dict[str, torch.Tensor]:
        """Raw (de-normalised) chunk for one observation batch: per-expert actions
        (B, E, K, A), blended action (B, K, A), weights (B, K, E), WBC (B, K, W). A single
        head's action stands for every expert (its profile fields are read per expert)."""
        out = self.heads(self.encode(image, proprio))
        blended, weights = self.blend(out)
        scale, shift = self.action_std, self.action_mean
        masks = self.expert_masks[None, :, None, :]
        experts = (out["expert_actions"] * scale + shift) * masks
        if experts.shape[1] == 1:
            experts = experts.expand(-1, self.config.n_experts, -1, -1)
        return {
            "expert_actions": experts,
            "action": blended * scale + shift,
            "weights": weights,
            "wbc": out["wbc"] * self.wbc_std + self.wbc_mean,
        }

    @torch.no_grad()
    def select_action(
        self, obs: dict[str, torch.Tensor], *, execute: int | None = None, ensemble: float | None = None
    ) -> dict[str, torch.Tensor]:
        """One step's action for one observation (image (H,W,3) uint8, proprio (P,)).

        Default: predicts a chunk and plays its first `execute` steps (default: all of it)
        before predicting again. With `ensemble` = m >= 0 (ACT's temporal ensembling): a
        chunk is predicted at every step, and the action for step t is the weighted mean of
        what every chunk still covering t predicted for it,

            a_t = sum_i w_i a_t^(i) / sum_i w_i,   w_i = exp(-m i),  i = 0 the oldest chunk,

        for every output (blended and per-expert actions, router weights, which stay on the
        simplex as a convex combination, and the whole-body command)."""
        if ensemble is not None:
            return self._ensembled(obs, float(ensemble))
        execute = self.config.chunk if execute is None else execute
        if not self._queue:
            chunk = self.predict_chunk(obs["image"][None], obs["proprio"][None])
            self._queue.extend(_chunk_step(chunk, k) for k in range(min(execute, self.config.chunk)))
        return self._queue.pop(0)

    def _ensembled(self, obs: dict[str, torch.Tensor], m: float) -> dict[str, torch.Tensor]:
        if not m >= 0:
            raise ValueError(f"temporal ensembling coefficient must be >= 0, got {m}")
        self._chunks.append((self._step, self.predict_chunk(obs["image"][None], obs["proprio"][None])))
        self._chunks = [(s, c) for s, c in self._chunks if self._step - s < self.config.chunk]
        steps = [_chunk_step(c, self._step - s) for s, c in self._chunks]  # oldest first
        w = torch.exp(-m * torch.arange(len(steps), dtype=torch.float32))
        w = w / w.sum()
        self._step += 1
        # a sum over at least one chunk: a Tensor, never the int 0 that `sum` starts from
        return {key: cast(torch.Tensor, sum(wi * st[key] for wi, st in zip(w, steps))) for key in steps[0]}

    # -- stage bookkeeping --------------------------------------------------------------------
    def stage_parameters(self, stage: str) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
        """(trainable parameters outside the trunk, trunk and tokenizer parameters) for a
        stage; in "pretrain" only the trunk, tokenizers, position head and WBC head train."""
        trunk = [
            *self.vis.parameters(),
            *self.prop.parameters(),
            *self.trunk.parameters(),
            *self.norm.parameters(),
            self.cls,
            self.pos_embed,
        ]
        if self.config.time_token:
            trunk += list(self.time_embed.parameters())
        if stage == "pretrain":
            heads = [*self.experts[0].parameters(), *self.wbc.parameters()]
        else:
            heads = [*self.experts.parameters(), *self.router.parameters(), *self.wbc.parameters()]
        return heads, trunk


def _chunk_step(chunk: dict[str, torch.Tensor], k: int) -> dict[str, torch.Tensor]:
    """Step k of a `predict_chunk` output for its first observation."""
    return {
        "expert_actions": chunk["expert_actions"][0, :, k],
        "action": chunk["action"][0, k],
        "weights": chunk["weights"][0, k],
        "wbc": chunk["wbc"][0, k],
    }


def _masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return ((pred - target).abs() * mask).sum() / mask.sum().clamp_min(1.0)

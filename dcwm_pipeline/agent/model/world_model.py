"""The DCWM world model: encoder → FSQ codes, categorical dynamics over codes, reward, critics, prior policy.

Everything downstream of the encoder reads a latent *feature* vector built from codes by the chosen
encoding (`codebook`: the codes themselves; `onehot`: one-hot code indices; `label`: the index as a
scalar). Planning feeds *expected* features, E[c'] = Σᵢ pᵢ c⁽ⁱ⁾ under the predicted categorical.

A multi-task model (`num_tasks` ≥ 1) also learns a task embedding (TD-MPC2's: `nn.Embedding(num_tasks, task_dim,
max_norm=1)`) concatenated into the input of every head: encoder, dynamics, reward, critic, actor and obs_actor. Its
methods then take each row's task index (`task`, long [B]); the critic and actors read the embedding detached, as
they read the codes, so only the world-model loss shapes it. A single-task model has no embedding and ignores `task`.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from dcwm_pipeline.agent.config import AgentConfig
from dcwm_pipeline.agent.model.fsq import FSQ
from dcwm_pipeline.agent.model.layers import EnsembleLinear, EnsembleMLP, mlp

# The heads a plan runs, which `planning_model` multiplies in bf16.
_PLANNED = ("dynamics", "reward", "critic", "actor")
# `plan_precision: auto` multiplies in bf16 when the dynamics' largest layer has at least this many weights.
_BF16_MIN_WEIGHTS = 1 << 20
# A row's sum of exp(logit − shift) below this means its own max lies > 69 below the shift: redo it with per-row maxima.
_UNDERFLOW = 1e-30


def _shift(logits: torch.Tensor, per_row: bool = False) -> torch.Tensor:
    """The constant subtracted before exp, detached (a softmax is shift-invariant, so it changes only rounding).

    On the CPU the max over each short row of 15 codes is ~7x slower than the max over all of a sample's positions
    (a long contiguous reduction), so the CPU takes the per-sample max and its callers fall back to per-row maxima in
    the rare call where a row's sum underflows; on a GPU the per-row max is cheap and needs no host sync to check.
    """
    if per_row or logits.device.type != "cpu" or logits.dim() < 2:
        return logits.detach().amax(-1, keepdim=True)
    return logits.detach().flatten(-2).amax(-1, keepdim=True).unsqueeze(-1)


def _exp_times(logits: torch.Tensor, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(exp(logits − m) @ values, exp(logits − m), m) for values [C, k] whose last column is ones (so the last output
    column holds each row's sum): per-sample m first, per-row m where some row's sum underflows (CPU only)."""
    m = _shift(logits)
    e = torch.exp(logits - m)
    out = e @ values
    # (the sums' column copied out first: amin over a strided column is ~4x slower than the copy and a contiguous one)
    if logits.device.type == "cpu" and bool(out[..., -1].detach().contiguous().amin() < _UNDERFLOW):
        m = _shift(logits, per_row=True)
        e = torch.exp(logits - m)
        out = e @ values
    return out, e, m


def softmax_expectation(logits: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Σᵢ softmax(logits)ᵢ · values[i, :-1] over the last axis, for logits [..., C] and values [C, k+1] = [v | 1].

    The softmax is never materialised: one exp, one matmul that gives numerators and normaliser together, one
    division of the small result (a sum over 15 codes is slow on the CPU; a matmul with them is not).
    """
    out, _, _ = _exp_times(logits, values)
    return out[..., :-1] / out[..., -1:]


def fast_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over a short last axis (15 codes): torch.softmax over rows of 15 runs ~3x slower on the CPU (its
    kernel is tuned for long rows)."""
    sums, e, _ = _exp_times(logits, logits.new_ones(logits.shape[-1], 1))
    return e / sums


def _log_sum_exp(logits: torch.Tensor) -> torch.Tensor:
    """log Σ exp over the last axis, [..., 1]."""
    sums, _, m = _exp_times(logits, logits.new_ones(logits.shape[-1], 1))
    return torch.log(sums) + m


def fast_log_softmax(logits: torch.Tensor) -> torch.Tensor:
    """log_softmax over a short last axis; same reasons as `fast_softmax`."""
    return logits - _log_sum_exp(logits)


def code_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of logits [..., C] against integer targets [...] (log Σ exp − the target's logit: the
    log-probabilities of the other codes are never formed)."""
    return (_log_sum_exp(logits).squeeze(-1) - logits.gather(-1, target.unsqueeze(-1)).squeeze(-1)).mean()


def code_hits(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per position, whether its target code has the highest logit (argmax over 15 codes is ~3x slower than this)."""
    picked = logits.gather(-1, target.unsqueeze(-1)).squeeze(-1)
    return picked >= logits.amax(-1)


def code_accuracy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Share of positions whose target code has the highest logit."""
    return code_hits(logits, target).float().mean()


def bf16_is_fast(device: torch.device) -> bool:
    """Whether bf16 matmuls run natively here: a CPU with AMX or AVX-512 BF16, a CUDA GPU that supports bf16."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    cpu = getattr(torch._C, "_cpu", None)
    return (
        device.type == "cpu"
        and cpu is not None
        and bool(cpu._is_amx_tile_supported() or cpu._is_avx512_bf16_supported())
    )


class WorldModel(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, cfg: AgentConfig, num_tasks: int = 0, task_dim: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.num_tasks, self.task_dim = (num_tasks, task_dim) if num_tasks and task_dim else (0, 0)
        k = self.task_dim  # each head's input grows by the embedding; 0 for a single-task model
        d, b, C = cfg.latent_dim, cfg.code_channels, cfg.num_codes
        self.fsq = FSQ(cfg.fsq_levels)
        self.feature_dim = {"codebook": d * b, "onehot": d * C, "label": d}[cfg.encoding]
        hidden = [cfg.mlp_dim, cfg.mlp_dim]
        self.encoder = mlp(obs_dim + k, [cfg.enc_dim], d * b)
        self.dynamics = mlp(self.feature_dim + act_dim + k, hidden, d * C)
        self.reward = mlp(self.feature_dim + (act_dim if cfg.reward_input == "code_action" else 0) + k, hidden, 1)
        self.critic = EnsembleMLP(cfg.num_q, self.feature_dim + act_dim + k, hidden, 1)
        self.actor = mlp(self.feature_dim + k, hidden, act_dim)
        self.obs_actor = mlp(obs_dim + k, hidden, act_dim) if cfg.prior_input == "obs" else None
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        # The prior acting reads (`prior_average` > 0): a running average of the live prior's weights, never trained.
        self.prior_avg = copy.deepcopy(self.live_prior).requires_grad_(False) if cfg.prior_average > 0 else None
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        labels = (self.fsq.codes_to_indices(self.fsq.codebook).float() / (C - 1)) * 2 - 1
        self.register_buffer("code_labels", labels, persistent=False)
        ones = torch.ones(C, 1)  # [values | 1]: expectations and the softmax normaliser in one matmul
        self.register_buffer("codebook_and_one", torch.cat([self.fsq.codebook, ones], 1), persistent=False)
        self.register_buffer("labels_and_one", torch.cat([labels.unsqueeze(1), ones], 1), persistent=False)
        # Made last, so a multi-task model's other heads draw their initial weights in a single-task model's order.
        self.task_emb = nn.Embedding(self.num_tasks, k, max_norm=1) if k else None

    # ---- the task embedding -------------------------------------------------------------------------
    def with_task(self, x: torch.Tensor, task: torch.Tensor | None, detach: bool = False) -> torch.Tensor:
        """x [B, ..., D] with each row's task embedding appended → [B, ..., D + task_dim] (x itself when
        single-task)."""
        if self.task_emb is None:
            return x
        if task is None:
            raise ValueError(f"a model of {self.num_tasks} tasks needs each row's task index")
        emb = self.task_emb(task)  # [B, k]; rows renormalised to norm ≤ 1 (max_norm) as they are looked up
        if detach:
            emb = emb.detach()
        emb = emb.view(emb.shape[0], *([1] * (x.dim() - 2)), emb.shape[-1]).expand(*x.shape[:-1], emb.shape[-1])
        return torch.cat([x, emb.to(x.dtype)], -1)

    @torch.no_grad()
    def add_task_row(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """Append an embedding row for a task the model has not learned: the mean of the learned rows (each at the
        norm a lookup gives it), a start between the tasks it knows; with `generator`, a random unit row drawn from
        it instead. The same Parameter grows, so optimisers keep it; returns it."""
        if self.task_emb is None:
            raise ValueError("a single-task model has no task embedding to grow")
        w = self.task_emb.weight
        if generator is None:
            unit = w * (1.0 / w.norm(dim=1, keepdim=True).clamp_min(1e-7)).clamp(max=1.0)
            row = unit.mean(0, keepdim=True)
        else:
            row = torch.randn(1, w.shape[1], generator=generator, dtype=w.dtype, device=generator.device)
            row = (row / row.norm()).to(w.device)
        w.data = torch.cat([w.data, row])
        w.grad = None  # of the old shape
        self.task_emb.num_embeddings += 1
        self.num_tasks += 1
        self.__dict__.pop("_planning_twin", None)  # built for the old size
        return w

    # ---- codes and features -------------------------------------------------------------------------
    def encode(self, obs: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """obs [..., obs_dim] → codes [..., d, b] on the FSQ grid (straight-through)."""
        z = self.encoder(self.with_task((obs - self.obs_mean) / self.obs_std, task))
        return self.fsq(z.unflatten(-1, (self.cfg.latent_dim, self.cfg.code_channels)))

    def features(self, codes: torch.Tensor) -> torch.Tensor:
        """codes [..., d, b] → features [..., F] by the configured encoding (gradients reach the codes)."""
        enc = self.cfg.encoding
        if enc == "codebook":
            return codes.flatten(-2)
        if enc == "label":
            digits = codes * self.fsq.half_width + self.fsq.half_width
            index = (digits * self.fsq.basis).sum(-1)
            return index / (self.cfg.num_codes - 1) * 2 - 1
        dist = ((codes.unsqueeze(-2) - self.fsq.codebook) ** 2).sum(-1)  # [..., d, C]
        soft = torch.softmax(-dist * 16.0, -1)
        hard = F.one_hot(self.fsq.codes_to_indices(codes), self.cfg.num_codes).to(codes.dtype)
        return (hard + soft - soft.detach()).flatten(-2)

    def expected_features(self, probs: torch.Tensor) -> torch.Tensor:
        """Features of the expected code under per-position code probabilities probs [..., d, C]."""
        enc = self.cfg.encoding
        if enc == "codebook":
            return (probs @ self.fsq.codebook).flatten(-2)
        if enc == "label":
            return probs @ self.code_labels
        return probs.flatten(-2)

    def expected_codes(self, logits: torch.Tensor) -> torch.Tensor:
        """E[c] [..., d, b] under softmax(logits [..., d, C]), the softmax never formed (`softmax_expectation`)."""
        return softmax_expectation(logits, self.codebook_and_one)

    def expected_features_of(self, logits: torch.Tensor) -> torch.Tensor:
        """`expected_features(softmax(logits))`, fused where the encoding allows (codebook, label)."""
        enc = self.cfg.encoding
        if enc == "codebook":
            return self.expected_codes(logits).flatten(-2)
        if enc == "label":
            return softmax_expectation(logits, self.labels_and_one).squeeze(-1)
        return fast_softmax(logits).flatten(-2)

    def bf16_plans_faster(self) -> bool:
        """`plan_precision: auto`'s rule: native bf16 here and planner matmuls big enough to gain from it."""
        largest = max(m.weight.numel() for m in self.dynamics if isinstance(m, nn.Linear))
        return largest >= _BF16_MIN_WEIGHTS and bf16_is_fast(self.codebook_and_one.device)

    # ---- heads ------------------------------------------------------------------------------------
    def dynamics_logits(
        self, feat: torch.Tensor, action: torch.Tensor, task: torch.Tensor | None = None
    ) -> torch.Tensor:
        out = self.dynamics(self.with_task(torch.cat([feat, action], -1), task))
        return out.unflatten(-1, (self.cfg.latent_dim, self.cfg.num_codes))

    def next_features(self, feat: torch.Tensor, action: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """Expected next features: the planner's one-step model."""
        return self.expected_features_of(self.dynamics_logits(feat, action, task))

    def planning_model(self, precision: str = "float32") -> WorldModel:
        """The model a plan scores candidates with (`plan_precision`): itself in float32, or a twin whose dynamics,
        reward, critic and actor multiply in bf16.

        "auto" is bf16 only where it pays: native bf16 and a dynamics output layer of ≥ 1M weights (`paper`: 3.9M).
        Below that (`small`: 0.25M) a plan is bound by its ~5,000 small ops, not its matmuls, and bf16's casts cost
        what its faster GEMMs save (benchmarks/README.md), so those presets plan, and learn to act, in fp32.

        The twin is built once and its weights refreshed from this model's at every call (a plan does not train them;
        ~3 ms at `paper`): LayerNorm, Mish, the softmax and the sums stay fp32, only the matmuls are bf16, where this
        CPU's AMX runs a planner-sized GEMM 3–4x the fp32 one. The planner only ranks candidates: the values of a
        plan's candidates correlate > 0.999 with fp32's (tests/test_fast_paths.py).
        """
        if precision == "auto":
            precision = "bfloat16" if self.bf16_plans_faster() else "float32"
        if precision == "float32":
            return self
        twin = self.__dict__.get("_planning_twin")  # kept outside the module tree: not a parameter, not in checkpoints
        if twin is None or twin.codebook_and_one.device != self.codebook_and_one.device:
            with torch.random.fork_rng(devices=[]):  # its random init is overwritten below; leave the global stream be
                twin = WorldModel(self.obs_dim, self.act_dim, self.cfg, self.num_tasks, self.task_dim)
            twin = twin.to(self.codebook_and_one.device).requires_grad_(False)
            for name in _PLANNED:
                for m in getattr(twin, name).modules():
                    if isinstance(m, nn.Linear | EnsembleLinear):
                        m.to(torch.bfloat16)
            self.__dict__["_planning_twin"] = twin
        with torch.no_grad():
            for name in _PLANNED + (("task_emb",) if self.task_emb is not None else ()):
                for dst, src in zip(getattr(twin, name).parameters(), getattr(self, name).parameters(), strict=True):
                    dst.copy_(src)
        return twin

    def sample_codes(self, logits: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Straight-through Gumbel-softmax sample of next codes (training rollouts): the forward value is the
        sampled code, the gradient that of the relaxed sample's expected code, softmax((logits + g) / τ) @ codebook.

        Gumbel noise from uniforms (-log(-log u)) rather than torch's exponential_ sampler, ~5x faster on CPU. The
        per-row max of the perturbed logits both marks the sample and stabilises the exp.
        """
        u = torch.rand(logits.shape, generator=generator, device=logits.device).clamp_(1e-10, 1.0 - 1e-7)
        y = (logits - u.log_().neg_().log_()) / self.cfg.gumbel_tau
        m = y.detach().amax(-1, keepdim=True)
        hard = (y.detach() == m).to(logits.dtype) @ self.fsq.codebook
        out = torch.exp(y - m) @ self.codebook_and_one
        soft = out[..., :-1] / out[..., -1:]
        return hard + (soft - soft.detach())

    def predict_reward(
        self, feat: torch.Tensor, action: torch.Tensor, next_feat: torch.Tensor, task: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Reward of the step feat --action--> next_feat.

        `code_action` (published) reads (c, a). `next_code` reads only the predicted next code, so an action
        is valued solely through its predicted consequence: on narrow offline data R(c, a) learns shortcuts
        such as "small actions come with high reward" (experts slow down at the goal), which MPPI exploits.
        """
        if self.cfg.reward_input == "code_action":
            return self.reward(self.with_task(torch.cat([feat, action], -1), task)).squeeze(-1)
        return self.reward(self.with_task(next_feat, task)).squeeze(-1)

    def q(
        self,
        feat: torch.Tensor,
        action: torch.Tensor,
        heads: torch.Tensor | None = None,
        target: bool = False,
        task: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Q values [E, B] of the ensemble (or of `heads`)."""
        net = self.critic_target if target else self.critic
        return net(self.with_task(torch.cat([feat, action], -1), task, detach=True), heads).squeeze(-1)

    def pi(self, feat: torch.Tensor, target: bool = False, task: torch.Tensor | None = None) -> torch.Tensor:
        return torch.tanh((self.actor_target if target else self.actor)(self.with_task(feat, task, detach=True)))

    @property
    def live_prior_name(self) -> str:
        """The head the prior policy's loss trains: the observation's actor (`prior_input` obs) or the codes' actor."""
        return "obs_actor" if self.obs_actor is not None else "actor"

    @property
    def live_prior(self) -> nn.Module:
        return getattr(self, self.live_prior_name)

    def prior_action(
        self, obs: torch.Tensor, feat: torch.Tensor, task: torch.Tensor | None = None, live: bool = False
    ) -> torch.Tensor:
        """The prior policy's action at a real observation (`prior_input`): from obs itself, or from its features;
        with the averaged weights when there are some (`prior_average`) and not `live` (the loss trains the live
        ones)."""
        net = self.live_prior if live or self.prior_avg is None else self.prior_avg
        x = feat if self.obs_actor is None else (obs - self.obs_mean) / self.obs_std
        return torch.tanh(net(self.with_task(x, task, detach=True)))

    def with_prior_average(self, weights: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A checkpoint's weights fitted to this model's `prior_avg`: one saved without an average starts it at the
        live prior's weights; an average this model does not keep is dropped."""
        weights = (
            {k: v for k, v in weights.items() if not k.startswith("prior_avg.")} if self.prior_avg is None else weights
        )
        if self.prior_avg is not None and not any(k.startswith("prior_avg.") for k in weights):
            live = self.live_prior_name + "."
            weights = {
                **weights,
                **{"prior_avg." + k[len(live) :]: v for k, v in weights.items() if k.startswith(live)},
            }
        return weights

    @staticmethod
    @torch.no_grad()
    def soft_update(net: nn.Module, target: nn.Module, tau: float) -> None:
        """Polyak averaging of `target` towards `net` (TD3's target networks)."""
        torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), tau)

    def set_obs_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.obs_mean.copy_(mean)
        self.obs_std.copy_(std.clamp_min(1e-3))


class TaskBound:
    """A multi-task model seen as a single-task one (the planner's `LatentModel`): every call gets the task of its rows
    from `tasks` [E], one per environment of the plan, rows environment-major as planners lay them out (row r of a call
    with B rows belongs to environment r // (B / E)). Planners need not know about tasks."""

    def __init__(self, model: WorldModel, tasks: torch.Tensor | None = None) -> None:
        self.model = model
        self.tasks = tasks  # set by the agent before each plan

    def _rows(self, x: torch.Tensor) -> torch.Tensor:
        if self.tasks is None:
            raise ValueError("TaskBound: no task set for this plan")
        E, B = self.tasks.shape[0], x.shape[0]
        if B % E:
            raise ValueError(f"{B} rows do not split into {E} environments' tasks")
        return self.tasks.repeat_interleave(B // E) if B != E else self.tasks

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.model.encode(obs, self._rows(obs))

    def features(self, codes: torch.Tensor) -> torch.Tensor:
        return self.model.features(codes)

    def next_features(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.model.next_features(feat, action, self._rows(feat))

    def planning_model(self, precision: str = "float32") -> TaskBound:
        return TaskBound(self.model.planning_model(precision), self.tasks)

    def predict_reward(self, feat: torch.Tensor, action: torch.Tensor, next_feat: torch.Tensor) -> torch.Tensor:
        return self.model.predict_reward(feat, action, next_feat, self._rows(feat))

    def q(
        self, feat: torch.Tensor, action: torch.Tensor, heads: torch.Tensor | None = None, target: bool = False
    ) -> torch.Tensor:
        return self.model.q(feat, action, heads, target, self._rows(feat))

    def pi(self, feat: torch.Tensor, target: bool = False) -> torch.Tensor:
        return self.model.pi(feat, target, self._rows(feat))

    def prior_action(self, obs: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        return self.model.prior_action(obs, feat, self._rows(obs))

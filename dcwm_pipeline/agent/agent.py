"""The DCWM agent: world model + critic + prior policy, their update, acting with its planner or the policy, and
building one from a checkpoint (`DCWMAgent.load`, `load_checkpoint`; the format itself is agent.checkpoint).

A multi-task agent (`tasks`, a TaskVocabulary) conditions every head on a learned task embedding: it acts for one
task at a time (`act(..., task=...)`), learns from batches whose rows name their task (`Batch.task`), and grows by a
task it has not seen (`add_task`). A single-task agent has no embedding and is what it always was."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from dcwm_pipeline.agent.checkpoint import (
    CheckpointInfo,
    check_sizes,
    load_state,
    read_checkpoint_info,
    save_checkpoint,
)
from dcwm_pipeline.agent.config import AgentConfig
from dcwm_pipeline.agent.model.world_model import TaskBound, WorldModel, code_accuracy, code_cross_entropy
from dcwm_pipeline.agent.planners import PLANNERS, PlanRecord, planner_entry, planner_keys
from dcwm_pipeline.agent.tasks import TaskVocabulary
from dcwm_pipeline.data.replay import Batch
from dcwm_pipeline.errors import DcwmError

POLICY_MODE = "policy"  # act with the prior policy alone; any other mode names a planner (agent.planners.PLANNERS)


def return_weights(episode_return: np.ndarray, best: np.ndarray, temperature: float) -> np.ndarray | None:
    """Per-sample actor-loss weights exp((R / best − 1) / temperature), rescaled to mean 1; None (all equal) when
    return weighting is off or some sample's best return is not above 0 (a ratio to it would mean nothing)."""
    best = np.asarray(best, np.float64)
    if temperature <= 0 or not (best > 0).all():
        return None
    w = np.exp((np.asarray(episode_return, np.float64) / best - 1.0) / temperature)
    return (w / w.mean()).astype(np.float32)


def own_mode(cfg: AgentConfig) -> str:
    """How an agent of this config acts when no mode is named: its planner's name, or the prior policy alone."""
    return cfg.planner.name if cfg.plan else POLICY_MODE


def act_modes() -> tuple[str, ...]:
    """The ways an agent acts: each registered planner's name, or the prior policy alone."""
    return (*PLANNERS, POLICY_MODE)


def resolve_device(name: str) -> torch.device:
    """'auto' → CUDA when present, else the CPU; asking for CUDA without one is a user error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda") and not name.startswith("cuda:"):
        raise DcwmError(f"unknown device {name!r}; use auto, cpu or cuda")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise DcwmError("--device cuda was asked for but no CUDA device is available; use --device auto or cpu")
    return torch.device(name)


TaskLike = int | str | None


class DCWMAgent:
    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        cfg: AgentConfig,
        device: torch.device | str = "cpu",
        seed: int = 0,
        tasks: TaskVocabulary | None = None,
    ) -> None:
        self.cfg, self.obs_dim, self.act_dim = cfg, obs_dim, act_dim
        self.tasks = tasks  # None: a single-task agent (no task embedding)
        self.device = torch.device(device)
        init = torch.Generator().manual_seed(seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(torch.randint(0, 2**31 - 1, (1,), generator=init)))
            self.model = WorldModel(
                obs_dim, act_dim, cfg, len(tasks) if tasks else 0, tasks.embedding_dim if tasks else 0
            ).to(self.device)
        m = self.model
        # one kernel per step, not ~10 passes: 2.8x on CPU
        fused = True if self.device.type in ("cpu", "cuda") else None
        embedding = [*m.task_emb.parameters()] if m.task_emb is not None else []  # learned by the world-model loss
        self.wm_optim = torch.optim.AdamW(
            [*m.encoder.parameters(), *m.dynamics.parameters(), *m.reward.parameters(), *embedding],
            lr=cfg.lr_wm,
            fused=fused,
        )
        self.critic_optim = torch.optim.Adam(m.critic.parameters(), lr=cfg.lr_ac, fused=fused)
        self._actor_params = [*m.actor.parameters(), *(m.obs_actor.parameters() if m.obs_actor is not None else [])]
        self.actor_optim = torch.optim.Adam(self._actor_params, lr=cfg.lr_ac, fused=fused)
        self.generator = torch.Generator(device=self.device).manual_seed(seed + 1)
        # A multi-task model is planned through a view that gives every call its task (set before each plan).
        self._bound = TaskBound(m) if m.task_emb is not None else None
        self.planner = planner_entry(cfg.planner.name).planner(self._bound or m, cfg, act_dim, self.generator)
        self.updates = 0
        self._actor_metrics: dict[
            str, torch.Tensor
        ] = {}  # the actor steps every other update; report its latest values

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The optimisers by the names the save format keeps their state under."""
        return {"wm": self.wm_optim, "critic": self.critic_optim, "actor": self.actor_optim}

    # ---- saving and loading (the format: agent.checkpoint) ---------------------------------------------
    def save(
        self,
        run_dir: str | Path,
        step: int,
        env_id: str,
        datasets: list[dict[str, Any]] | None = None,
        loop_state: dict[str, Any] | None = None,
        replay: dict[str, np.ndarray] | None = None,
        env: dict[str, Any] | None = None,
    ) -> Path:
        """Write <run_dir>/checkpoints/<step>/ (weights, optimisers, config, `loop_state`, the online `replay`
        buffer, the environment protocol `env`) atomically and point checkpoints/last at it."""
        return save_checkpoint(Path(run_dir), step, self, env_id, datasets or [], loop_state, replay, env)

    @classmethod
    def load(cls, path: str | Path, device: str = "auto") -> DCWMAgent:
        """A trained agent from a run folder (its last checkpoint), a checkpoint folder or `hf://USER/NAME[@REV]`,
        in evaluation mode; checkpoints of every earlier format load (agent.checkpoint.FORMAT_VERSION)."""
        return load_agent(path, device)

    def check_fits(self, spec: Any) -> None:
        """Refuse, in one line, an environment whose observation or action size is not this agent's."""
        check_sizes("the agent", self.obs_dim, self.act_dim, spec)

    # ---- tasks ---------------------------------------------------------------------------------------
    def task_index(self, task: TaskLike) -> int | None:
        """The embedding row of `task` (an id of the vocabulary, or a row); None for a single-task agent, which acts
        for its one task whatever it is told."""
        if self.tasks is None:
            return None
        if task is None:
            raise DcwmError(
                f"this agent learned {len(self.tasks)} tasks "
                f"({', '.join(self.tasks.ids[:5])}{', …' if len(self.tasks) > 5 else ''}): say which one it acts for"
            )
        if isinstance(task, str):
            return self.tasks.index(task)
        if not 0 <= int(task) < len(self.tasks):
            raise DcwmError(f"task index {task} is not one of the agent's {len(self.tasks)} tasks")
        return int(task)

    def add_task(self, task: str, start: str, seed: int = 0) -> int:
        """Learn a task not in the vocabulary: a new embedding row (only the embedding changes shape; its optimiser
        state gains a zero row), at the mean of the learned ones (`start` "mean") or a random unit row drawn from
        `seed` ("random"; FinetuneConfig.new_task_embedding says which); returned as the task's index."""
        if self.tasks is None:
            raise DcwmError("a single-task agent has no task vocabulary to add a task to")
        if task in self.tasks:
            return self.tasks.index(task)
        w = self.model.task_emb.weight
        before = w.shape
        if start not in ("mean", "random"):
            raise DcwmError(f"a new task's embedding starts at 'mean' or 'random', got {start!r}")
        self.model.add_task_row(torch.Generator().manual_seed(seed) if start == "random" else None)
        for optim in self.optimizers().values():
            state = optim.state.get(w, {})
            for key, value in list(state.items()):
                if torch.is_tensor(value) and tuple(value.shape) == tuple(before):
                    state[key] = torch.cat([value, value.new_zeros(1, before[1])])
        self.tasks = self.tasks.with_task(task, self.obs_dim, self.act_dim)
        return len(self.tasks) - 1

    def _task_rows(self, task: TaskLike, rows: int) -> torch.Tensor | None:
        index = self.task_index(task)
        return None if index is None else torch.full((rows,), index, dtype=torch.long, device=self.device)

    # ---- acting ------------------------------------------------------------------------------------
    @property
    def planner_config(self) -> Any:
        """The settings the agent plans with now: its config's, or those `set_planner` gave."""
        return self.planner.cfg

    def set_planner(self, **overrides: Any) -> None:
        """Plan with other settings than the trained ones (e.g. mppi_trust_radius=0.2 offline, or an online
        schedule's radius); the agent's config stays what it was built with."""
        keys = planner_keys(self.cfg.planner.name)
        bad = sorted(set(overrides) - set(keys))
        if bad:
            raise DcwmError(f"{', '.join(bad)}: not a planner setting; choose from {', '.join(keys)}")
        self.planner.cfg = dataclasses.replace(self.planner.cfg, **overrides)  # re-validates
        self.planner.reset()

    def effective_config(self) -> AgentConfig:
        """The config the agent acts with now (what a checkpoint and an evaluation record): its own, with the planner
        settings `set_planner` gave."""
        return (
            self.cfg
            if self.planner.cfg == self.cfg.planner
            else dataclasses.replace(self.cfg, planner=self.planner.cfg)
        )

    def reset(self) -> None:
        self.planner.reset()

    def act(
        self, obs: np.ndarray, mode: str | None = None, explore_std: float = 0.0, task: TaskLike = None
    ) -> np.ndarray:
        """obs [obs_dim] or [E, obs_dim] → action(s) in [-1, 1]; explore_std > 0 adds exploration. `mode`: the
        agent's planner (its name), "policy" (the prior policy alone), or None: the agent's own way (its config's
        `plan`). `task`: the task acted for (an id of a multi-task agent's vocabulary, or its index; every head the
        plan runs reads its embedding)."""
        return self.act_recorded(obs, mode, explore_std, task=task)[0]

    @torch.no_grad()
    def act_recorded(
        self,
        obs: np.ndarray,
        mode: str | None = None,
        explore_std: float = 0.0,
        record: bool = False,
        task: TaskLike = None,
    ) -> tuple[np.ndarray, PlanRecord | None]:
        """As `act`, with the plan's record when `record` (None when acting with the policy)."""
        single = obs.ndim == 1
        o = torch.as_tensor(np.atleast_2d(obs), dtype=torch.float32, device=self.device)
        rows = self._task_rows(task, o.shape[0])
        plan, mode = None, own_mode(self.cfg) if mode is None else mode
        if mode == self.cfg.planner.name:
            if self._bound is not None:
                self._bound.tasks = rows
            a, plan = self.planner.plan(o, explore_std, record=record)
        elif mode == POLICY_MODE:
            a = self.model.prior_action(o, self.model.features(self.model.encode(o, rows)), rows)
            if explore_std > 0:
                a = (a + explore_std * torch.randn(a.shape, generator=self.generator, device=self.device)).clamp(-1, 1)
        else:
            raise DcwmError(f"unknown act mode {mode!r}; use {self.cfg.planner.name} or {POLICY_MODE}")
        out = a.cpu().numpy().astype(np.float32)
        return (out[0] if single else out), plan

    # ---- learning ----------------------------------------------------------------------------------
    def _tensors(self, batch: Batch) -> dict[str, torch.Tensor]:
        s = self.cfg.reward_scale
        t = lambda x: torch.as_tensor(x, dtype=torch.float32, device=self.device)  # noqa: E731
        out = {
            "obs": t(batch.obs),
            "act": t(batch.actions),
            "rew": t(batch.rewards) * s,
            "ret": t(batch.nstep_return) * s,
            "disc": t(batch.nstep_discount),
            "next": t(batch.nstep_obs),
        }
        weights = return_weights(batch.episode_return, batch.best_return, self.cfg.bc_return_temperature)
        if weights is not None:
            out["weight"] = t(weights)
        if self.tasks is not None:
            if batch.task is None:
                raise ValueError("a multi-task agent learns from batches whose rows name their task (Batch.task)")
            out["task"] = torch.as_tensor(batch.task, dtype=torch.long, device=self.device)
        return out

    def world_model_loss(self, b: dict[str, torch.Tensor], log: bool = True) -> tuple[torch.Tensor, dict[str, float]]:
        """Horizon rollout in latent space: consistency (CE on next-code indices, or MSE) + reward MSE, weighted ρᵗ.

        `log` False skips the metrics (accuracy, codebook usage, host syncs): the loss and its gradients are the same.
        """
        cfg, m = self.cfg, self.model
        H, task = b["act"].shape[1], b.get("task")
        with torch.no_grad():
            target_codes = m.encode(b["obs"][:, 1:], task)
            target_idx = m.fsq.codes_to_indices(target_codes)
        feat = m.features(m.encode(b["obs"][:, 0], task))
        total = 0.0
        weight_sum = 0.0
        cons_sum, rew_sum, acc_sum = [], [], []
        metrics: dict[str, float] = {}
        encoder_bc = 0.0
        if cfg.bc_encoder_coef > 0:  # the actor's weights are held fixed here: only the encoder learns from it
            frozen = {k: v.detach() for k, v in m.actor.named_parameters()}
            bc = F.mse_loss(
                torch.tanh(torch.func.functional_call(m.actor, frozen, (m.with_task(feat, task, detach=True),))),
                b["act"][:, 0],
            )
            encoder_bc = cfg.bc_encoder_coef * bc
            if log:
                metrics["encoder_bc_loss"] = float(bc.detach())
        for t in range(H):
            a = b["act"][:, t]
            logits = m.dynamics_logits(feat, a, task)
            if cfg.consistency == "ce":
                cons = code_cross_entropy(logits, target_idx[:, t])
            else:
                cons = F.mse_loss(m.expected_codes(logits), target_codes[:, t])
            if cfg.dynamics == "stochastic":
                next_codes = m.sample_codes(logits, self.generator)
            else:
                next_codes = m.expected_codes(logits)
            next_feat = m.features(next_codes)
            rew = F.mse_loss(m.predict_reward(feat, a, next_feat, task), b["rew"][:, t])
            w = cfg.rho**t
            total = total + w * (cfg.consistency_coef * cons + cfg.reward_coef * rew)
            weight_sum += w
            if log:
                cons_sum.append(cons.detach())
                rew_sum.append(rew.detach())
                acc_sum.append(code_accuracy(logits.detach(), target_idx[:, t]))
            feat = next_feat
        if log:
            d, C = cfg.latent_dim, cfg.num_codes  # codes used at each position, from one bincount over (position, code)
            flat = (target_idx[:, 0] + torch.arange(d, device=target_idx.device) * C).flatten()
            used = (torch.bincount(flat, minlength=d * C).view(d, C) > 0).float().sum(-1).mean() / C
            means = torch.stack(
                [torch.stack(cons_sum).mean(), torch.stack(rew_sum).mean(), torch.stack(acc_sum).mean(), used]
            ).tolist()
            metrics.update(zip(("consistency_loss", "reward_loss", "next_code_acc", "codebook_usage"), means))
        return total / weight_sum + encoder_bc, metrics

    def update(self, batch: Batch, log: bool = True) -> dict[str, float]:
        """One gradient step of world model and critic; the actor and targets every `actor_update_freq`.

        Returns the metrics when `log` (else {}): the learning is the same either way, but metrics cost reductions
        and host syncs that the steps between logged ones need not pay.
        """
        cfg, m = self.cfg, self.model
        b = self._tensors(batch)
        wm_loss, metrics = self.world_model_loss(b, log)
        self.wm_optim.zero_grad(set_to_none=True)
        wm_loss.backward()
        wm_params = [p for g in self.wm_optim.param_groups for p in g["params"]]
        grad_norm = torch.nn.utils.clip_grad_norm_(wm_params, cfg.grad_clip)
        self.wm_optim.step()

        task = b.get("task")
        with torch.no_grad():  # critic and actor learn on detached codes: no value gradient reaches the encoder
            feat0 = m.features(m.encode(b["obs"][:, 0], task))
            featn = m.features(m.encode(b["next"], task))
            noise = torch.randn(b["act"][:, 0].shape, generator=self.generator, device=self.device) * cfg.policy_noise
            an = (m.pi(featn, target=True, task=task) + noise.clamp(-cfg.noise_clip, cfg.noise_clip)).clamp(-1, 1)
            heads = torch.randperm(cfg.num_q, generator=self.generator, device=self.device)[:2]
            y = b["ret"] + b["disc"] * m.q(featn, an, heads, target=True, task=task).min(0).values
        q = m.q(feat0, b["act"][:, 0], task=task)
        critic_loss = ((q - y.unsqueeze(0)) ** 2).mean()  # a mean over heads and samples, as in the reference
        self.critic_optim.zero_grad(set_to_none=True)
        critic_loss.backward()
        torch.nn.utils.clip_grad_norm_(m.critic.parameters(), cfg.grad_clip)
        self.critic_optim.step()
        m.soft_update(m.critic, m.critic_target, cfg.tau)  # the Q target follows every critic step

        if self.updates % cfg.actor_update_freq == 0:
            self._actor_step(b, feat0)
        self.updates += 1
        if not log:
            return {}
        values = torch.stack([grad_norm, wm_loss.detach(), critic_loss.detach(), q.detach().mean(), y.mean()]).tolist()
        metrics.update(zip(("wm_grad_norm", "wm_loss", "critic_loss", "q_mean", "q_target"), values))
        metrics.update({k: float(v) for k, v in self._actor_metrics.items()})
        return metrics

    def update_prior(self, batch: Batch) -> dict[str, float]:
        """One step of the prior policy alone (TD3+BC against the current critic), world model and critic held fixed:
        cheap, so pretraining can give the policy the many more steps behaviour cloning needs."""
        b = self._tensors(batch)
        with torch.no_grad():
            feat0 = self.model.features(self.model.encode(b["obs"][:, 0], b.get("task")))
        self._actor_step(b, feat0)
        return {k: float(v) for k, v in self._actor_metrics.items()}

    def _actor_step(self, b: dict[str, torch.Tensor], feat0: torch.Tensor) -> None:
        cfg, m = self.cfg, self.model
        m.critic.requires_grad_(False)
        heads = torch.randperm(cfg.num_q, generator=self.generator, device=self.device)[:2]
        weight, task = b.get("weight"), b.get("task")
        actor_loss = self._actor_loss(m.pi(feat0, task=task), feat0, heads, b["act"][:, 0], weight, "bc_loss", task)
        if m.obs_actor is not None:  # the observation's actor head: the same loss, the same critic heads
            a_obs = m.prior_action(b["obs"][:, 0], feat0, task, live=True)
            actor_loss = actor_loss + self._actor_loss(a_obs, feat0, heads, b["act"][:, 0], weight, "obs_bc_loss", task)
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward()
        torch.nn.utils.clip_grad_norm_(self._actor_params, cfg.grad_clip)
        self.actor_optim.step()
        m.critic.requires_grad_(True)
        m.soft_update(m.actor, m.actor_target, cfg.tau)  # the policy target follows actor steps only
        if m.prior_avg is not None:  # the averaged prior that acting reads follows the live one
            m.soft_update(m.live_prior, m.prior_avg, 1.0 - cfg.prior_average)
        self._actor_metrics["actor_loss"] = actor_loss.detach()  # a tensor: read only when a step logs

    def _actor_loss(
        self,
        a: torch.Tensor,
        feat: torch.Tensor,
        heads: torch.Tensor,
        data_act: torch.Tensor,
        weight: torch.Tensor | None,
        bc_key: str,
        task: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """TD3(+BC): −Q of the mean of 2 random heads, as the reference's actor, plus the BC term when bc_alpha > 0;
        each sample's loss times its return weight when there is one (`bc_return_temperature`)."""
        qa = self.model.q(feat, a, heads, task=task).mean(0)
        loss = -qa.mean() if weight is None else -(weight * qa).mean()
        if self.cfg.bc_alpha > 0:  # TD3+BC: keep the actor near the data where Q is untrustworthy
            lam = self.cfg.bc_alpha / qa.abs().mean().detach().clamp_min(1e-6)
            bc = F.mse_loss(a, data_act) if weight is None else (weight * ((a - data_act) ** 2).mean(-1)).mean()
            loss = lam * loss + bc
            self._actor_metrics[bc_key] = bc.detach()
        return loss

    @torch.no_grad()
    def evaluate_model(self, batch: Batch) -> dict[str, float]:
        """Held-out world-model quality: one-step and horizon next-code accuracy (expected codes), reward error."""
        m, b = self.model, self._tensors(batch)
        task = b.get("task")
        target_idx = m.fsq.codes_to_indices(m.encode(b["obs"][:, 1:], task))
        feat = m.features(m.encode(b["obs"][:, 0], task))
        accs, errs = [], []
        for t in range(b["act"].shape[1]):
            a = b["act"][:, t]
            logits = m.dynamics_logits(feat, a, task)
            accs.append(float(code_accuracy(logits, target_idx[:, t])))
            next_feat = m.expected_features_of(logits)
            errs.append(
                float((m.predict_reward(feat, a, next_feat, task) - b["rew"][:, t]).abs().mean())
                / self.cfg.reward_scale
            )
            feat = next_feat
        return {
            "heldout_next_code_acc": accs[0],
            "heldout_horizon_code_acc": float(np.mean(accs)),
            "heldout_reward_mae": errs[0],
            "heldout_horizon_reward_mae": float(np.mean(errs)),
        }


def load_checkpoint(
    source: str | Path | CheckpointInfo,
    device: str = "auto",
    agent: DCWMAgent | None = None,
    with_training_state: bool = True,
) -> tuple[DCWMAgent, CheckpointInfo]:
    """Rebuild the agent of a checkpoint (or load it into `agent`), with optimisers and RNG when
    `with_training_state`. `source` is a path (read and checked here) or the `CheckpointInfo` a command already read."""
    info = source if isinstance(source, CheckpointInfo) else read_checkpoint_info(source)
    if agent is None:
        agent = DCWMAgent(info.obs_dim, info.act_dim, info.config, resolve_device(device), tasks=info.tasks)
    load_state(agent, info, with_training_state)
    return agent, info


def load_agent(source: str | Path | CheckpointInfo, device: str = "auto") -> DCWMAgent:
    """The agent API for later stages: weights from a run folder (its last checkpoint), a checkpoint folder, an
    hf:// agent or a `CheckpointInfo` already read, in evaluation mode."""
    agent, _ = load_checkpoint(source, device, with_training_state=False)
    agent.model.eval()
    return agent

"""DQN waypoint planner (§3.2.2-3.2.4, §5.2.2), CleanRL style: replay, TD update, loop.

Owns the training of the Q-network (`train.planner_net` owns the network and its plain-data
description): the replay buffer, the TD loss (`td_loss`, which pruning uses too),
epsilon-greedy acting with action masking, the target network, the curriculum (progressive
learning: W_max x1.5 per stage; controlled environment: +5 obstacles per stage), the
stochastic action reinitialization of §5.2.2 (the decision rule of `uav.planner_policy`),
checkpoint/resume and the training curves. Input checks raise `uav.errors.InputError`.
The 'plan' preset (frozen value-propagation features, learned Q head, world families) has its
own trainer, train/dqn_plan.py, which reuses this module's config, presets, schedules and
shipping; `train.dqn_plan.train_planner` dispatches by preset.
Must not: define the MDP (train/planner_env.py) or evaluate (train/eval_planner.py).

Choices (and why)
-----------------
- Loss: Huber (smooth L1, delta 1). Rewards mix +-5 terminal terms with about -0.5 per move;
  early TD errors of several units would give MSE gradients that swamp the small per-move
  differences. Huber clips the gradient at 1, as the DQN paper's error clipping does.
- Double DQN targets (default): with 26 actions the plain max over noisy Q estimates
  overestimates, and on 10^3 worlds plain DQN did not learn (750 episodes, targets within 5
  cells: greedy training success 0.4-3 % for plain DQN with either reward, 70 % with Double DQN).
- Acting and targets use the environment's legal-move mask (`uav.moves.safe_action_mask` by
  default: the move's whole bounding box in the grid and free, no corner cutting; the map is
  part of the state). Collisions can still happen: the trajectory may bulge.
- Target network: a hard copy every `target_update` updates of the whole state dict,
  parameters AND batch-norm running statistics (the target net runs in eval mode, so its
  running mean/var are what it computes with).
- Batch norm: the online net acts in eval mode (running statistics) and the target net runs in
  eval mode; classic train-mode BN in the loss (batch statistics) made the learned Q values
  differ from the ones used for acting and targets, and on mostly-empty grids (whose conv
  features have tiny batch variance) DQN did not learn at all (6^3 empty world: 9 % greedy
  success vs 99 % without BN after the same 2500 episodes). So by default (bn_mode='running')
  each update first refreshes the running statistics with a no-grad batch-mode pass and then
  computes the loss in eval mode: one set of statistics everywhere.
- Inputs are scaled inside the network (grid x 0.1, state x `state_scale`); the scales are in
  the config so an exporter applies the same.
- Resume restores weights, optimizer, learning-rate schedule, counters, RNG streams, curriculum
  and curves; the replay buffer is not saved (it would be ~100 MB) and is refilled before
  learning resumes (`learning_starts`).
- Training scenarios come from np.random.SeedSequence((TRAIN_STREAM, seed)): a stream no
  integer evaluation seed (np.random.default_rng(S)) produces.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from train.checkpoint import load_checkpoint, save_checkpoint
from train.planner_env import N_ACTIONS, STATE_DIM, BatchedPlannerEnv, PlannerEnvConfig
from train.planner_net import QNetwork, count_flops, count_params, network_config
from train.threads import single_threaded
from uav.errors import InputError
from uav.planner_policy import NEG, ReinitPolicy, masked_argmax, random_legal

KIND = "planner_dqn"
TRAIN_STREAM = 0x7EA1_D9A0  # spawn key that separates training worlds from evaluation seeds


# ---------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------
@dataclass
class DQNConfig:
    """Hyperparameters of one training run (defaults: the 'default' preset)."""

    preset: str = "default"
    """Network size: 'default' (trains on 2 CPU cores) or 'thesis' (Table 5.1)."""
    seed: int = 1
    """Seed of the network init, exploration and the training scenario stream."""
    size: int = 10
    """Grid cells per axis N."""
    episodes: int = 25_000
    """Training episodes (all parallel environments together)."""
    max_minutes: float = 0.0
    """Stop (with a checkpoint) after this wall time; 0 = no limit."""
    num_envs: int = 16
    """Scenarios stepped together by the batched environment."""
    reward: str = "navigation_gain"
    """'thrust' (eq. 3.4) or 'navigation_gain' (§5.2.2 refactoring)."""
    gamma: float = 0.95
    """Discount factor."""
    lr: float = 1e-3
    """Adam learning rate at the start. §3.2.3 starts at 1e-4 (the 'thesis' preset does); the
    2-core 'default' budget allows ~10x fewer updates, so it starts at 1e-3 and decays."""
    lr_decay: float = 0.5
    """Stepwise decay: the learning rate is multiplied by this every `lr_decay_every` updates."""
    lr_decay_every: int = 50_000
    """Updates between learning-rate decay steps."""
    batch_size: int = 32
    """Minibatch size (§3.2.3)."""
    buffer_size: int = 50_000
    """Replay capacity in transitions."""
    learning_starts: int = 1_000
    """Transitions collected before the first update."""
    updates_per_step: int = 4
    """Gradient updates per batched environment step (num_envs transitions)."""
    target_update: int = 500
    """Updates between hard copies of the online net into the target net."""
    eps_start: float = 1.0
    """Initial exploration rate."""
    eps_end: float = 0.05
    """Final exploration rate."""
    eps_fraction: float = 0.1
    """Fraction of the episodes over which epsilon decays linearly."""
    double: bool = True
    """Double DQN targets (the online net chooses the next action, the target net values it)."""
    loss: str = "huber"
    """'huber' (default, see module docstring) or 'mse'."""
    progressive: bool = True
    """Progressive learning: W_max starts at `w_max_start` and grows x`w_max_growth` per stage."""
    w_max_start: int = 20
    """W_max of the first stage (the dissertation's 100 for the thesis preset)."""
    w_max_growth: float = 1.5
    """Growth factor of W_max per stage."""
    w_max_final: int = 100
    """W_max cap (and W_max throughout when progressive is off)."""
    distance_per_step: float = 0.25
    """Progressive learning: targets at most distance_per_step * W_max cells from the start."""
    controlled: bool = True
    """Controlled environment: obstacles in [0, k] with k = 0, 5, 10, ... per stage, up to `obstacles_final`."""
    obstacles_step: int = 5
    """Obstacle increment per stage."""
    obstacles_final: int = 25
    """Obstacle cap (uniform [0, obstacles_final] throughout when controlled is off)."""
    stage_fraction: float = 0.08
    """Episodes per curriculum stage as a fraction of `episodes` (5000 of the thesis's 50000)."""
    reinit: bool = True
    """Stochastic action reinitialization (§5.2.2): after a collision the move is rejected and the
    next action is drawn among the top-M legal actions."""
    top_m: int = 3
    """M of the top-M random choice."""
    bn_mode: str = "running"
    """'running': the loss uses batch norm's running statistics, refreshed by a no-grad batch-mode
    pass per update (acting, target and loss agree); 'batch': classic train-mode BN in the loss."""
    log_every: int = 200
    """Episodes between curve points."""
    checkpoint_every: int = 2_000
    """Episodes between checkpoints."""
    threads: int = 1
    """torch threads (the machine's 2 cores are shared)."""
    families: str = ""
    """Comma-separated `uav.world_families` families to train on ('' = the random-obstacle worlds of
    the curriculum above). Used by the 'plan' preset's trainer (train/dqn_plan.py)."""
    holdout: str = ""
    """Family left out of training entirely (validated, never trained on)."""
    difficulty_start: float = 0.25
    """Per-family curriculum: the difficulty cap starts here and grows linearly to 1 ..."""
    difficulty_fraction: float = 0.5
    """... over this fraction of the episodes; each world's difficulty is uniform in [0, cap]."""
    gains: str = "default"
    """Trajectory weights of the lower level while training ('plan' trainer): 'default' (the
    `uav.trajectory` defaults) or 'ga' (`uav.gains.select_gains(seed=0)`, §3.4.2). Stored with
    the checkpoint (env config and network config 'trajectory_gains') and so in the bundle."""
    collide_reward: float = -10.0
    """R_p of a collision (eq. 3.4's -10). Raw acting needs a collision to cost more than any
    wandering (about -1 per move, -1 / (1 - gamma) = -20 in total): the 'plan' preset uses -60."""
    n_step: int = 1
    """n-step returns (1 = one-step TD targets)."""
    act_policy: str = "masked"
    """Acting while training: 'masked' (legal moves, reinitialization) or 'raw' (argmax over all 26
    moves, exploration over all 26; a collided move is a terminal transition)."""
    demo_episodes: int = 0
    """Demonstration stage (DQfD, Hester et al. 2018; 0 = none): A* plans (train/planning_baselines.py)
    flown on this many training worlds fill a separate demonstration replay ..."""
    demo_updates: int = 0
    """... the head is pretrained on it for this many updates (TD + large-margin loss) ..."""
    demo_ratio: float = 0.25
    """... and this share of every later minibatch comes from it (with the margin loss)."""
    demo_margin: float = 0.8
    """Margin l(a_E, a) of the large-margin loss on demonstrated moves."""
    demo_weight: float = 1.0
    """Weight lambda of the large-margin loss."""
    validate_every: int = 0
    """Episodes between validation rollouts (raw and masked, per family; 0 = none)."""
    val_scenarios: int = 40
    """Validation scenarios per family (validation seeds, never the benchmark's test seed)."""
    val_seed: int = 7
    """Seed of the validation worlds (a SeedSequence stream apart from training and test seeds)."""

    def __post_init__(self):
        if self.loss not in ("huber", "mse"):
            raise InputError(f"loss must be 'huber' or 'mse', got {self.loss!r}")
        if self.bn_mode not in ("running", "batch"):
            raise InputError(f"bn_mode must be 'running' or 'batch', got {self.bn_mode!r}")


# ---------------------------------------------------------------------------------------
# replay buffer
# ---------------------------------------------------------------------------------------
class ReplayBuffer:
    """Uniform replay of (grid, state, action, reward, next grid, next state, next mask, done).

    Grids are stored as int8 (the encoding's values -10, 0, 1, 10 are exact), 1 kB per grid.
    """

    def __init__(self, capacity: int, size: int, rng: np.random.Generator):
        n3 = (capacity, size, size, size)
        self.grid = np.zeros(n3, dtype=np.int8)
        self.next_grid = np.zeros(n3, dtype=np.int8)
        self.state = np.zeros((capacity, STATE_DIM), dtype=np.float32)
        self.next_state = np.zeros((capacity, STATE_DIM), dtype=np.float32)
        self.next_mask = np.zeros((capacity, N_ACTIONS), dtype=bool)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.done = np.zeros(capacity, dtype=np.float32)
        self.capacity, self.pos, self.full, self.rng = capacity, 0, False, rng

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    def add(self, grid, state, action, reward, next_grid, next_state, next_mask, done) -> None:
        k = len(action)
        idx = (self.pos + np.arange(k)) % self.capacity
        self.grid[idx], self.state[idx], self.action[idx], self.reward[idx] = grid, state, action, reward
        self.next_grid[idx], self.next_state[idx], self.next_mask[idx] = next_grid, next_state, next_mask
        self.done[idx] = done
        self.full = self.full or self.pos + k >= self.capacity
        self.pos = int((self.pos + k) % self.capacity)

    def sample(self, n: int) -> dict:
        idx = self.rng.integers(0, len(self), size=n)
        t = torch.from_numpy
        return {
            "grid": t(self.grid[idx].astype(np.float32)), "state": t(self.state[idx]),
            "action": t(self.action[idx]), "reward": t(self.reward[idx]),
            "next_grid": t(self.next_grid[idx].astype(np.float32)), "next_state": t(self.next_state[idx]),
            "next_mask": t(self.next_mask[idx]), "done": t(self.done[idx]),
        }


# ---------------------------------------------------------------------------------------
# acting
# ---------------------------------------------------------------------------------------
@torch.no_grad()
def q_values(net: QNetwork, obs: dict) -> np.ndarray:
    """(B, 26) Q values (eval mode, float32 numpy) for an observation dict."""
    net.eval()
    return net(torch.from_numpy(obs["grid"]), torch.from_numpy(obs["state"])).numpy()


def td_loss(q_net, target, batch: dict, cfg: DQNConfig) -> torch.Tensor:
    """The TD loss of one replay minibatch (`ReplayBuffer.sample`), as `cfg` says: the batch-norm
    mode (cfg.bn_mode), Double DQN or plain max targets over the next state's legal moves
    (cfg.double), discount cfg.gamma, Huber or MSE (cfg.loss). Training and pruning both use it.

    'running' first refreshes the online net's BN running statistics with a no-grad batch-mode
    pass and leaves the net in eval mode; 'batch' leaves it in train mode. The target net is
    called as it is (the caller keeps it in eval mode).
    """
    if cfg.bn_mode == "running":
        # CRUCIAL: acting, the target and the loss must all see the same BN statistics.
        # The batch-mode forward only refreshes the running mean/var; the loss is
        # computed in eval mode (running statistics), like acting and the target.
        with torch.no_grad():
            q_net.train()
            q_net(batch["grid"], batch["state"])
        q_net.eval()
    else:
        q_net.train()
    with torch.no_grad():
        q_next = target(batch["next_grid"], batch["next_state"])
        legal = batch["next_mask"] | ~batch["next_mask"].any(dim=1, keepdim=True)
        if cfg.double:  # Double DQN: the online net picks, the target net values
            was_training = q_net.training
            q_net.eval()
            pick = torch.where(legal, q_net(batch["next_grid"], batch["next_state"]),
                               torch.full_like(q_next, NEG)).argmax(dim=1, keepdim=True)
            q_net.train(was_training)
            q_next = q_next.gather(1, pick).squeeze(1)
        else:
            q_next = torch.where(legal, q_next, torch.full_like(q_next, NEG)).max(dim=1).values
        td_target = batch["reward"] + cfg.gamma * q_next * (1.0 - batch["done"])
    q_taken = q_net(batch["grid"], batch["state"]).gather(1, batch["action"][:, None]).squeeze(1)
    loss_fn = F.smooth_l1_loss if cfg.loss == "huber" else F.mse_loss
    return loss_fn(q_taken, td_target)


# ---------------------------------------------------------------------------------------
# curriculum
# ---------------------------------------------------------------------------------------
def curriculum(cfg: DQNConfig, episode: int) -> tuple[tuple, int, float]:
    """(obstacle range, W_max, start-target distance cap in cells, 0 = none) for training
    episode `episode` (§3.2.4, scaled to the budget).

    Progressive learning lengthens the episodes (W_max x growth per stage) and, our addition,
    lets the targets lie farther away with them: cap = distance_per_step * W_max (5 cells at
    W_max 20). Without the cap a 10^3 world's targets are almost never reached by the early,
    mostly random policy, and DQN learned nothing in 10 000 updates.
    """
    stage = int(episode // max(1, int(cfg.stage_fraction * cfg.episodes)))
    if cfg.controlled:
        obstacles = (0, min(cfg.obstacles_final, cfg.obstacles_step * stage))
    else:
        obstacles = (0, cfg.obstacles_final)
    if cfg.progressive:
        w_max = int(min(cfg.w_max_final, round(cfg.w_max_start * cfg.w_max_growth ** stage)))
        cap = cfg.distance_per_step * w_max
        cap = 0.0 if cap >= math.sqrt(3) * (cfg.size - 1) else cap
    else:
        w_max, cap = cfg.w_max_final, 0.0
    return obstacles, w_max, cap


def epsilon(cfg: DQNConfig, episode: int) -> float:
    frac = min(1.0, episode / max(1.0, cfg.eps_fraction * cfg.episodes))
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


# ---------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------
def _meta_config(cfg: DQNConfig) -> dict:
    return asdict(cfg)


def train(cfg: DQNConfig, run_dir: str | Path, resume: bool = True,
          on_progress: Callable[[dict], None] | None = None) -> dict:
    """Train (or resume) a planner; writes run_dir/checkpoint.pt, curves.json, curves.png.

    Returns a summary dict (episodes, wall time, updates, training FLOPs, last curve point).
    """
    with single_threaded():
        return _train(cfg, run_dir, resume, on_progress)


def _train(cfg: DQNConfig, run_dir: str | Path, resume: bool, on_progress) -> dict:
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = run_dir / "checkpoint.pt"
    torch.set_num_threads(max(1, int(cfg.threads)))
    torch.manual_seed(cfg.seed)
    net_cfg = network_config(cfg.preset, cfg.size)
    q_net, target = QNetwork(net_cfg), QNetwork(net_cfg)
    optimizer = torch.optim.Adam(q_net.parameters(), lr=cfg.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_decay_every, gamma=cfg.lr_decay)
    seq = np.random.SeedSequence(entropy=cfg.seed, spawn_key=(TRAIN_STREAM,))
    world_seed, act_seed, replay_seed = seq.spawn(3)
    act_rng = np.random.default_rng(act_seed)
    state = {"episode": 0, "updates": 0, "env_steps": 0, "wall_s": 0.0, "successes": 0}
    curves: list[dict] = []
    if resume and ckpt_path.is_file():
        ck = load_checkpoint(ckpt_path, kind=KIND)
        if ck["meta"].get("train_config", {}).get("preset") != cfg.preset:
            raise InputError(f"{ckpt_path} was trained with another preset; use a new run directory")
        q_net.load_state_dict(ck["state_dict"])
        target.load_state_dict(ck["extra"]["target_state_dict"])
        optimizer.load_state_dict(ck["extra"]["optimizer"])
        scheduler.load_state_dict(ck["extra"]["scheduler"])
        state.update(ck["meta"]["counters"])
        curves = list(ck["meta"].get("curves", []))
        act_rng.bit_generator.state = json.loads(ck["extra"]["act_rng"])
    else:
        target.load_state_dict(q_net.state_dict())
    target.eval()
    # a fresh world stream per (seed, episode) so a resumed run does not replay the same worlds
    env_cfg = PlannerEnvConfig(size=cfg.size, reward=cfg.reward, on_collision="stay" if cfg.reinit else "terminate")
    env_seed = np.random.SeedSequence(entropy=cfg.seed, spawn_key=(TRAIN_STREAM, 1, state["episode"]))
    env = BatchedPlannerEnv(cfg.num_envs, env_cfg, seed=env_seed)
    replay = ReplayBuffer(cfg.buffer_size, cfg.size, np.random.default_rng(replay_seed))
    obstacles, w_max, cap = curriculum(cfg, state["episode"])
    env.set_curriculum(obstacles, w_max, cap)
    obs, info = env.reset()
    mask = info["action_mask"]
    # failures are collided moves only: a loop is no failure while training
    policy = ReinitPolicy(env.start, cfg.size, cfg.top_m, act_rng, loops_are_failures=False)
    ep_return = np.zeros(cfg.num_envs)
    window = {"return": [], "success": [], "q": [], "loss": [], "steps": []}
    flops_fwd = count_flops(net_cfg)
    t_start, t_base = time.perf_counter(), state["wall_s"]
    last_ckpt = state["episode"]

    def save(final=False):
        state["wall_s"] = t_base + time.perf_counter() - t_start
        meta = {"train_config": _meta_config(cfg), "env_config": env_cfg.to_dict(), "counters": dict(state),
                "curves": curves, "params": count_params(net_cfg), "flops": flops_fwd,
                "training_flops": training_flops(), "final": final}
        extra = {"target_state_dict": target.state_dict(), "optimizer": optimizer.state_dict(),
                 "scheduler": scheduler.state_dict(), "act_rng": json.dumps(act_rng.bit_generator.state)}
        save_checkpoint(ckpt_path, KIND, net_cfg, q_net.state_dict(), meta=meta, extra=extra)
        (run_dir / "curves.json").write_text(json.dumps(curves, indent=1) + "\n")

    def training_flops():
        # acting: one forward per decision; each update: forward+backward (~3x forward) on the
        # batch plus the target forward on the batch
        return int(state["env_steps"] * flops_fwd + state["updates"] * cfg.batch_size * 4 * flops_fwd)

    while state["episode"] < cfg.episodes:
        if cfg.max_minutes and time.perf_counter() - t_start > 60 * cfg.max_minutes:
            break
        eps = epsilon(cfg, state["episode"])
        q = q_values(q_net, obs)
        action = masked_argmax(q, mask)
        explore = act_rng.random(cfg.num_envs) < eps
        action = np.where(explore, random_legal(mask, act_rng), action)
        if cfg.reinit:  # §5.2.2: after a failure, a random choice among the top-M, never the failed move
            action = policy.decide(q, mask, base=action)
        before = env.cell.copy()
        window["q"].append(float(np.mean(np.max(np.where(mask, q, NEG), axis=1))))
        next_obs, reward, term, trunc, info = env.step(action)
        collided = info["collided"]
        # a collision ends the flight in the MDP even when the env goes on ('stay'): cut the bootstrap
        replay.add(obs["grid"].astype(np.int8), obs["state"], action, reward, next_obs["grid"].astype(np.int8),
                   next_obs["state"], info["action_mask"], (term | collided).astype(np.float32))
        state["env_steps"] += cfg.num_envs
        ep_return += reward
        policy.observe(action, before, env.cell, collided, ~(term | trunc))
        done = np.flatnonzero(term | trunc)
        for i in done:
            success = bool(info["outcome"][i] == 1)
            window["return"].append(float(ep_return[i]))
            window["success"].append(success)
            window["steps"].append(int(info["steps"][i]))
            state["successes"] += int(success)
            state["episode"] += 1
        ep_return[done] = 0.0
        if done.size:
            obstacles, w_max, cap = curriculum(cfg, state["episode"])
            env.set_curriculum(obstacles, w_max, cap)
            env.reset_envs(done)
            policy.reset(done, env.start[done])
            next_obs = env.observation()
        obs, mask = next_obs, env.action_mask()

        if len(replay) >= cfg.learning_starts:
            for _ in range(cfg.updates_per_step):
                loss = td_loss(q_net, target, replay.sample(cfg.batch_size), cfg)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(q_net.parameters(), 10.0)
                optimizer.step()
                scheduler.step()
                state["updates"] += 1
                window["loss"].append(float(loss.detach()))
                if state["updates"] % cfg.target_update == 0:
                    # CRUCIAL: state_dict copies the BatchNorm running mean/var (buffers) as well
                    target.load_state_dict(q_net.state_dict())

        if len(window["return"]) >= cfg.log_every:
            point = {
                "episode": state["episode"], "env_steps": state["env_steps"], "updates": state["updates"],
                "wall_s": round(t_base + time.perf_counter() - t_start, 2),
                "return": float(np.mean(window["return"])), "success": float(np.mean(window["success"])),
                "cumulative_success": state["successes"] / max(1, state["episode"]),
                "mean_q": float(np.mean(window["q"])) if window["q"] else 0.0,
                "loss": float(np.mean(window["loss"])) if window["loss"] else None,
                "steps": float(np.mean(window["steps"])), "epsilon": eps, "w_max": w_max,
                "obstacles": list(obstacles), "max_distance": cap, "lr": scheduler.get_last_lr()[0],
            }
            curves.append(point)
            window = {k: [] for k in window}
            if on_progress:
                on_progress(point)
        if state["episode"] - last_ckpt >= cfg.checkpoint_every:
            save()
            last_ckpt = state["episode"]
    finished = state["episode"] >= cfg.episodes
    save(final=finished)
    try:
        plot_curves(curves, run_dir / "curves.png")
    except Exception:  # pragma: no cover - plotting must never lose a trained model
        pass
    return {"episodes": state["episode"], "finished": finished, "updates": state["updates"],
            "env_steps": state["env_steps"], "wall_s": state["wall_s"], "training_flops": training_flops(),
            "params": count_params(net_cfg), "flops": flops_fwd, "checkpoint": str(ckpt_path),
            "last": curves[-1] if curves else None}


def plot_curves(curves: list[dict], path: str | Path, title: str = "DQN planner training") -> None:
    """Reward, mean Q and cumulative success against episodes (PNG, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not curves:
        return
    ep = [c["episode"] for c in curves]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(ep, [c["return"] for c in curves])
    axes[0].set_ylabel("mean episode reward")
    axes[1].plot(ep, [c["mean_q"] for c in curves])
    axes[1].set_ylabel("mean max Q")
    axes[2].plot(ep, [c["cumulative_success"] for c in curves], label="cumulative")
    axes[2].plot(ep, [c["success"] for c in curves], alpha=0.6, label="per window")
    axes[2].set_ylabel("success rate")
    axes[2].legend()
    for ax in axes:
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def config_from_dict(values: dict) -> DQNConfig:
    """DQNConfig from a dict, rejecting unknown keys (one-line InputError)."""
    names = {f.name for f in fields(DQNConfig)}
    unknown = set(values) - names
    if unknown:
        raise InputError(f"unknown DQN config keys: {sorted(unknown)}")
    return DQNConfig(**values)


PRESETS = {
    "default": {},
    # 'plan': the shipped planner's recipe, A* demonstration stage included (--no-demos: without it)
    "plan": {"preset": "plan", "episodes": 3_000, "num_envs": 32, "lr": 5e-4, "lr_decay_every": 20_000,
             "batch_size": 128, "buffer_size": 60_000, "learning_starts": 2_000, "updates_per_step": 4,
             "target_update": 250, "eps_fraction": 0.3, "w_max_start": 30, "w_max_final": 100,
             "stage_fraction": 0.1, "reinit": False, "n_step": 3, "collide_reward": -60.0, "act_policy": "raw",
             "families": "thesis,dense,rooms,maze,forest,bugtrap", "holdout": "gaps", "validate_every": 1_000,
             "checkpoint_every": 500, "demo_episodes": 500, "demo_updates": 2_000},
    "thesis": {"preset": "thesis", "episodes": 50_000, "lr": 1e-4, "lr_decay_every": 100_000, "eps_fraction": 0.4,
               "w_max_start": 100, "w_max_final": 338, "stage_fraction": 0.1, "buffer_size": 100_000, "threads": 2},
}


# 'wave': the 'plan' recipe on the max-pool wave (cheaper per decision, more moves of reach)
PRESETS["wave"] = {**PRESETS["plan"], "preset": "wave"}
# 'wave_safe': the same recipe on the wave over the legal moves only (arrival times without corner cutting)
PRESETS["wave_safe"] = {**PRESETS["plan"], "preset": "wave_safe"}
# 'wave_far': 'wave_safe' with 40 wave steps (the families' legal paths to the target in reach)
PRESETS["wave_far"] = {**PRESETS["plan"], "preset": "wave_far"}
# 'wave_dist': 'wave_far' whose Q head reads the moves left from each destination (K-independent)
PRESETS["wave_dist"] = {**PRESETS["plan"], "preset": "wave_dist"}
DEMO_STAGE = {"demo_episodes": 500, "demo_updates": 2_000}  # the demonstration stage of --demos


def preset_config(name: str, **overrides) -> DQNConfig:
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return config_from_dict({**PRESETS[name], **{k: v for k, v in overrides.items() if v is not None}})


def ship_model(checkpoint: str | Path, out: str | Path) -> Path:
    """Write a small model file from a training checkpoint: config, weights (BN buffers
    included) and meta, without the resume state (target net, optimizer, RNG). The config gets
    'trajectory_gains': the Q, R, S the planner was trained with (`uav.trajectory.gains_data`
    plain data), which `edgeflight export` carries into the bundle header with the config."""
    from uav.trajectory import gains_data

    ck = load_checkpoint(checkpoint, kind=KIND)
    gains = ck["config"].get("trajectory_gains") or ck["meta"].get("env_config", {}).get("gains") or gains_data()
    return save_checkpoint(out, KIND, {**ck["config"], "trajectory_gains": gains}, ck["state_dict"], meta=ck["meta"])

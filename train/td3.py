"""Actor-critic trajectory tracker (§4.2.2): networks, pre-training from the geometric
controller, TD3 fine-tuning, checkpoints. One file, read top to bottom (CleanRL style).

Owns the actor (36/42 -> 64 -> 128 -> 128 ReLU -> 4 LeakyReLU) and critic (state and
action branches of 32, added, -> 64 -> Q), `train_tracker` (pre-training + fine-tuning
with a time budget, curves, checkpoint/resume), the checkpoint layout of kind
"tracker_actor" and `load_actor_controller` (a checkpoint flown through the shared
`uav.controllers.Controller` interface). Must not: define the observation, reward or
output scaling (uav.controllers, train/tracker_env.py own them).

Training, in two phases:
1. Pre-training on labelled (state, action) pairs from `GeometricController` (§4.2.2),
   gathered DAgger-style: round 0 flies the geometric controller itself (plus exploration
   noise); later rounds fly the current actor and label the states it visits with what
   the geometric controller would command, so the actor learns to recover from its own
   mistakes. The actor regresses y (the scaled outputs) on all pairs so far (MSE with
   each output divided by its label variance).
2. TD3 fine-tuning (Fujimoto et al. 2018) on the reward of eq. 4.1: replay buffer, twin
   critics, target networks with Polyak averaging, target-policy smoothing, delayed
   actor updates, Gaussian exploration noise. The critics first learn the pre-trained
   actor's value with the actor frozen (`critic_warmup` updates); the actor loss keeps a
   behaviour-cloning term to the geometric labels (TD3+BC, Fujimoto & Gu 2021) weighted
   by `bc_weight`, because a critic trained on a bell-shaped reward easily pulls a good
   initial policy off course. The actor with the best validation position error (flights
   on held-out training references, never the test set) is the one saved.

Checkpoint (train/checkpoint.py contract), kind "tracker_actor": `state_dict` holds the
actor only, as `net.0/2/4/6.weight|bias`, with the input normalisation folded into
net.0, so the network maps the raw SI observation to y; `config` spells out layers,
activations, the LeakyReLU slope, the output scaling and the observation layout as plain
data (export/ rebuilds and quantizes it from that alone). `extra["train_state"]` (absent
from shipped artifacts) holds what resume needs: the unfolded actor, critics, best actor,
counters and curves. Resume regenerates the pre-training set and the replay buffer by fresh
rollouts and restarts the optimizers (and the critic warm-up) from zero moments.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from train.checkpoint import load_checkpoint, save_checkpoint
from train.tracker_env import EnvConfig, Randomization, TrackerEnv
from train.tracker_validation import _score, baseline_scores, plot_curves, split_references, validate_controller
from uav.controllers import (
    OBSERVATION_LAYOUT,
    OUTPUT_NEGATIVE_SLOPE,
    GeometricController,
    PolicyController,
    TrackerObservation,
    output_scaling,
)
from uav.dynamics import QuadrotorParams
from uav.errors import InputError
from uav.joining import joining_teacher
from uav.rate_control import RATE_DEFAULTS, rate_limits, rates_output_scaling
from uav.references import References

KIND = "tracker_actor"
__all__ = ["KIND", "TrackerConfig", "Actor", "Critic", "actor_config", "build_actor", "macs_per_decision",
           "policy_function", "load_actor_controller", "validate", "train_tracker", "strip_checkpoint", "plot_curves"]


@dataclass
class TrackerConfig(Randomization):
    """Hyperparameters of `train_tracker`; the domain randomization, shaping and labelling
    fields (mismatch, noise, gust_rate, gust_max, protocol_starts, shaping, teacher) are
    inherited from `train.tracker_env.Randomization`, their one home."""

    seed: int = 0
    """Seed of the training references, environments, networks and noise."""
    extended: bool = True
    """True: extended 42-dim state with body rates (shipped); False: the 36-dim state of
    §4.2.1, which has no angular velocity and crashes (docs/tracker.md)."""
    hidden: tuple[int, int, int] = (64, 128, 128)
    """Actor hidden layer widths (ReLU)."""
    critic_hidden: tuple[int, int] = (32, 64)
    """Critic branch width (state and action branches, added) and trunk width."""
    n_envs: int = 128
    """Vehicles simulated in parallel."""
    episode_steps: int = 300
    """Control periods per training episode (3 s)."""
    # --- pre-training (DAgger from the geometric controller)
    pretrain_rounds: int = 16
    """Data-collection rounds (round 0: the geometric controller flies; then the actor)."""
    pretrain_steps: int = 500
    """Environment steps per round (x n_envs labelled pairs)."""
    pretrain_epochs: int = 3
    """Passes over the aggregated pairs after each round."""
    pretrain_lr: float = 1e-3
    """Adam learning rate of pre-training (decays x0.1 over the rounds, cosine)."""
    pretrain_batch: int = 512
    """Mini-batch size of pre-training."""
    collect_noise: float = 0.03
    """Std of the Gaussian noise on y while collecting pairs (y = 0..1 spans the limits)."""
    # --- TD3 fine-tuning
    td3_steps: int = 40000
    """Environment steps of fine-tuning (x n_envs transitions)."""
    updates_per_step: int = 2
    """Gradient updates per environment step."""
    critic_warmup: int = 3000
    """Critic-only updates before the actor moves."""
    buffer_size: int = 1_000_000
    """Replay capacity (transitions)."""
    batch_size: int = 256
    """TD3 mini-batch."""
    gamma: float = 0.98
    """Discount (horizon ~ 50 steps = 0.5 s)."""
    tau: float = 0.005
    """Polyak factor of the target networks."""
    actor_lr: float = 3e-5
    """Actor learning rate during fine-tuning (small: it starts from a good policy)."""
    critic_lr: float = 3e-4
    """Critic learning rate."""
    exploration_noise: float = 0.02
    """Std of the Gaussian exploration noise on y."""
    policy_noise: float = 0.02
    """Std of the target-policy smoothing noise on y."""
    noise_clip: float = 0.05
    """Clip of the target-policy smoothing noise."""
    policy_frequency: int = 2
    """Critic updates per actor update (delayed policy updates)."""
    bc_weight: float = 1.0
    """Weight of the behaviour-cloning term in the actor loss (the Q term has weight 1 after
    normalisation by mean |Q|, TD3+BC)."""
    # --- domain randomization, shaping, labels: the fields of train.tracker_env.Randomization
    curriculum_steps: int = 0
    """TD3 steps over which the randomization grows linearly from 0 to full (pre-training
    runs at full randomization); 0: full from the start."""
    action: str = "torque"
    """Action space: 'torque' (thrust + body torques) or 'rates' (thrust + body rates, CTBR,
    through the PX4 rate loop; labels from the geometric controller's CTBR form)."""
    validate_robust: bool = False
    """Also validate under `--mismatch 0.2 --noise --gust large` (a validation split) and
    select the actor on the mean of the nominal and robust scores."""
    select: str = "absolute"
    """'absolute': the validation score is the position error (crashes 1 m; with robust
    validation the mean of both conditions, which the larger robust errors dominate);
    'relative': each condition's score divided by the better of PID's and the geometric
    controller's on the same validation flights, then averaged (both conditions weigh alike,
    as in the targets)."""
    init_imitation: bool = False
    """With `init_from`: first run the DAgger rounds from that actor (it flies from round 0, its
    normalisation is kept), then TD3 (none with td3_steps 0): imitation polishing."""
    settled_weight: float = 0.0
    """Extra weight of pairs near the reference in the imitation loss: each pair counts
    1 + settled_weight exp(-d / 5 cm), d its distance to the reference (weights of mean 1)."""
    expert_gains: tuple = ()
    """The geometric teacher's gains (k_x/m, k_v/m, k_R, k_W, feedback limit in g[, k_R far, ramp
    near, far in m: uav.joining]); () Lee's."""
    init_from: str | None = None
    """Start fine-tuning from this tracker checkpoint's actor instead of pre-training (same
    observation, widths and action); its normalisation and the label scales are measured on
    one round of states it visits."""
    # --- validation, budget
    val_per_shape: int = 8
    """Held-out training references per shape used for validation flights (10 s each)."""
    validate_every: int = 500
    """Environment steps between validations during fine-tuning."""
    time_budget_s: float = 3300.0
    """Wall-clock budget of the whole run [s]; fine-tuning stops when it is spent."""
    checkpoint_every_s: float = 300.0
    """Interval of resume checkpoints [s]."""


# ====================================================================== networks
class Actor(nn.Module):
    """obs (B, D) -> y (B, 4); input normalisation (fixed buffers) folded away on export."""

    def __init__(self, obs_dim: int, hidden=(64, 128, 128)):
        super().__init__()
        self.obs_dim = obs_dim
        layers, width = [], obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers += [nn.Linear(width, 4), nn.LeakyReLU(OUTPUT_NEGATIVE_SLOPE)]
        self.net = nn.Sequential(*layers)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        with torch.no_grad():  # start near hover: y ~ (hover/thrust_max, 0.5, 0.5, 0.5)
            self.net[-2].weight.mul_(0.1)
            self.net[-2].bias.copy_(torch.tensor([0.5, 0.5, 0.5, 0.5]))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net((obs - self.obs_mean) / self.obs_std)

    def folded_state_dict(self) -> dict[str, torch.Tensor]:
        """net.* weights with (x - mean) / std folded into the first layer (raw SI input)."""
        sd = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        dtype = sd["0.weight"].dtype
        w, b = sd["0.weight"].double(), sd["0.bias"].double()  # fold in float64, then cast once
        w_folded = w / self.obs_std.double()
        sd["0.weight"] = w_folded.to(dtype)
        sd["0.bias"] = (b - w_folded @ self.obs_mean.double()).to(dtype)
        return {f"net.{k}": v for k, v in sd.items()}


class Critic(nn.Module):
    """Q(obs, y): state branch 32 + action branch 32 (added), ReLU, 64, ReLU, 1."""

    def __init__(self, obs_dim: int, hidden=(32, 64)):
        super().__init__()
        self.state_branch = nn.Linear(obs_dim, hidden[0])
        self.action_branch = nn.Linear(4, hidden[0])
        self.trunk = nn.Sequential(nn.ReLU(), nn.Linear(hidden[0], hidden[1]), nn.ReLU(), nn.Linear(hidden[1], 1))
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))

    def forward(self, obs: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        s = self.state_branch((obs - self.obs_mean) / self.obs_std)
        return self.trunk(s + self.action_branch((y - 0.5) * 2.0)).squeeze(-1)


def actor_config(obs_dim: int, extended: bool, hidden, params: QuadrotorParams, dt: float,
                 action: str = "torque") -> dict:
    """The plain-data description of the actor that export/ rebuilds it from."""
    widths = [obs_dim, *hidden, 4]
    layers = []
    for i in range(len(widths) - 1):
        last = i == len(widths) - 2
        layer = {"name": f"net.{2 * i}", "type": "linear", "in": widths[i], "out": widths[i + 1],
                 "activation": "leaky_relu" if last else "relu"}
        if last:
            layer["negative_slope"] = OUTPUT_NEGATIVE_SLOPE
        layers.append(layer)
    offset, gain = output_scaling(params)
    t = list(map(float, params.torque_max))
    scaling = {"formula": "command = clip(offset + gain * y, low, high)",
               "names": ["thrust", "torque_x", "torque_y", "torque_z"], "units": ["N", "N m", "N m", "N m"],
               "offset": offset.tolist(), "gain": gain.tolist(),
               "low": [float(params.thrust_min)] + [-v for v in t], "high": [float(params.thrust_max)] + t}
    extra = {}
    if action == "rates":
        offset, gain = rates_output_scaling(params)
        r = list(map(float, rate_limits()))
        scaling = {"formula": "command = clip(offset + gain * y, low, high)",
                   "names": ["thrust", "rate_x", "rate_y", "rate_z"], "units": ["N", "rad/s", "rad/s", "rad/s"],
                   "offset": offset.tolist(), "gain": gain.tolist(),
                   "low": [float(params.thrust_min)] + [-v for v in r], "high": [float(params.thrust_max)] + r}
        extra = {"rate_control": {"law": "uav.rate_control (PX4 mc_rate_control)", "params": dict(RATE_DEFAULTS)}}
    return {
        "network": "mlp",
        "input_dim": obs_dim,
        "output_dim": 4,
        "layers": layers,
        "input": {"units": "SI (m, m/s, m/s^2, rotation entries, rad/s)", "normalization": "folded into net.0",
                  "extended": bool(extended), "dt": dt, "frame": "heading frame of the vehicle, centred at it",
                  "layout": [[n, a, b] for n, a, b in OBSERVATION_LAYOUT if b <= obs_dim]},
        "action": action,
        "output_scaling": scaling,
        **extra,
        "vehicle": {"mass": params.mass, "inertia": list(params.inertia), "thrust_max": params.thrust_max,
                    "torque_max": t},
        "macs_per_decision": macs_per_decision(widths),
    }


def macs_per_decision(widths) -> int:
    """Multiply-accumulates of one forward pass (weights only; biases are adds)."""
    return int(sum(a * b for a, b in zip(widths[:-1], widths[1:])))


def build_actor(config: dict, state_dict: dict) -> nn.Sequential:
    """Rebuild the (folded) actor from a checkpoint's config and state dict."""
    mods = []
    for layer in config["layers"]:
        mods.append(nn.Linear(layer["in"], layer["out"]))
        mods.append(nn.ReLU() if layer["activation"] == "relu" else nn.LeakyReLU(layer["negative_slope"]))
    net = nn.Sequential(*mods)
    net.load_state_dict({k.removeprefix("net."): v for k, v in state_dict.items()})
    return net.eval()


def policy_function(net: nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    """numpy obs (B, D) -> numpy y (B, 4), float32 inference without gradients."""

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return net(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)

    return policy


def load_actor_controller(path, params: QuadrotorParams | None = None) -> PolicyController:
    """A tracker checkpoint flown as a `uav.controllers.Controller`."""
    data = load_checkpoint(path, kind=KIND)
    cfg = data["config"]
    try:
        net = build_actor(cfg, data["state_dict"])
        obs = TrackerObservation(extended=cfg["input"]["extended"], dt=cfg["input"]["dt"])
    except (KeyError, RuntimeError, TypeError) as exc:
        raise InputError(f"{path}: tracker checkpoint config/state do not match ({type(exc).__name__})") from None
    if obs.size != cfg["input_dim"]:
        raise InputError(f"{path}: input_dim {cfg['input_dim']} does not match the observation size {obs.size}")
    action = cfg.get("action", "torque")
    name = ("actor-extended" if obs.extended else "actor-36") + ("-rates" if action == "rates" else "")
    return PolicyController(policy_function(net), obs, params=params, name=name, action=action,
                            rate_params=cfg.get("rate_control", {}).get("params"))


# ====================================================================== validation
def validate(actor: Actor, refs: References, seed: int, params: QuadrotorParams, robust: bool = False,
             action: str = "torque") -> dict:
    """Evaluation-protocol flights (`uav.rollout`) on validation references; with `robust`
    also under train.tracker_validation.ROBUST (keys prefixed robust_)."""
    ctrl = PolicyController(policy_function(actor.eval()), TrackerObservation(extended=actor.obs_dim > 36),
                            params=params, action=action)
    out = validate_controller(ctrl, refs, seed, robust)
    actor.train()
    return out


# ====================================================================== training
def train_tracker(cfg: TrackerConfig, out_path=None, resume: str | None = None,
                  log: Callable[[str, dict], None] | None = None) -> dict:
    """Pre-train then fine-tune; returns {"actor", "meta", "curves", "config"}; saves to out_path."""
    torch.set_num_threads(1)
    t_start = time.time()
    log = log or (lambda event, info: None)
    ts = None
    if resume:
        data = load_checkpoint(resume, kind=KIND)
        ts = data.get("extra", {}).get("train_state")
        if not ts:
            raise InputError(f"{resume} has no training state to resume from (a shipped artifact?)")
        saved = {k: tuple(v) if isinstance(v, list) else v for k, v in data["meta"]["config"].items()}
        # the run's own hyperparameters; only the budget and the step count may be extended
        cfg = TrackerConfig(**{**saved, "time_budget_s": cfg.time_budget_s, "td3_steps": cfg.td3_steps})
    params = QuadrotorParams()
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    train_refs, val_refs = split_references(cfg.seed, cfg.val_per_shape)
    env = TrackerEnv(train_refs, EnvConfig(n_envs=cfg.n_envs, extended=cfg.extended, episode_steps=cfg.episode_steps,
                                           gamma=cfg.gamma, action=cfg.action, **Randomization.pick(cfg)), params,
                     seed=cfg.seed)
    obs_dim = env.observation.size
    expert = expert_controller(cfg, params)
    actor = Actor(obs_dim, cfg.hidden)
    critics = [Critic(obs_dim, cfg.critic_hidden) for _ in range(2)]
    curves = {"pretrain": [], "td3": [], "validation": []}
    state = {"phase": "pretrain", "round": 0, "td3_step": 0, "updates": 0, "best_score": float("inf"),
             "elapsed": 0.0}
    label_scale = torch.ones(4)
    best = None
    if ts is not None:
        actor.load_state_dict(ts["actor"])
        for c, sd in zip(critics, ts["critics"]):
            c.load_state_dict(sd)
        best = ts["best_actor"]
        label_scale = ts["label_scale"]
        state.update(ts["state"])
        state["elapsed_before"] = state.get("elapsed", 0.0)
        t_start -= state["elapsed_before"]  # the time budget counts the earlier run too
        curves = ts["curves"]
        rng = np.random.default_rng([cfg.seed, state["round"], state["td3_step"]])
        torch.manual_seed(cfg.seed + 1 + state["td3_step"])
    targets = None
    reference = None
    if cfg.select == "relative":
        reference = state.setdefault("baseline_scores", baseline_scores(val_refs, cfg.seed, params,
                                                                        cfg.validate_robust))
    elif cfg.select != "absolute":
        raise InputError(f"unknown selection {cfg.select!r}; choose 'absolute' or 'relative'")

    def checkpoint(final: bool = False) -> None:
        if out_path is None:
            return
        state["elapsed"] = time.time() - t_start
        best_actor = Actor(obs_dim, cfg.hidden)
        best_actor.load_state_dict(best if best is not None else actor.state_dict())
        meta = {"config": asdict(cfg), "state": dict(state), "curves": curves,
                "validation_best": state.get("best_val"), "validation_pretrained": state.get("pretrained_val"),
                "trained_for_s": state["elapsed"]}
        extra = {"train_state": {"actor": actor.state_dict(), "critics": [c.state_dict() for c in critics],
                                 "best_actor": best_actor.state_dict(), "label_scale": label_scale,
                                 "state": dict(state), "curves": curves}}
        save_checkpoint(out_path, KIND, actor_config(obs_dim, cfg.extended, cfg.hidden, params, env.dt, cfg.action),
                        best_actor.folded_state_dict(), meta, extra)

    def consider(tag: str) -> None:
        nonlocal best
        v = validate(actor, val_refs, cfg.seed, params, robust=cfg.validate_robust, action=cfg.action)
        v.update(phase=tag, wall_s=time.time() - t_start, round=state["round"], td3_step=state["td3_step"])
        curves["validation"].append(v)
        v["score"] = _score(v, reference)
        if v["score"] < state["best_score"]:
            state["best_score"] = v["score"]
            state["best_val"] = v
            best = copy.deepcopy(actor.state_dict())
        log("validation", v)

    if cfg.init_from and ts is None:  # fine-tune a trained actor: no pre-training
        label_scale = _init_from_checkpoint(actor, cfg, env, expert, rng)
        state["phase"] = "pretrain" if cfg.init_imitation else "td3"
        consider("init")
        state["pretrained_val"] = state.get("best_val")
        for c in critics:
            c.obs_mean.copy_(actor.obs_mean)
            c.obs_std.copy_(actor.obs_std)

    # ---------------------------------------------------------------- phase 1: DAgger
    obs_buf, lab_buf = [], []
    if state["phase"] == "pretrain":
        # else normalisation and label scales come from the checkpoint (resumed or init_from)
        fresh = state["round"] == 0 and not cfg.init_from
        opt = torch.optim.Adam(actor.parameters(), lr=cfg.pretrain_lr)
        if fresh:
            consider("untrained")
        policy = policy_function(actor)
        while state["round"] < cfg.pretrain_rounds:
            r = state["round"]
            obs, _ = env.reset(seed=int(rng.integers(1 << 31)))
            for _ in range(cfg.pretrain_steps):
                label = env.expert_output(expert)
                obs_buf.append(obs.astype(np.float32))
                lab_buf.append(label.astype(np.float32))
                drive = label if r == 0 and not cfg.init_from else policy(obs)
                obs, *_ = env.step(drive + rng.normal(0.0, cfg.collect_noise, drive.shape))
            x = torch.as_tensor(np.concatenate(obs_buf))
            y = torch.as_tensor(np.concatenate(lab_buf))
            if r == 0 and fresh:
                actor.obs_mean.copy_(x.mean(0))
                actor.obs_std.copy_(x.std(0).clamp_min(1e-2))
                label_scale = y.std(0).clamp_min(1e-4)
            for g in opt.param_groups:  # cosine decay from lr to lr/10 over the rounds
                cosine = 0.5 * (1 + np.cos(np.pi * r / max(1, cfg.pretrain_rounds - 1)))
                g["lr"] = cfg.pretrain_lr * (0.1 + 0.9 * cosine)
            losses = []
            weight = settled_weights(x, cfg.settled_weight)
            for _ in range(cfg.pretrain_epochs):
                perm = torch.randperm(x.shape[0])
                for i in range(0, x.shape[0], cfg.pretrain_batch):
                    idx = perm[i:i + cfg.pretrain_batch]
                    loss = ((((actor(x[idx]) - y[idx]) / label_scale) ** 2).mean(1) * weight[idx]).mean()
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    losses.append(loss.item())
            state["round"] = r + 1
            curves["pretrain"].append({"round": r, "pairs": int(x.shape[0]), "loss": float(np.mean(losses[-50:])),
                                       "wall_s": time.time() - t_start})
            log("pretrain", curves["pretrain"][-1])
            consider("pretrain")
            checkpoint()
        state["pretrained_val"] = state.get("best_val")
        state["phase"] = "td3"
        actor.load_state_dict(best)  # fine-tune from the best pre-trained actor
        for c in critics:  # critics normalise states like the actor
            c.obs_mean.copy_(actor.obs_mean)
            c.obs_std.copy_(actor.obs_std)
        checkpoint()
    del obs_buf, lab_buf

    # ---------------------------------------------------------------- phase 2: TD3 (+BC)
    actor_target = copy.deepcopy(actor)
    targets = [copy.deepcopy(c) for c in critics]
    actor_opt = torch.optim.Adam(actor.parameters(), lr=cfg.actor_lr)
    critic_opt = torch.optim.Adam([p for c in critics for p in c.parameters()], lr=cfg.critic_lr)
    n, d = cfg.buffer_size, obs_dim
    buf = {"obs": np.zeros((n, d), np.float32), "next": np.zeros((n, d), np.float32), "y": np.zeros((n, 4), np.float32),
           "expert": np.zeros((n, 4), np.float32), "r": np.zeros(n, np.float32), "done": np.zeros(n, np.float32)}
    size, ptr = 0, 0
    policy = policy_function(actor)
    obs, _ = env.reset(seed=int(rng.integers(1 << 31)))
    warm_updates = 0
    last_ckpt = time.time()
    stats = {"reward": [], "crashed": 0, "critic_loss": [], "actor_q": []}
    while state["td3_step"] < cfg.td3_steps and time.time() - t_start < cfg.time_budget_s:
        if cfg.curriculum_steps:
            env.set_difficulty(state["td3_step"] / cfg.curriculum_steps)
        label = env.expert_output(expert)
        y = np.clip(policy(obs) + rng.normal(0.0, cfg.exploration_noise, (cfg.n_envs, 4)), -0.05, 1.05)
        next_obs, reward, terminated, truncated, info = env.step(y)
        m = cfg.n_envs
        sl = (np.arange(m) + ptr) % n
        buf["obs"][sl], buf["next"][sl], buf["y"][sl] = obs, info["final_obs"], np.clip(y, 0.0, 1.0)
        buf["expert"][sl], buf["r"][sl], buf["done"][sl] = label, reward, terminated
        ptr, size = (ptr + m) % n, min(n, size + m)
        obs = next_obs
        stats["reward"].append(float(reward.mean()))
        stats["crashed"] += int(terminated.sum())
        state["td3_step"] += 1
        for _ in range(cfg.updates_per_step):
            idx = rng.integers(0, size, cfg.batch_size)
            b = {k: torch.as_tensor(v[idx]) for k, v in buf.items()}
            with torch.no_grad():
                noise = (torch.randn_like(b["y"]) * cfg.policy_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
                next_y = (actor_target(b["next"]) + noise).clamp(0.0, 1.0)
                q_next = torch.min(targets[0](b["next"], next_y), targets[1](b["next"], next_y))
                # CRUCIAL: no bootstrap through crashes; truncations (time limits) do bootstrap
                target_q = b["r"] + cfg.gamma * (1.0 - b["done"]) * q_next
            critic_loss = sum(F.mse_loss(c(b["obs"], b["y"]), target_q) for c in critics)
            critic_opt.zero_grad()
            critic_loss.backward()
            critic_opt.step()
            stats["critic_loss"].append(critic_loss.item())
            warm_updates += 1
            state["updates"] += 1
            if warm_updates > cfg.critic_warmup and state["updates"] % cfg.policy_frequency == 0:
                pi = actor(b["obs"])
                q = critics[0](b["obs"], pi)
                lam = 1.0 / q.abs().mean().detach().clamp_min(1e-6)
                bc = (((pi - b["expert"]) / label_scale) ** 2).mean()
                actor_loss = -lam * q.mean() + cfg.bc_weight * bc
                actor_opt.zero_grad()
                actor_loss.backward()
                actor_opt.step()
                stats["actor_q"].append(q.mean().item())
                with torch.no_grad():
                    for net, tgt in [(actor, actor_target), *zip(critics, targets)]:
                        for p, tp in zip(net.parameters(), tgt.parameters()):
                            tp.mul_(1.0 - cfg.tau).add_(cfg.tau * p)
            elif warm_updates <= cfg.critic_warmup:
                with torch.no_grad():
                    for c, tc in zip(critics, targets):
                        for p, tp in zip(c.parameters(), tc.parameters()):
                            tp.mul_(1.0 - cfg.tau).add_(cfg.tau * p)
        if state["td3_step"] % cfg.validate_every == 0 or state["td3_step"] == cfg.td3_steps:
            row = {"td3_step": state["td3_step"], "updates": state["updates"],
                   "reward": float(np.mean(stats["reward"])), "crashed": stats["crashed"],
                   "critic_loss": float(np.mean(stats["critic_loss"])),
                   "actor_q": float(np.mean(stats["actor_q"])) if stats["actor_q"] else None,
                   "wall_s": time.time() - t_start}
            curves["td3"].append(row)
            stats = {"reward": [], "crashed": 0, "critic_loss": [], "actor_q": []}
            log("td3", row)
            if warm_updates > cfg.critic_warmup:
                consider("td3")
        if time.time() - last_ckpt > cfg.checkpoint_every_s:
            checkpoint()
            last_ckpt = time.time()
    state["phase"] = "done" if state["td3_step"] >= cfg.td3_steps else "td3"
    if not curves["validation"] or curves["validation"][-1].get("td3_step") != state["td3_step"]:
        consider("final")
    checkpoint(final=True)
    final = Actor(obs_dim, cfg.hidden)
    final.load_state_dict(best)
    return {"actor": final, "curves": curves, "state": state, "config": cfg}


def settled_weights(obs: torch.Tensor, extra: float) -> torch.Tensor:
    """Per-pair imitation weights 1 + extra exp(-d / 5 cm), d = |obs desired_position| (the
    distance to the reference), scaled to mean 1 (TrackerConfig.settled_weight)."""
    w = 1.0 + extra * torch.exp(-obs[:, 0:3].norm(dim=1) / 0.05)
    return w / w.mean()


def expert_controller(cfg: TrackerConfig, params: QuadrotorParams) -> GeometricController:
    """The labelling geometric controller: Lee's gains, or `cfg.expert_gains` (5 gains, or 8 with
    the joining schedule of `uav.joining`)."""
    return joining_teacher(params, cfg.expert_gains)


def _init_from_checkpoint(actor: Actor, cfg: TrackerConfig, env: TrackerEnv, expert, rng) -> torch.Tensor:
    """Load `cfg.init_from`'s folded actor into `actor` (unfolded with the normalisation of the
    states it visits over `pretrain_steps` steps); returns the label scales measured there."""
    data = load_checkpoint(cfg.init_from, kind=KIND)
    conf = data["config"]
    widths = [layer["out"] for layer in conf["layers"][:-1]]
    if (conf["input_dim"] != actor.obs_dim or tuple(widths) != tuple(cfg.hidden)
            or conf.get("action", "torque") != cfg.action):
        raise InputError(f"{cfg.init_from}: actor {conf['input_dim']} -> {widths} ({conf.get('action', 'torque')}) "
                         f"does not match the run's {actor.obs_dim} -> {list(cfg.hidden)} ({cfg.action})")
    net = build_actor(conf, data["state_dict"])
    policy = policy_function(net)
    obs_rows, labels = [], []
    obs, _ = env.reset(seed=int(rng.integers(1 << 31)))
    for _ in range(cfg.pretrain_steps):
        labels.append(env.expert_output(expert).astype(np.float32))
        obs_rows.append(obs.astype(np.float32))
        obs, *_ = env.step(policy(obs))
    x, y = torch.as_tensor(np.concatenate(obs_rows)), torch.as_tensor(np.concatenate(labels))
    with torch.no_grad():
        actor.obs_mean.copy_(x.mean(0))
        actor.obs_std.copy_(x.std(0).clamp_min(1e-2))
        sd = {k: v.clone() for k, v in net.state_dict().items()}
        w = sd["0.weight"].double()  # undo the fold: W x + b = (W std) (x - mean) / std + (b + W mean)
        sd["0.bias"] = (sd["0.bias"].double() + w @ actor.obs_mean.double()).float()
        sd["0.weight"] = (w * actor.obs_std.double()).float()
        actor.net.load_state_dict(sd)
    return y.std(0).clamp_min(1e-4)


def strip_checkpoint(src, dst) -> None:
    """Copy a checkpoint without its training state (the small shipped artifact)."""
    data = load_checkpoint(src, kind=KIND)
    meta = {k: v for k, v in data["meta"].items() if k != "curves"}
    meta["curves"] = {"validation": data["meta"].get("curves", {}).get("validation", [])}
    save_checkpoint(dst, KIND, data["config"], data["state_dict"], meta)

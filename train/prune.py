"""Early-phase integrated structured pruning (§5.2.3, Algorithm 2), CleanRL style: one file.

Owns: the dependency groups of a network (Torch-Pruning's DependencyGraph: a conv filter or
linear row, its BatchNorm channel and the next layer's input slice, across the flatten and the
join of the 9-vector), the projection onto the structured sparsity set (per layer, local
ratios), ADAM-ADMM pruning of a partially trained DQN planner (penalty episodes with
rho_t = 10^t rho_0, Z/U updates, prune-restore of the replay buffer, a fraction pruned per
round), masked retraining, physical removal of the pruned structure and the pruned checkpoint
(train/checkpoint.py contract, same kind, smaller channel counts in `config`), plus one-shot
structured pruning of the tracker's actor.
Must not: change the planner's or tracker's training code (train/dqn.py, train/td3.py) nor
evaluate (train/eval_planner.py does).

Choices (and why)
-----------------
- Ratio = the fraction of a layer's filters (conv) or rows (linear) removed, per layer (local,
  §5.3.2). The kept count is round((1 - ratio) * n), at least 1. Filter pruning applies to the
  layers near the input, conv1 included (Table 5.3 prunes conv1 by 10-50 %); only the output
  layer is never pruned (its rows are the 26 actions).
- A group's norm is the L2 norm over ALL its slices (filter + bias, BN scale/shift, the next
  layer's input slice), so a filter whose consumer ignores it ranks low too. Groups of
  different layers overlap (fc1's columns belong to conv3's groups, its rows to fc1's); each
  layer is ranked on its own and Z zeroes the union of the dropped slices. That is the exact
  Euclidean projection per layer, and an approximation of it for the overlapping union.
- The ADMM loss (Algorithm 2) is the DQN's TD loss (`train.dqn.td_loss`: Huber, or the squared
  TD error of eq. 5.15 with `loss='mse'`) + lambda ||b||^2 over the conv and linear biases
  (`bias_l2`) + sum over pruned tensors rho/2 ||W - Z + U||^2 (the tensors of all groups). rho
  grows x10 per penalty episode (rho_t = 10^t rho_0). Z = proj(W + U) and U += W - Z after
  every minibatch update, as Algorithm 2 (`admm_update='minibatch'`; 'episode' updates them
  once per penalty episode instead). Adam optimizes W (ADAM-ADMM).
- Rounds: round r of R drives each layer to ratio * r / R. Before each round the replay buffer
  is emptied and refilled by the current model (prune-restore): old transitions came from a
  denser policy.
- Masked retraining: after the last round the dropped groups are zeroed (hard prune) and kept
  at zero (gradients masked, weights re-zeroed after every Adam step); then Torch-Pruning
  removes them physically. Zero groups (with their BN scale and shift zero) make the
  channel's output exactly 0 after BN and ReLU, so the removed model equals the masked one.
- Training FLOPs are counted by torch (train/flops.py: FlopCounterMode over every acting
  forward and every update's forwards and backward). ADMM rounds run and are counted at the
  dense size; masked retraining is counted at the pruned size (the kept structure is all a
  sparse-aware trainer computes: each retraining call is counted on the physically pruned
  copy of the network).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn as nn

from train.checkpoint import load_checkpoint, save_checkpoint
from train.dqn import KIND as PLANNER_KIND
from train.dqn import DQNConfig, ReplayBuffer, curriculum, q_values, td_loss
from train.flops import FlopLedger
from train.planner_env import BatchedPlannerEnv, PlannerEnvConfig
from train.planner_net import QNetwork, count_flops, count_params
from train.structured_pruning import (
    admm_round,
    apply_masks,
    check_ratios,
    dependency_groups,
    parse_ratios,
    physically_prune,
    project,
)
from train.threads import single_threaded
from uav.errors import InputError
from uav.planner_policy import masked_argmax, random_legal


# ---------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------
@dataclass
class PruneConfig:
    """Hyperparameters of one ADMM pruning run (defaults sized for 2 shared CPU cores)."""

    ratios: dict = field(default_factory=lambda: {"conv2": 0.5, "conv3": 0.7, "fc1": 0.5, "fc2": 0.5})
    """Per-layer fraction of filters/rows removed (local pruning), keyed conv2, conv3, fc1, ..."""
    rounds: int = 2
    """Pruning rounds; round r prunes each layer to ratio * r / rounds (Algorithm 2's fraction per round)."""
    penalty_episodes: int = 3
    """ADMM penalty episodes T per round; rho_t = 10^t * rho0 in penalty episode t."""
    episodes_per_penalty: int = 100
    """DQN training episodes inside one penalty episode (then Z and U are updated)."""
    rho0: float = 1e-2
    """Initial ADMM penalty rho_0."""
    admm_update: str = "minibatch"
    """When Z and U are updated: after every minibatch ('minibatch', Algorithm 2) or once per penalty episode."""
    bias_l2: float = 1e-4
    """lambda of Algorithm 2's lambda ||b||^2 term over the conv and linear biases (0 = off)."""
    loss: str | None = None
    """TD loss while pruning: 'huber' or 'mse' (eq. 5.15, the squared TD error); None = the checkpoint's."""
    retrain_episodes: int = 300
    """Masked retraining episodes after the last round."""
    restore_transitions: int = 2_000
    """Transitions the current model collects into the emptied replay buffer before each round (prune-restore)."""
    lr: float = 5e-4
    """Adam learning rate during ADMM and retraining."""
    eps: float = 0.05
    """Exploration rate while pruning (the early model is past most of its epsilon decay)."""
    seed: int = 7
    """Seed of exploration, replay sampling and the training worlds of the pruning run."""
    threads: int = 1
    """torch threads (the machine's 2 cores are shared)."""


# ---------------------------------------------------------------------------------------
# layer names and dependency groups
# ---------------------------------------------------------------------------------------
PROTECTED = ("out",)  # never pruned: the output layer's rows are the 26 actions


def planner_layers(net: QNetwork) -> dict[str, int]:
    """Names conv1.., fc1.., 'out' of a QNetwork's Conv3d/Linear layers -> index in net.layers."""
    names, nc, nf = {}, 0, 0
    idx = [i for i, m in enumerate(net.layers) if isinstance(m, (nn.Conv3d, nn.Linear))]
    for i in idx:
        if isinstance(net.layers[i], nn.Conv3d):
            nc += 1
            names[f"conv{nc}"] = i
        elif i == idx[-1]:
            names["out"] = i
        else:
            nf += 1
            names[f"fc{nf}"] = i
    return names


# ---------------------------------------------------------------------------------------
# the planner: config of the pruned network, checkpoints
# ---------------------------------------------------------------------------------------
def pruned_planner_config(net: QNetwork) -> dict:
    """The network config with the (physically pruned) module's channel counts."""
    cfg = copy.deepcopy(net.config)
    for spec, mod in zip(cfg["layers"], net.layers):
        if spec["type"] == "conv3d":
            spec["in_channels"], spec["out_channels"] = mod.in_channels, mod.out_channels
        elif spec["type"] == "batchnorm3d":
            spec["features"] = mod.num_features
        elif spec["type"] == "linear":
            spec["in_features"], spec["out_features"] = mod.in_features, mod.out_features
    return cfg


def planner_example(net: QNetwork):
    n = net.config["grid_size"]
    return (torch.zeros(2, n, n, n), torch.zeros(2, net.config["inputs"]["state"][0]))


def load_planner_net(path) -> tuple[QNetwork, dict]:
    ck = load_checkpoint(path, kind=PLANNER_KIND)
    net = QNetwork(ck["config"])
    try:
        net.load_state_dict(ck["state_dict"])
    except RuntimeError as exc:
        raise InputError(f"{path}: weights do not match the network config ({str(exc).splitlines()[0]})") from None
    return net.eval(), ck


def sparsity_table(cfg_before: dict, cfg_after: dict) -> dict:
    p0, p1 = count_params(cfg_before), count_params(cfg_after)
    f0, f1 = count_flops(cfg_before), count_flops(cfg_after)
    return {"params_before": p0, "params_after": p1, "prune_rate": p0 / p1, "sparsity": 1.0 - p1 / p0,
            "flops_before": f0, "flops_after": f1, "flops_rate": f0 / f1}


def prune_planner_oneshot(net: QNetwork, ratios: dict) -> tuple[QNetwork, dict]:
    """One-shot structured pruning without training: keep the groups of largest norm, remove the
    rest physically. Returns (a new QNetwork built from the pruned config, kept sets)."""
    net = copy.deepcopy(net).eval()
    layers = planner_layers(net)
    ratios = parse_ratios(ratios)
    check_ratios(ratios, layers, protected=PROTECTED)
    graph, groups = dependency_groups(net, planner_example(net), {n: net.layers[layers[n]] for n in ratios})
    kept, masks = project(groups, ratios)
    apply_masks(masks)
    physically_prune(graph, groups, kept)
    final = QNetwork(pruned_planner_config(net))
    final.load_state_dict(net.state_dict())
    return final.eval(), kept


# ---------------------------------------------------------------------------------------
# DQN learner with the ADMM hooks (the loop of train/dqn.py, with a penalty and masks)
# ---------------------------------------------------------------------------------------
class Learner:
    """Collects experience with the current net and updates it with train/dqn.py's `td_loss`
    under the checkpoint's training config (Double DQN, Huber, BN 'running' mode by default),
    optionally adding a penalty to the loss and keeping masks."""

    def __init__(self, net: QNetwork, train_cfg: DQNConfig, env_cfg: PlannerEnvConfig, pcfg: PruneConfig,
                 episode0: int):
        self.net, self.cfg, self.pcfg = net, train_cfg, pcfg
        self.target = copy.deepcopy(net).eval()
        self.optimizer = torch.optim.Adam(net.parameters(), lr=pcfg.lr)
        seq = np.random.SeedSequence(entropy=pcfg.seed, spawn_key=(0x9A0E,))
        world, act, rep = seq.spawn(3)
        self.rng = np.random.default_rng(act)
        self.replay = ReplayBuffer(train_cfg.buffer_size, train_cfg.size, np.random.default_rng(rep))
        self.env = BatchedPlannerEnv(train_cfg.num_envs, env_cfg, seed=world)
        self.episode, self.updates, self.env_steps = episode0, 0, 0
        self.ledger = FlopLedger()
        self.counted_net = net  # whose size the FLOPs are counted at (a pruned copy in retraining)
        self.biases = [m.bias for m in net.modules() if isinstance(m, (nn.Conv3d, nn.Linear)) and m.bias is not None]
        self.env.set_curriculum(*curriculum(train_cfg, self.episode))
        self.obs, info = self.env.reset()
        self.mask = info["action_mask"]
        self.successes: list[bool] = []

    @property
    def flops(self) -> int:
        """Training FLOPs so far, counted by torch (train/flops.py)."""
        return self.ledger.total

    def _counted(self, name: str, inputs, fn):
        """Run fn on the real net; count it at counted_net's size (the same calls on that net)."""
        if self.counted_net is self.net:
            return self.ledger.count(name, self.net, inputs, fn)
        key_net = self.counted_net
        self.ledger.count(name, key_net, inputs, lambda: self._replay_on(key_net, name, inputs))
        return fn()

    def _replay_on(self, net, name: str, inputs) -> None:
        """The calls of `name` on another net (the physically pruned copy), for counting only."""
        if name == "act":
            q_values(net, inputs)
            return
        target = copy.deepcopy(net).eval()
        td_loss(net, target, inputs, self.cfg).backward()
        net.zero_grad(set_to_none=True)

    def _act(self) -> np.ndarray:
        q = self._counted("act", self.obs, lambda: q_values(self.net, self.obs))
        action = masked_argmax(q, self.mask)
        explore = self.rng.random(len(action)) < self.pcfg.eps
        return np.where(explore, random_legal(self.mask, self.rng), action)

    def _step(self) -> int:
        action = self._act()
        nxt, reward, term, trunc, info = self.env.step(action)
        self.replay.add(self.obs["grid"].astype(np.int8), self.obs["state"], action, reward,
                        nxt["grid"].astype(np.int8), nxt["state"], info["action_mask"],
                        (term | info["collided"]).astype(np.float32))
        self.env_steps += len(action)
        done = np.flatnonzero(term | trunc)
        self.successes += [bool(info["outcome"][i] == 1) for i in done]
        self.episode += len(done)
        if done.size:
            self.env.set_curriculum(*curriculum(self.cfg, self.episode))
            self.env.reset_envs(done)
            nxt = self.env.observation()
        self.obs, self.mask = nxt, self.env.action_mask()
        return len(done)

    def restore_replay(self, transitions: int) -> None:
        """Prune-restore: empty the buffer and refill it with the current model's transitions."""
        self.replay.pos, self.replay.full = 0, False
        while len(self.replay) < transitions:
            self._step()

    def run(self, episodes: int, penalty=None, masks: dict | None = None) -> dict:
        """Train for `episodes` episodes; penalty (an `ADMM`, or any callable returning a scalar
        tensor) is added to the loss, and its `after_update()` (if any) runs after every
        optimizer step; masks keep pruned slices at zero. Returns mean loss and training success."""
        cfg, losses, start, s0 = self.cfg, [], self.episode, len(self.successes)
        while self.episode - start < episodes:
            self._step()
            if len(self.replay) < cfg.learning_starts:
                continue
            for _ in range(cfg.updates_per_step):
                losses.append(self._update(penalty, masks))
        recent = self.successes[s0:]
        return {"loss": float(np.mean(losses)) if losses else None,
                "train_success": float(np.mean(recent)) if recent else None}

    def _update(self, penalty, masks) -> float:
        cfg, net = self.cfg, self.net
        batch = self.replay.sample(cfg.batch_size)
        self.optimizer.zero_grad(set_to_none=True)

        def step():
            loss = td_loss(net, self.target, batch, cfg)
            total = loss + penalty() if penalty is not None else loss
            if self.pcfg.bias_l2:
                total = total + self.pcfg.bias_l2 * sum(b.pow(2).sum() for b in self.biases)
            total.backward()
            return loss

        loss = self._counted("update", batch, step)
        if masks:
            for t, m in masks.values():
                if t.grad is not None:
                    t.grad.mul_(m)
        nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        self.optimizer.step()
        if masks:  # Adam's momentum would move masked weights off zero: re-zero them
            apply_masks(masks)
        if hasattr(penalty, "after_update"):
            penalty.after_update()
        self.updates += 1
        if self.updates % cfg.target_update == 0:
            self.target.load_state_dict(net.state_dict())
        return float(loss.detach())


# ---------------------------------------------------------------------------------------
# the planner pipeline (Algorithm 2)
# ---------------------------------------------------------------------------------------
def prune_planner(src, out, pcfg: PruneConfig, on_progress=None) -> dict:
    """ADMM-prune the (partially trained) planner checkpoint `src`, retrain masked, remove the
    pruned structure and write `out` (a planner_dqn checkpoint). Returns a summary dict."""
    with single_threaded():
        return _prune_planner(src, out, pcfg, on_progress)


def _prune_planner(src, out, pcfg: PruneConfig, on_progress) -> dict:
    torch.set_num_threads(max(1, int(pcfg.threads)))
    torch.manual_seed(pcfg.seed)
    if pcfg.rounds < 1 or pcfg.penalty_episodes < 1:
        raise InputError("rounds and penalty_episodes must be >= 1")
    net, ck = load_planner_net(src)
    cfg_before = copy.deepcopy(ck["config"])
    layers = planner_layers(net)
    ratios = parse_ratios(pcfg.ratios)
    check_ratios(ratios, layers, protected=PROTECTED)
    meta = ck.get("meta", {})
    tc = dict(meta.get("train_config", {}))
    train_cfg = DQNConfig(**{k: v for k, v in tc.items() if k in DQNConfig.__dataclass_fields__})
    if train_cfg.size != cfg_before["grid_size"]:  # a checkpoint without its training config: the net's grid
        train_cfg = dataclasses.replace(train_cfg, size=cfg_before["grid_size"])
    if pcfg.loss is not None:
        if pcfg.loss not in ("huber", "mse"):
            raise InputError(f"loss must be 'huber' or 'mse' (eq. 5.15), got {pcfg.loss!r}")
        train_cfg = dataclasses.replace(train_cfg, loss=pcfg.loss)
    env_kw = {k: v for k, v in meta.get("env_config", {}).items() if k in PlannerEnvConfig.__dataclass_fields__}
    env_cfg = PlannerEnvConfig(**{**env_kw, "size": cfg_before["grid_size"],
                                  "on_collision": "stay" if train_cfg.reinit else "terminate"})
    episode0 = int(meta.get("counters", {}).get("episode", 0))
    graph, groups = dependency_groups(net, planner_example(net), {n: net.layers[layers[n]] for n in ratios})
    learner = Learner(net, train_cfg, env_cfg, pcfg, episode0)
    # every tensor touched by a group is an ADMM variable
    _, all_masks = project(groups, ratios)
    tensors = {k: t for k, (t, _) in all_masks.items()}
    t0 = time.perf_counter()
    history = []
    for r in range(1, pcfg.rounds + 1):
        learner.restore_replay(pcfg.restore_transitions)  # prune-restore
        target_ratios = {n: v * r / pcfg.rounds for n, v in ratios.items()}
        logs = []

        def train_fn(penalty, logs=logs):
            logs.append(learner.run(pcfg.episodes_per_penalty, penalty=penalty))

        res = admm_round(groups, target_ratios, tensors, train_fn, pcfg.rho0, pcfg.penalty_episodes,
                         every=pcfg.admm_update)
        point = {"round": r, "ratios": target_ratios, "residuals": res["residuals"], "zu_updates": res["zu_updates"],
                 "episodes": learner.episode,
                 "train_success": [g["train_success"] for g in logs], "wall_s": time.perf_counter() - t0}
        history.append(point)
        if on_progress:
            on_progress(point)
    # hard prune + masked retraining of the remaining weights
    kept, masks = project(groups, ratios)
    apply_masks(masks)
    admm_flops = learner.flops
    pruned_net = copy.deepcopy(net)  # only for the pruned size's FLOPs
    g2, grp2 = dependency_groups(pruned_net, planner_example(pruned_net),
                                 {n: pruned_net.layers[layers[n]] for n in ratios})
    physically_prune(g2, grp2, kept)
    learner.counted_net = pruned_net.eval()
    learner.optimizer = torch.optim.Adam(net.parameters(), lr=pcfg.lr)
    learner.restore_replay(pcfg.restore_transitions)
    retrain = learner.run(pcfg.retrain_episodes, masks=masks)
    if on_progress:
        on_progress({"retrain": retrain, "wall_s": time.perf_counter() - t0})
    zero_ok = all(bool(((t * (1 - m)) == 0).all()) for t, m in masks.values())
    # physical removal
    net.eval()
    masked_net = copy.deepcopy(net)
    graph, groups = dependency_groups(net, planner_example(net), {n: net.layers[layers[n]] for n in ratios})
    physically_prune(graph, groups, kept)
    cfg_after = pruned_planner_config(net)
    final = QNetwork(cfg_after)
    final.load_state_dict(net.state_dict())  # the config really describes the pruned weights
    final.eval()
    ex = planner_example(final)
    with torch.no_grad():
        diff = float((final(*ex) - masked_net(*ex)).abs().max())
    table = sparsity_table(cfg_before, cfg_after)
    pretrain_flops = int(meta.get("training_flops", 0))
    summary = {
        "source": str(src), "ratios": ratios, "layers": {n: {"before": groups[n].n, "after": int(kept[n].sum())}
                                                          for n in ratios},
        **table, "masks_survived_retraining": zero_ok, "max_abs_diff_masked_vs_removed": diff,
        "pretrain_episodes": episode0, "pruning_episodes": learner.episode - episode0,
        "pretrain_training_flops": pretrain_flops, "pruning_training_flops": int(learner.flops),
        "admm_training_flops": int(admm_flops), "retrain_training_flops": int(learner.flops - admm_flops),
        "total_training_flops": int(pretrain_flops + learner.flops),
        "flops_counting": {"pruning": "counted: torch FlopCounterMode over every forward and backward",
                           "pretrain": "the pre-training run's own figure (train.dqn's per-call rule)"},
        "prune_wall_s": time.perf_counter() - t0, "history": history, "retrain": retrain,
        "prune_config": asdict(pcfg),
    }
    new_meta = {**{k: v for k, v in meta.items() if k != "curves"}, "params": table["params_after"],
                "flops": table["flops_after"], "pruning": {k: v for k, v in summary.items() if k != "history"}}
    save_checkpoint(out, PLANNER_KIND, cfg_after, final.state_dict(), meta=new_meta)
    summary["checkpoint"] = str(out)
    return summary


# ---------------------------------------------------------------------------------------
# the tracker's actor: one-shot structured pruning (projection + removal, no retraining)
# ---------------------------------------------------------------------------------------
def prune_tracker(src, out, ratios) -> dict:
    """Structured pruning of a tracker_actor checkpoint: hidden layers net.0, net.2, ... keep the
    rows of largest group norm, the rest is removed physically. No ADMM/retraining here (the
    tracker's TD3 loop has no penalty hook); the output layer is kept."""
    from train.td3 import KIND as TRACKER_KIND
    from train.td3 import build_actor, macs_per_decision

    ck = load_checkpoint(src, kind=TRACKER_KIND)
    cfg = copy.deepcopy(ck["config"])
    try:
        actor = build_actor(cfg, ck["state_dict"])
    except (KeyError, RuntimeError, TypeError) as exc:
        raise InputError(f"{src}: tracker checkpoint config/state do not match ({type(exc).__name__})") from None
    names = [layer["name"] for layer in cfg["layers"]]
    ratios = parse_ratios(ratios)
    check_ratios(ratios, {n: None for n in names}, protected=(names[-1],))
    mods = {n: actor[int(n.split(".")[1])] for n in ratios}
    ex = torch.zeros(2, cfg["input_dim"])
    with torch.no_grad():
        y_before = actor(ex + 0.1)
    graph, groups = dependency_groups(actor, ex, mods)
    kept, masks = project(groups, ratios)
    p0 = sum(p.numel() for p in actor.parameters())
    apply_masks(masks)
    masked = copy.deepcopy(actor)
    physically_prune(graph, groups, kept)
    for layer, i in zip(cfg["layers"], range(0, 2 * len(cfg["layers"]), 2)):
        layer["in"], layer["out"] = actor[i].in_features, actor[i].out_features
    widths = [cfg["layers"][0]["in"]] + [layer["out"] for layer in cfg["layers"]]
    cfg["macs_per_decision"] = macs_per_decision(widths)
    sd = {f"net.{k}": v for k, v in actor.state_dict().items()}
    build_actor(cfg, sd)  # the config describes the pruned weights
    p1 = sum(p.numel() for p in actor.parameters())
    with torch.no_grad():
        diff = float((actor(ex + 0.1) - masked(ex + 0.1)).abs().max())
        change = float((actor(ex + 0.1) - y_before).abs().max())
    summary = {"source": str(src), "ratios": ratios, "params_before": p0, "params_after": p1,
               "prune_rate": p0 / p1, "sparsity": 1 - p1 / p0, "widths": widths,
               "macs_per_decision": cfg["macs_per_decision"], "max_abs_diff_masked_vs_removed": diff,
               "max_abs_output_change_probe": change, "retrained": False}
    meta = {**ck.get("meta", {}), "pruning": dict(summary)}
    save_checkpoint(out, TRACKER_KIND, cfg, sd, meta=meta)
    summary["checkpoint"] = str(out)
    return summary

"""DQN training of the 'plan' Q-network: a learned Q head on frozen value-propagation features.

Owns the trainer of the 'plan' preset (train/planner_net.py `plan_config`): the layers before the
state join are fixed by construction, so acting computes the grid features once per decision
and the replay stores those features (53 values) instead of grids; the TD updates train the Q
head only. It also owns the world-family mixture with a per-family difficulty curriculum, the
n-step returns, the validation rollouts (raw and masked rule, per family, validation seeds)
with the choice of the best checkpoint on them, and an exact resume (replay, environments,
pending n-step transitions and every random stream are in the checkpoint).
`train_planner` dispatches: the 'plan' preset trains here, the others in `train.dqn.train`.
Must not: define the MDP (train/planner_env.py), the network (train/planner_net.py) or the
decision rules (`uav.planner_policy`: imported, never copied).

Choices (and why)
-----------------
- Acting ('raw', the preset's): the argmax of Q over all 26 moves, epsilon-greedy over all 26,
  so the head learns low values for colliding moves itself (the raw policy has no mask to
  hide them). A collided move is a terminal transition (reward R_p = -10 weighted); the
  environment rejects it and goes on ('stay'), so one episode gives more data.
- Double DQN targets over the next state's legal moves, Huber loss, hard target copies.
- n-step returns (preset n = 3): a reached target or a collision propagates three moves back per
  update instead of one; n-step sums stop at collisions, reached targets and truncations.
- Curriculum per family (the dissertation's progressive learning and controlled environment,
  applied per family): each training world's difficulty is drawn uniformly in [0, cap] with
  cap growing linearly from `difficulty_start` to 1 over `difficulty_fraction` of the episodes
  in every family; W_max grows x`w_max_growth` per stage (`train.dqn.curriculum`).
- Families are drawn uniformly per world; `holdout` is never drawn (validated only). The best
  checkpoint is chosen on the trained families' validation success (raw and masked), never on
  the held-out family or the benchmark's test seed.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from train.checkpoint import load_checkpoint, save_checkpoint
from train.dqn import KIND, TRAIN_STREAM, DQNConfig, curriculum, epsilon, plot_curves
from train.dqn import train as train_dqn
from train.planner_env import N_ACTIONS, RECOVERED, RUNNING, STATE_DIM, SUCCESS, BatchedPlannerEnv, PlannerEnvConfig
from train.planner_head import head_reach
from train.planner_net import (
    PLAN_FEATURE_SCALE,
    PLAN_PRESETS,
    QNetwork,
    TiedPlanHead,
    count_flops,
    count_params,
    network_config,
)
from train.threads import single_threaded
from uav.errors import InputError
from uav.planner_policy import NEG, make_policy, masked_argmax, random_legal, raw_argmax
from uav.trajectory import gains_data
from uav.world import ACTIONS, Scenarios
from uav.world_families import FAMILIES, family_scenarios

VAL_STREAM = 0x5A11_D7  # spawn key of the validation worlds (apart from training and integer test seeds)
VAL_W_MAX = 100
VAL_MAX_FAILURES = 5
# presets whose best.pt breaks a tie of the validation score by fewer raw waypoints (the older
# presets keep the first checkpoint of the best score, as they were trained)
WAYPOINT_TIEBREAK = ("wave_dist",)


def train_planner(cfg: DQNConfig, run_dir, resume: bool = True, on_progress=None,
                  stop_after: int | None = None) -> dict:
    """Train a planner of any preset ('plan' here, the others in `train.dqn.train`). stop_after
    ('plan' only): stop with a checkpoint once this many episodes are done (the schedules still
    follow cfg.episodes), so a run can be split into parts that `resume` continues exactly."""
    if cfg.preset in PLAN_PRESETS:
        return train_plan(cfg, run_dir, resume=resume, on_progress=on_progress, stop_after=stop_after)
    if stop_after is not None:
        raise InputError("stop_after is supported by the 'plan' and 'wave' presets' trainer only; use max_minutes")
    return train_dqn(cfg, run_dir, resume=resume, on_progress=on_progress)


def trajectory_gains(name: str) -> dict | None:
    """Plain-data trajectory weights for DQNConfig.gains: None ('default') or the GA's ('ga')."""
    if name == "default":
        return None
    if name == "ga":
        from uav.gains import select_gains

        return select_gains(seed=0).to_data(seed=0)
    raise InputError(f"gains must be 'default' or 'ga', got {name!r}")


def split_families(cfg: DQNConfig) -> tuple[list, str]:
    """(training families, held-out family) from the config, checked against `FAMILIES`."""
    train = [f.strip() for f in cfg.families.split(",") if f.strip()]
    for f in train + ([cfg.holdout] if cfg.holdout else []):
        if f not in FAMILIES:
            raise InputError(f"unknown world family {f!r}; choose among {', '.join(FAMILIES)}")
    if not train:
        raise InputError("the plan trainer needs at least one training family (families=...)")
    if cfg.holdout in train:
        raise InputError(f"the held-out family {cfg.holdout!r} is also a training family")
    return train, cfg.holdout


def difficulty_cap(cfg: DQNConfig, episode: int) -> float:
    """The per-family curriculum's difficulty cap at training episode `episode`."""
    frac = min(1.0, episode / max(1.0, cfg.difficulty_fraction * cfg.episodes))
    return float(cfg.difficulty_start + frac * (1.0 - cfg.difficulty_start))


def mixture(families: list, k: int, rng: np.random.Generator, cap: float, size: int) -> Scenarios:
    """k training worlds: a uniform family and a difficulty uniform in [0, cap] per world."""
    fam = rng.integers(0, len(families), size=k)
    diff = rng.random(k) * cap
    parts = [family_scenarios(families[f], 1, rng, size=size, difficulty=float(d)) for f, d in zip(fam, diff)]
    return Scenarios(np.concatenate([p.occupancy for p in parts]), np.concatenate([p.start for p in parts]),
                     np.concatenate([p.target for p in parts]))


def validation_sets(cfg: DQNConfig) -> dict:
    """family -> validation Scenarios (difficulty 1, every family, the validation stream)."""
    out = {}
    for i, fam in enumerate(FAMILIES):
        rng = np.random.default_rng(np.random.SeedSequence(entropy=cfg.val_seed, spawn_key=(VAL_STREAM, i)))
        out[fam] = family_scenarios(fam, cfg.val_scenarios, rng, size=cfg.size, difficulty=1.0)
    return out


@torch.no_grad()
def plan_fields(net: QNetwork, grid: np.ndarray, chunk: int = 64) -> np.ndarray:
    """(B, 3, N, N, N) float32 channels (free, u, D) of the frozen layers (`QNetwork.plan_field`)."""
    net.eval()
    return np.concatenate([net.plan_field(torch.from_numpy(grid[i:i + chunk])).numpy()
                           for i in range(0, len(grid), chunk)])


_OFFSETS = np.concatenate([ACTIONS, np.zeros((1, 3), dtype=np.int64)])  # the 26 moves, then the cell itself


def gather_features(fields: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """(B, F) the 'plan' network's grid features (`QNetwork.features`) from cached fields
    (`plan_fields`, computed once per world: free and D do not move with the UAV) and the UAV
    cells (B, 3): the frozen readout, gate and pool pick D of the 27 cells around the UAV and
    'free' of its 26 neighbours (0 outside the grid), scaled by PLAN_FEATURE_SCALE. Equal to
    the network's own layers (tests/train check it); training and validation use it to run
    the frozen wave stack once per world instead of once per decision."""
    b, _, n = fields.shape[0], fields.shape[1], fields.shape[2]
    pad = np.zeros((b, 3, n + 2, n + 2, n + 2), dtype=np.float32)
    pad[:, :, 1:-1, 1:-1, 1:-1] = fields
    pts = cells[:, None, :] + 1 + _OFFSETS[None]  # (B, 27, 3) in padded coordinates
    rows = np.arange(b)[:, None]
    d = pad[rows, 2, pts[..., 0], pts[..., 1], pts[..., 2]]
    free = pad[rows, 0, pts[:, :N_ACTIONS, 0], pts[:, :N_ACTIONS, 1], pts[:, :N_ACTIONS, 2]]
    return (PLAN_FEATURE_SCALE * np.concatenate([d, free], axis=1)).astype(np.float32)


@torch.no_grad()
def head_q(head: TiedPlanHead, feat: np.ndarray, state: np.ndarray) -> np.ndarray:
    """(B, 26) Q values of the head on features and states (numpy in, numpy out)."""
    return head(torch.from_numpy(feat), torch.from_numpy(state)).numpy()


def validate(net: QNetwork, head: TiedPlanHead, sets: dict, env_cfg: PlannerEnvConfig, seed: int = 0) -> dict:
    """family -> {raw_success, raw_achieve, masked_success, masked_achieve, raw_waypoints}: the
    rules of `uav.planner_policy` ('raw': a collision ends the episode; 'masked': up to
    VAL_MAX_FAILURES rejected moves), W_max VAL_W_MAX."""
    out = {}
    for fam, sc in sets.items():
        row = {}
        for policy in ("raw", "masked"):
            cfg = replace(env_cfg, on_collision="terminate" if policy == "raw" else "stay",
                          max_failures=VAL_MAX_FAILURES, w_max=VAL_W_MAX, max_distance=0.0)
            env = BatchedPlannerEnv(len(sc), cfg)
            obs, info = env.reset(scenarios=sc)
            mask = info["action_mask"]
            rule = make_policy(policy, sc.start, sc.size, 3, np.random.default_rng(seed), loops_are_failures=True)
            outcome = np.zeros(len(sc), dtype=np.int64)
            moves = np.zeros(len(sc))
            fields = plan_fields(net, obs["grid"])
            while (outcome == RUNNING).any():
                q = head_q(head, gather_features(fields, env.cell), obs["state"])
                action = rule.decide(q, mask)
                before = env.cell.copy()
                obs, _, term, trunc, info = env.step(action)
                live = outcome == RUNNING
                moves[live & ~info["collided"]] += 1
                rule.observe(action, before, env.cell, info["collided"], ~(term | trunc))
                outcome = np.where(live & (info["outcome"] != RUNNING), info["outcome"], outcome)
                mask = info["action_mask"]
            row[f"{policy}_success"] = float(np.mean(outcome == SUCCESS))
            row[f"{policy}_achieve"] = float(np.mean((outcome == SUCCESS) | (outcome == RECOVERED)))
            if policy == "raw":
                ok = outcome == SUCCESS
                row["raw_waypoints"] = float(moves[ok].mean()) if ok.any() else None
        out[fam] = row
    return out


def validation_waypoints(val: dict, families: list) -> float:
    """Mean over the training families of the raw rule's waypoints on its successes (inf if a
    family has none): the tie-break of the checkpoint choice for WAYPOINT_TIEBREAK presets."""
    w = [val[f]["raw_waypoints"] for f in families]
    return math.inf if any(v is None for v in w) else float(np.mean(w))


def validation_score(val: dict, families: list) -> float:
    """Mean over the training families of (raw success + masked success) / 2."""
    return float(np.mean([(val[f]["raw_success"] + val[f]["masked_success"]) / 2 for f in families]))


class FeatureReplay:
    """Uniform replay of (features, state, action, n-step reward, next features, next state,
    next mask, done, discount). Features are multiples of 1/8 below 4: exact in float16."""

    FIELDS = {"feat": np.float16, "state": np.float32, "action": np.int64, "reward": np.float32,
              "next_feat": np.float16, "next_state": np.float32, "next_mask": bool, "done": np.float32,
              "discount": np.float32}

    def __init__(self, capacity: int, n_feat: int, rng: np.random.Generator):
        shapes = {"feat": (n_feat,), "next_feat": (n_feat,), "state": (STATE_DIM,), "next_state": (STATE_DIM,),
                  "next_mask": (N_ACTIONS,)}
        self.data = {k: np.zeros((capacity,) + shapes.get(k, ()), dtype=t) for k, t in self.FIELDS.items()}
        self.capacity, self.pos, self.full, self.rng = capacity, 0, False, rng

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    def add(self, **row) -> None:
        for k, v in row.items():
            self.data[k][self.pos] = v
        self.pos = (self.pos + 1) % self.capacity
        self.full = self.full or self.pos == 0

    def sample(self, n: int) -> dict:
        idx = self.rng.integers(0, len(self), size=n)
        return {k: torch.from_numpy(np.ascontiguousarray(v[idx]).astype(np.float32) if v.dtype == np.float16
                                    else np.ascontiguousarray(v[idx])) for k, v in self.data.items()}

    def to_state(self) -> dict:
        n = len(self)
        return {"arrays": {k: torch.from_numpy(v[:n].copy()) for k, v in self.data.items()},
                "pos": self.pos, "full": self.full}

    def load_state(self, st: dict) -> None:
        for k, v in st["arrays"].items():
            self.data[k][:len(v)] = v.numpy()
        self.pos, self.full = int(st["pos"]), bool(st["full"])


class NStepWriter:
    """n-step returns over B parallel episodes: `push` one decision per episode; transitions
    enter the replay once n rewards are known, or earlier when the episode's flight ends."""

    def __init__(self, replay: FeatureReplay, b: int, n: int, gamma: float):
        self.replay, self.n = replay, int(n)
        self.gamma_n = gamma ** np.arange(self.n + 1)
        self.pending: list[list] = [[] for _ in range(b)]

    def _emit(self, i, count, nf, ns, nm, done):
        pl = self.pending[i]
        rewards = np.array([p[3] for p in pl])
        for j in range(count):
            rest = rewards[j:]
            self.replay.add(feat=pl[j][0], state=pl[j][1], action=pl[j][2],
                            reward=float(np.dot(self.gamma_n[:len(rest)], rest)), next_feat=nf, next_state=ns,
                            next_mask=nm, done=float(done), discount=float(self.gamma_n[len(rest)]))
        del pl[:count]

    def push(self, rows, feat, state, action, reward, next_feat, next_state, next_mask, ended, terminal) -> None:
        """For each episode i in `rows`: the decision (feat, state, action, reward) and what
        followed (next_*); ended: the flight ends here (reached, collided, truncated);
        terminal: no bootstrap (reached or collided)."""
        for i in rows:
            self.pending[i].append((feat[i].copy(), state[i].copy(), int(action[i]), float(reward[i])))
            if ended[i]:
                self._emit(i, len(self.pending[i]), next_feat[i], next_state[i], next_mask[i], terminal[i])
            elif len(self.pending[i]) == self.n:
                self._emit(i, 1, next_feat[i], next_state[i], next_mask[i], False)

    def to_state(self) -> list:
        n_feat = 2 * N_ACTIONS + 1
        return [{"feat": torch.from_numpy(np.array([p[0] for p in pl], dtype=np.float32).reshape(len(pl), n_feat)),
                 "state": torch.from_numpy(np.array([p[1] for p in pl], dtype=np.float32).reshape(-1, STATE_DIM)),
                 "action": torch.tensor([p[2] for p in pl], dtype=torch.int64),
                 "reward": torch.tensor([p[3] for p in pl], dtype=torch.float64)} for pl in self.pending]

    def load_state(self, st: list) -> None:
        self.pending = [[(p["feat"][j].numpy(), p["state"][j].numpy(), int(p["action"][j]), float(p["reward"][j]))
                         for j in range(len(p["action"]))] for p in st]


def demonstrations(cfg: DQNConfig, net: QNetwork, families: list, env_cfg: PlannerEnvConfig) -> FeatureReplay:
    """The demonstration replay: A* plans (no corner cutting, `train.planning_baselines.astar`) on
    `cfg.demo_episodes` training worlds (the family mixture over the whole difficulty range, a
    world stream of its own), flown by the environment with n-step returns like the agent's."""
    from train.planning_baselines import astar

    seq = np.random.SeedSequence(entropy=cfg.seed, spawn_key=(TRAIN_STREAM, 2))
    world_rng, replay_rng = (np.random.default_rng(s) for s in seq.spawn(2))
    replay = FeatureReplay(max(1, cfg.demo_episodes * 40), 2 * N_ACTIONS + 1, replay_rng)
    index = {tuple(int(v) for v in a): j for j, a in enumerate(ACTIONS)}
    b = min(32, max(1, cfg.demo_episodes))
    done_count = 0
    while done_count < cfg.demo_episodes:
        k = min(b, cfg.demo_episodes - done_count)
        sc = mixture(families, k, world_rng, 1.0, cfg.size)
        plans = []
        for i in range(k):
            path = astar(sc.occupancy[i], sc.start[i], sc.target[i])
            steps = np.diff(np.asarray(path), axis=0) if path is not None else np.zeros((0, 3))
            plans.append([index[tuple(int(v) for v in d)] for d in steps])
        env = BatchedPlannerEnv(k, replace(env_cfg, on_collision="terminate", w_max=VAL_W_MAX))
        obs, _ = env.reset(scenarios=sc)
        fields = plan_fields(net, obs["grid"])
        writer = NStepWriter(replay, k, cfg.n_step, cfg.gamma)
        t = 0
        live = np.array([len(p) > 0 for p in plans])
        while live.any():
            action = np.array([p[t] if t < len(p) else 0 for p in plans])
            feat = gather_features(fields, env.cell)
            state = obs["state"]
            obs, reward, term, trunc, info = env.step(action)
            ended = term | trunc | info["collided"] | np.array([t + 1 >= len(p) for p in plans])
            writer.push(np.flatnonzero(live), feat, state, action, reward, gather_features(fields, env.cell),
                        obs["state"], info["action_mask"], ended, term | info["collided"])
            live &= ~ended
            t += 1
        done_count += k
    return replay


def margin_loss(head: TiedPlanHead, b: dict, margin: float) -> torch.Tensor:
    """DQfD's large-margin loss: max_a [Q(s, a) + margin (a != a_E)] - Q(s, a_E)."""
    q = head(b["feat"], b["state"])
    bonus = torch.full_like(q, margin)
    bonus.scatter_(1, b["action"][:, None], 0.0)
    return ((q + bonus).max(dim=1).values - q.gather(1, b["action"][:, None]).squeeze(1)).mean()


def head_loss(head: TiedPlanHead, target: TiedPlanHead, b: dict, cfg: DQNConfig) -> torch.Tensor:
    """Double DQN n-step TD loss of the Q head on a feature minibatch."""
    with torch.no_grad():
        legal = b["next_mask"] | ~b["next_mask"].any(dim=1, keepdim=True)
        pick = torch.where(legal, head(b["next_feat"], b["next_state"]), torch.full(legal.shape, NEG))
        q_next = target(b["next_feat"], b["next_state"]).gather(1, pick.argmax(dim=1, keepdim=True)).squeeze(1)
        y = b["reward"] + b["discount"] * q_next * (1.0 - b["done"])
    q = head(b["feat"], b["state"]).gather(1, b["action"][:, None]).squeeze(1)
    return F.smooth_l1_loss(q, y) if cfg.loss == "huber" else F.mse_loss(q, y)


ENV_ARRAYS = ("occupancy", "target", "start", "cell", "x", "steps", "failures", "done")


def train_plan(cfg: DQNConfig, run_dir, resume: bool = True,
               on_progress: Callable[[dict], None] | None = None, stop_after: int | None = None) -> dict:
    """Train (or resume) the 'plan' network; writes run_dir/checkpoint.pt (latest), best.pt
    (best validation score), curves.json, curves.png. Returns a summary dict."""
    with single_threaded():
        return _train(cfg, Path(run_dir), resume, on_progress, stop_after)


def _train(cfg: DQNConfig, run_dir: Path, resume: bool, on_progress, stop_after) -> dict:
    families, holdout = split_families(cfg)
    if cfg.n_step < 1:
        raise InputError(f"n_step must be >= 1, got {cfg.n_step}")
    if cfg.act_policy not in ("raw", "masked"):
        raise InputError(f"act_policy must be 'raw' or 'masked', got {cfg.act_policy!r}")
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = run_dir / "checkpoint.pt"
    torch.set_num_threads(max(1, int(cfg.threads)))
    torch.manual_seed(cfg.seed)
    net_cfg = network_config(cfg.preset, cfg.size)
    q_net = QNetwork(net_cfg)  # the frozen layers (fields) and, at saves, the head's dense form
    head, target = TiedPlanHead(head_reach(net_cfg)), TiedPlanHead(head_reach(net_cfg))
    params = list(head.parameters())
    optimizer = torch.optim.Adam(params, lr=cfg.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_decay_every, gamma=cfg.lr_decay)
    world_seed, act_seed, replay_seed = np.random.SeedSequence(entropy=cfg.seed, spawn_key=(TRAIN_STREAM,)).spawn(3)
    act_rng, world_rng = np.random.default_rng(act_seed), np.random.default_rng(world_seed)
    state = {"episode": 0, "updates": 0, "env_steps": 0, "wall_s": 0.0, "successes": 0, "best_score": -1.0}
    curves: list[dict] = []
    validations: list[dict] = []
    # raw acting: a collided move ends the episode (it is a terminal transition in either case)
    env_cfg = PlannerEnvConfig(size=cfg.size, reward=cfg.reward, collide_reward=cfg.collide_reward,
                               on_collision="terminate" if cfg.act_policy == "raw" else "stay",
                               gains=trajectory_gains(cfg.gains))
    env = BatchedPlannerEnv(cfg.num_envs, env_cfg,
                            scenario_source=lambda k, rng: mixture(families, k, rng,
                                                                   difficulty_cap(cfg, state["episode"]), cfg.size))
    env.rng = world_rng
    n_feat = 2 * N_ACTIONS + 1
    replay = FeatureReplay(cfg.buffer_size, n_feat, np.random.default_rng(replay_seed))
    writer = NStepWriter(replay, cfg.num_envs, cfg.n_step, cfg.gamma)
    demo = None
    ep_return = np.zeros(cfg.num_envs)
    if resume and ckpt_path.is_file():
        ck = load_checkpoint(ckpt_path, kind=KIND)
        loose = ("episodes", "max_minutes")  # a resumed run may go on longer or stop at another time
        if {k: v for k, v in ck["meta"].get("train_config", {}).items() if k not in loose} != \
                {k: v for k, v in asdict(cfg).items() if k not in loose}:
            raise InputError(f"{ckpt_path} was trained with another configuration; use a new run directory")
        ex = ck["extra"]
        q_net.load_state_dict(ck["state_dict"])
        head.load_state_dict(ex["head_state_dict"])
        target.load_state_dict(ex["target_state_dict"])
        optimizer.load_state_dict(ex["optimizer"])
        scheduler.load_state_dict(ex["scheduler"])
        state.update(ck["meta"]["counters"])
        curves, validations = list(ck["meta"]["curves"]), list(ck["meta"]["validations"])
        act_rng.bit_generator.state = json.loads(ex["act_rng"])
        env.rng.bit_generator.state = json.loads(ex["world_rng"])
        replay.rng.bit_generator.state = json.loads(ex["replay_rng"])
        replay.load_state(ex["replay"])
        for k in ENV_ARRAYS:
            getattr(env, k)[...] = ex["env"][k].numpy()
        env.config.w_max = int(ex["env_w_max"])
        ep_return = ex["ep_return"].numpy().copy()
        writer.load_state(ex["pending"])
        if "demo" in ex:
            demo = FeatureReplay(int(ex["demo_capacity"]), n_feat, np.random.default_rng(0))
            demo.load_state(ex["demo"])
            demo.rng.bit_generator.state = json.loads(ex["demo_rng"])
        obs, mask = env.observation(), env.action_mask()
    else:
        target.load_state_dict(head.state_dict())
        env.config.w_max = curriculum(cfg, 0)[1]
        obs, info = env.reset()
        mask = info["action_mask"]
    target.eval()
    net_with_gains = {**net_cfg, "trajectory_gains": env.config.gains or gains_data()}
    val_sets = validation_sets(cfg) if cfg.validate_every else {}
    fields = plan_fields(q_net, obs["grid"])
    feat = gather_features(fields, env.cell)
    window = {"return": [], "success": [], "q": [], "loss": [], "steps": []}
    t_start, t_base = time.perf_counter(), state["wall_s"]
    last_ckpt = state["episode"]

    def meta(final=False):
        return {"train_config": asdict(cfg), "env_config": env.config.to_dict(), "counters": dict(state),
                "curves": curves, "validations": validations, "params": count_params(net_cfg),
                "trainable_params": count_params(net_cfg, trainable_only=True), "flops": count_flops(net_cfg),
                "families": families, "holdout": holdout, "final": final}

    def save(final=False):
        state["wall_s"] = t_base + time.perf_counter() - t_start
        extra = {"head_state_dict": head.state_dict(), "target_state_dict": target.state_dict(),
                 "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                 "act_rng": json.dumps(act_rng.bit_generator.state),
                 "world_rng": json.dumps(env.rng.bit_generator.state),
                 "replay_rng": json.dumps(replay.rng.bit_generator.state), "replay": replay.to_state(),
                 "env": {k: torch.from_numpy(np.ascontiguousarray(getattr(env, k))) for k in ENV_ARRAYS},
                 "env_w_max": int(env.config.w_max), "ep_return": torch.from_numpy(ep_return.copy()),
                 "pending": writer.to_state()}
        if demo is not None:
            extra.update(demo=demo.to_state(), demo_capacity=demo.capacity,
                         demo_rng=json.dumps(demo.rng.bit_generator.state))
        save_checkpoint(ckpt_path, KIND, net_with_gains, q_net.state_dict(), meta=meta(final), extra=extra)
        curves_json = json.dumps({"curves": curves, "validations": validations}, indent=1)
        (run_dir / "curves.json").write_text(curves_json + "\n")

    if cfg.demo_episodes and demo is None:  # the demonstration stage (DQfD): collect, then pretrain
        demo = demonstrations(cfg, q_net, families, env_cfg)
        for _ in range(cfg.demo_updates):
            b = demo.sample(cfg.batch_size)
            loss = head_loss(head, target, b, cfg) + cfg.demo_weight * margin_loss(head, b, cfg.demo_margin)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 10.0)
            optimizer.step()
            state["updates"] += 1
            state["demo_updates"] = state.get("demo_updates", 0) + 1
            if state["updates"] % cfg.target_update == 0:
                target.load_state_dict(head.state_dict())
        state["demo_transitions"] = len(demo)

    while state["episode"] < cfg.episodes:
        if cfg.max_minutes and time.perf_counter() - t_start > 60 * cfg.max_minutes:
            break
        if stop_after is not None and state["episode"] >= stop_after:
            break
        eps = epsilon(cfg, state["episode"])
        q = head_q(head, feat, obs["state"])
        if cfg.act_policy == "raw":
            greedy, rand = raw_argmax(q), act_rng.integers(0, N_ACTIONS, size=cfg.num_envs)
        else:
            greedy, rand = masked_argmax(q, mask), random_legal(mask, act_rng)
        action = np.where(act_rng.random(cfg.num_envs) < eps, rand, greedy)
        window["q"].append(float(np.mean(np.max(q, axis=1))))
        next_obs, reward, term, trunc, info = env.step(action)
        collided = info["collided"]
        next_feat = gather_features(fields, env.cell)
        nmask = info["action_mask"]
        state["env_steps"] += cfg.num_envs
        ep_return += reward
        writer.push(range(cfg.num_envs), feat, obs["state"], action, reward, next_feat, next_obs["state"], nmask,
                    term | trunc | collided, term | collided)
        done = np.flatnonzero(term | trunc)
        for i in done:
            success = bool(info["outcome"][i] == SUCCESS)
            window["return"].append(float(ep_return[i]))
            window["success"].append(success)
            window["steps"].append(int(info["steps"][i]))
            state["successes"] += int(success)
            state["episode"] += 1
        ep_return[done] = 0.0
        if done.size:
            env.config.w_max = curriculum(cfg, state["episode"])[1]
            env.reset_envs(done)
            next_obs = env.observation()
            fields[done] = plan_fields(q_net, next_obs["grid"][done])
            next_feat[done] = gather_features(fields[done], env.cell[done])
        obs, feat, mask = next_obs, next_feat, env.action_mask()

        if len(replay) >= cfg.learning_starts:
            for _ in range(cfg.updates_per_step):
                if demo is None:
                    loss = head_loss(head, target, replay.sample(cfg.batch_size), cfg)
                else:
                    n_demo = int(round(cfg.demo_ratio * cfg.batch_size))
                    bd = demo.sample(n_demo)
                    ba = replay.sample(cfg.batch_size - n_demo)
                    both = {k: torch.cat([ba[k], bd[k]]) for k in ba}
                    loss = head_loss(head, target, both, cfg) + \
                        cfg.demo_weight * margin_loss(head, bd, cfg.demo_margin) * n_demo / cfg.batch_size
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, 10.0)
                optimizer.step()
                scheduler.step()
                state["updates"] += 1
                window["loss"].append(float(loss.detach()))
                if state["updates"] % cfg.target_update == 0:
                    target.load_state_dict(head.state_dict())

        if len(window["return"]) >= cfg.log_every:
            point = {"episode": state["episode"], "env_steps": state["env_steps"], "updates": state["updates"],
                     "wall_s": round(t_base + time.perf_counter() - t_start, 2),
                     "return": float(np.mean(window["return"])), "success": float(np.mean(window["success"])),
                     "cumulative_success": state["successes"] / max(1, state["episode"]),
                     "mean_q": float(np.mean(window["q"])), "loss": float(np.mean(window["loss"])) if window["loss"]
                     else None, "steps": float(np.mean(window["steps"])), "epsilon": eps,
                     "w_max": int(env.config.w_max), "difficulty_cap": difficulty_cap(cfg, state["episode"]),
                     "lr": scheduler.get_last_lr()[0]}
            curves.append(point)
            window = {k: [] for k in window}
            if on_progress:
                on_progress(point)
        if cfg.validate_every and state["episode"] // cfg.validate_every > len(validations):
            val = validate(q_net, head, val_sets, env_cfg)
            score = validation_score(val, families)
            validations.append({"episode": state["episode"], "updates": state["updates"], "score": score,
                                "wall_s": round(t_base + time.perf_counter() - t_start, 2), "families": val})
            waypoints = validation_waypoints(val, families)
            if score > state["best_score"] or (cfg.preset in WAYPOINT_TIEBREAK and score == state["best_score"]
                                               and waypoints < state.get("best_waypoints", math.inf)):
                state["best_score"], state["best_waypoints"] = score, waypoints
                head.load_into(q_net)
                save_checkpoint(run_dir / "best.pt", KIND, net_with_gains, q_net.state_dict(), meta=meta())
            if on_progress:
                on_progress({**curves[-1], "validation": score} if curves else {"validation": score})
        if state["episode"] - last_ckpt >= cfg.checkpoint_every:
            save()
            last_ckpt = state["episode"]
    finished = state["episode"] >= cfg.episodes
    save(final=finished)
    try:
        plot_curves(curves, run_dir / "curves.png", title="DQN planner training ('plan' preset)")
    except Exception:  # pragma: no cover - plotting must never lose a trained model
        pass
    return {"episodes": state["episode"], "finished": finished, "updates": state["updates"],
            "env_steps": state["env_steps"], "wall_s": state["wall_s"], "params": count_params(net_cfg),
            "trainable_params": count_params(net_cfg, trainable_only=True), "flops": count_flops(net_cfg),
            "checkpoint": str(ckpt_path), "best": str(run_dir / "best.pt") if validations else None,
            "best_score": state["best_score"], "families": families, "holdout": holdout,
            "last": curves[-1] if curves else None, "last_validation": validations[-1] if validations else None}

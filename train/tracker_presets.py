"""The named recipes of `edgeflight train tracker --preset`: robust, finetune, polish, join, refine, shaped
and ci (docs/tracker.md). Owns only these TrackerConfig constructors; the defaults of TrackerConfig
itself (train.td3) are the thesis-shaped torque actor's.
"""

from __future__ import annotations

from dataclasses import replace

from train.td3 import TrackerConfig


def robust_config(action: str = "torque") -> TrackerConfig:
    """The domain-randomized recipe (`--preset robust`, docs/tracker.md): mismatch 0.2, noise,
    gusts, protocol starts, distance shaping, a curriculum, lighter BC, selection on nominal +
    robust validation; shorter pre-training (8 x 400 steps) so that TD3 gets most of the budget."""
    return TrackerConfig(action=action, mismatch=0.2, noise=True, gust_rate=0.002, gust_max=40.0, protocol_starts=0.3,
                         shaping=2.0, curriculum_steps=4000, validate_robust=True, val_per_shape=8,
                         pretrain_rounds=8, pretrain_steps=400, bc_weight=0.5, actor_lr=5e-5, validate_every=1000,
                         critic_warmup=2000, checkpoint_every_s=240.0)


def finetune_config(init_from: str, action: str = "torque") -> TrackerConfig:
    """`--preset finetune --init-from CKPT`: TD3 (+BC) from a trained actor under the robust recipe's
    randomization, with 30 % nominal episodes, no curriculum, and selection on the validation
    scores relative to the baselines' (docs/tracker.md)."""
    return replace(robust_config(action), init_from=init_from, nominal_episodes=0.3, select="relative",
                   curriculum_steps=0, validate_every=500, critic_warmup=2000)


def ci_config() -> TrackerConfig:
    """A run of about a minute on one core (tests, `--preset ci`): small but real."""
    return TrackerConfig(n_envs=64, pretrain_rounds=4, pretrain_steps=150, pretrain_epochs=4, td3_steps=100,
                         critic_warmup=100, validate_every=50, val_per_shape=2, buffer_size=20_000,
                         time_budget_s=600.0)


def polish_config(init_from: str, action: str = "torque") -> TrackerConfig:
    """`--preset polish --init-from CKPT`: imitation only (DAgger, the actor flies from the first
    round) from a trained actor, on episodes of which 30 % start almost on the reference, with
    near-reference pairs weighted up in the loss, so that the copy keeps the teacher's precision
    in the settled states where it had lost it (docs/tracker.md); no TD3; relative selection."""
    return replace(finetune_config(init_from, action), init_imitation=True, settled_starts=0.3, settled_weight=4.0,
                   pretrain_rounds=8, pretrain_steps=400, pretrain_epochs=3, pretrain_lr=3e-4, td3_steps=0,
                   buffer_size=1000)


JOIN_TEACHER = (25.0, 7.0, 6.0, 2.54, 0.8, 15.0, 0.3, 0.5)
"""The `join` recipe's teacher (`uav.joining.joining_teacher` gains): the polish teacher with k_R
ramped from 6 (within 0.3 m of the reference) to 15 N m/rad (beyond 0.5 m), chosen on the
validation flights (docs/tracker.md)."""


def join_config(init_from: str, action: str = "torque") -> TrackerConfig:
    """`--preset join --init-from CKPT`: the polish recipe with the joining teacher (JOIN_TEACHER),
    whose stiff attitude loop far from the reference joins the trajectory faster while the soft
    loop near it keeps the lagged, delayed vehicle stable (docs/tracker.md)."""
    return replace(polish_config(init_from, action), expert_gains=JOIN_TEACHER)


def refine_config(init_from: str, action: str = "torque") -> TrackerConfig:
    """`--preset refine --init-from CKPT`: the join recipe with smaller steps and more weight on
    the settled states (imitation lr 1e-4 decaying to 1e-5, near-reference weight 8, 4 epochs per
    round), for an actor that already imitates the joining teacher: the join recipe's lr 3e-4 first
    moved such an actor away from its teacher on the validation flights (docs/tracker.md)."""
    return replace(join_config(init_from, action), pretrain_lr=1e-4, settled_weight=8.0, pretrain_epochs=4)


SHAPED_TEACHER = (25.0, 7.0, 5.0, 2.54, 1.0, 12.0, 0.3, 0.5, 48.0, 8.0, 6.0, 0.5, 0.05, 0.127)
"""The `shaped` recipe's teacher (`uav.joining.ShapedJoining` gains): near the reference Lee's law with
k_x 25 m, k_v 7 m, k_R 5, k_W 2.54; from 0.3 to 0.5 m away k_R ramps to 12 and the position loop to
k_x 48 m, k_v 8 m with a square-root speed profile of 6 m/s^2, feedback <= 1 g horizontally and
0.5 g vertically; yaw k_R 0.05, k_W 0.127 without feed-forward. Chosen on validation flights
(docs/tracker.md)."""


def shaped_config(init_from: str, action: str = "torque") -> TrackerConfig:
    """`--preset shaped --init-from CKPT`: the join recipe with the shaped joining teacher
    (SHAPED_TEACHER), which joins faster than the joining teacher, stays as stable under the robust
    conditions and spends less power on the heading (docs/tracker.md)."""
    return replace(join_config(init_from, action), expert_gains=SHAPED_TEACHER)


INIT_PRESETS = {"finetune": finetune_config, "polish": polish_config, "join": join_config, "refine": refine_config,
                "shaped": shaped_config}
"""The recipes that start from a trained actor (`--init-from`), by preset name."""

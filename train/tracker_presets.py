"""The named recipes of `edgeflight train tracker --preset`: robust, finetune, polish and ci
(docs/tracker.md). Owns only these TrackerConfig constructors; the defaults of TrackerConfig
itself (train.td3) are the thesis-shaped torque actor's.
"""

from __future__ import annotations

from dataclasses import replace

from train.td3 import TrackerConfig
from uav.errors import InputError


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


def main(argv=None) -> None:
    """`python -m train.tracker_presets --init-from CKPT --out PATH [--expert-gains ...]`: the polish
    recipe (not yet a `--preset` of `edgeflight train tracker`); progress on stderr."""
    import argparse
    import json
    import sys

    import torch

    from train.td3 import strip_checkpoint, train_tracker

    ap = argparse.ArgumentParser(description="Imitation polishing of a trained tracker actor (polish recipe).")
    ap.add_argument("--init-from", required=True, help="tracker checkpoint to start from")
    ap.add_argument("--out", required=True, help="resume checkpoint to write")
    ap.add_argument("--expert-gains", type=float, nargs=5, default=None, metavar=("KX", "KV", "KR", "KW", "FB"),
                    help="teacher gains: k_x/m, k_v/m [1/s^2, 1/s], k_R [N m/rad], k_W [N m s/rad], feedback limit [g]")
    ap.add_argument("--rounds", type=int, default=None, help="DAgger rounds (default: the recipe's 8)")
    ap.add_argument("--strip", default=None, help="also write the small shipped artifact here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = polish_config(args.init_from)
    if args.expert_gains:
        cfg = replace(cfg, expert_gains=tuple(args.expert_gains))
    if args.rounds:
        cfg = replace(cfg, pretrain_rounds=args.rounds)
    try:
        train_tracker(cfg, out_path=args.out, log=lambda event, info: print(event, json.dumps(info, default=float),
                                                                            file=sys.stderr, flush=True))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if args.strip:
        strip_checkpoint(args.out, args.strip)


if __name__ == "__main__":
    main()

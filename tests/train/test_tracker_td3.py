"""Tests of train/td3.py: architecture, output scaling, checkpoint contract, and a short
training run that must beat the untrained actor."""

import json

import numpy as np
import pytest
import torch

from train.checkpoint import load_checkpoint
from train.td3 import (
    KIND,
    Actor,
    Critic,
    actor_config,
    build_actor,
    load_actor_controller,
    macs_per_decision,
    train_tracker,
)
from train.tracker_presets import ci_config
from train.tracker_validation import _score
from uav.constants import GRAVITY
from uav.controllers import OUTPUT_NEGATIVE_SLOPE, command_from_output
from uav.dynamics import QuadrotorParams

PARAMS = QuadrotorParams()


@pytest.mark.parametrize("obs_dim", [36, 42])
def test_actor_architecture_and_macs(obs_dim):
    actor = Actor(obs_dim)
    linears = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    assert [(l.in_features, l.out_features) for l in linears] == [(obs_dim, 64), (64, 128), (128, 128), (128, 4)]
    acts = [m for m in actor.net if not isinstance(m, torch.nn.Linear)]
    assert [type(a).__name__ for a in acts] == ["ReLU", "ReLU", "ReLU", "LeakyReLU"]
    assert acts[-1].negative_slope == OUTPUT_NEGATIVE_SLOPE
    cfg = actor_config(obs_dim, obs_dim == 42, (64, 128, 128), PARAMS, 0.01)
    json.dumps(cfg)  # plain data only
    expected = obs_dim * 64 + 64 * 128 + 128 * 128 + 128 * 4
    assert cfg["macs_per_decision"] == expected == macs_per_decision([obs_dim, 64, 128, 128, 4])
    assert [l["activation"] for l in cfg["layers"]] == ["relu", "relu", "relu", "leaky_relu"]
    assert cfg["layers"][-1]["negative_slope"] == OUTPUT_NEGATIVE_SLOPE


def test_critic_branches():
    critic = Critic(42)
    assert (critic.state_branch.in_features, critic.state_branch.out_features) == (42, 32)
    assert (critic.action_branch.in_features, critic.action_branch.out_features) == (4, 32)
    dims = [(m.in_features, m.out_features) for m in critic.trunk if isinstance(m, torch.nn.Linear)]
    assert dims == [(32, 64), (64, 1)]
    q = critic(torch.zeros(5, 42), torch.full((5, 4), 0.5))
    assert q.shape == (5,)


def test_folded_network_equals_the_normalised_actor_and_config_scaling():
    torch.manual_seed(0)
    actor = Actor(42).double()
    actor.obs_mean.copy_(torch.randn(42))
    actor.obs_std.copy_(torch.rand(42) + 0.1)
    cfg = actor_config(42, True, (64, 128, 128), PARAMS, 0.01)
    net = build_actor(cfg, actor.folded_state_dict())
    x = torch.randn(64, 42, dtype=torch.float64)
    with torch.no_grad():
        # build_actor holds float32 weights, so agreement is to float32 rounding
        np.testing.assert_allclose(net.double()(x).numpy(), actor(x).numpy(), rtol=1e-6, atol=1e-6)
    # the config's output scaling is the one the controllers apply
    y = np.random.default_rng(1).uniform(-0.2, 1.2, (20, 4))
    sc = cfg["output_scaling"]
    u = np.clip(np.asarray(sc["offset"]) + np.asarray(sc["gain"]) * y, sc["low"], sc["high"])
    f, tau = command_from_output(y, PARAMS)
    np.testing.assert_allclose(u[:, 0], f)
    np.testing.assert_allclose(u[:, 1:], tau)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("tracker") / "ci.pt"
    result = train_tracker(ci_config(), out_path=path)
    return path, result


def test_short_training_beats_the_untrained_actor(short_run):
    """Pre-training + a little TD3 must turn crashes into tracking on held-out references."""
    _, result = short_run
    val = result["curves"]["validation"]
    untrained, best = val[0], result["state"]["best_val"]
    assert untrained["phase"] == "untrained"
    assert best["crashed"] == 0.0 and best["pos_err_l1"] < 0.3  # m
    assert _score(best) < 0.5 * _score(untrained)
    assert any(v["phase"] == "td3" for v in val)  # fine-tuning ran and was validated


def test_checkpoint_contract_and_controller(short_run):
    path, _ = short_run
    raw = torch.load(path, weights_only=True)
    assert raw["kind"] == KIND
    data = load_checkpoint(path, kind=KIND)
    assert sorted(data["state_dict"]) == [f"net.{i}.{p}" for i in (0, 2, 4, 6) for p in ("bias", "weight")]
    ctrl = load_actor_controller(path)
    from uav.references import sample_family
    from uav.rollout import fly

    refs = sample_family("line", 4, seed=9, n_samples=300)
    flight = fly(ctrl, refs, seed=0)
    assert not flight.crashed.any()
    assert flight.distance[:, -50:].max() < 0.5  # m


def test_resume_continues_the_step_count(short_run, tmp_path):
    path, result = short_run
    from dataclasses import replace

    cfg = replace(ci_config(), td3_steps=result["state"]["td3_step"] + 20)
    res2 = train_tracker(cfg, out_path=tmp_path / "resumed.pt", resume=str(path))
    assert res2["state"]["td3_step"] == cfg.td3_steps
    assert res2["state"]["round"] == ci_config().pretrain_rounds  # pre-training not repeated


def test_rates_checkpoint_flies_through_the_rate_loop(tmp_path):
    from train.checkpoint import save_checkpoint
    from uav.controllers import ReferenceSample
    from uav.dynamics import QuadState
    from uav.rate_control import RATE_DEFAULTS, rate_limits

    cfg = actor_config(42, True, (8, 8, 8), PARAMS, 0.01, action="rates")
    assert cfg["action"] == "rates" and cfg["output_scaling"]["names"][1:] == ["rate_x", "rate_y", "rate_z"]
    np.testing.assert_allclose(cfg["output_scaling"]["high"][1:], rate_limits())
    assert cfg["rate_control"]["params"] == RATE_DEFAULTS
    path = tmp_path / "rates.pt"
    save_checkpoint(path, KIND, cfg, Actor(42, (8, 8, 8)).folded_state_dict(), {})
    ctrl = load_actor_controller(path)
    assert ctrl.action == "rates" and ctrl.name.endswith("-rates")
    state = QuadState.hover(3, [0.0, 0.0, -1.0])
    thrust, torque = ctrl.update(0.0, state, ReferenceSample.hover(3, [0.2, 0.0, -1.0]))
    assert thrust.shape == (3,) and np.all(np.abs(torque) <= np.asarray(PARAMS.torque_max) + 1e-12)


def test_robust_preset_randomizes_and_validates_robustly():
    from train.tracker_presets import robust_config

    cfg = robust_config("rates")
    assert cfg.action == "rates" and cfg.mismatch == 0.2 and cfg.noise and cfg.validate_robust
    assert cfg.teacher == "estimate"  # labels are a function of what the actor observes
    v = {"pos_err_l1": 0.04, "crashed": 0.0, "robust_pos_err_l1": 0.2, "robust_crashed": 0.5}
    assert _score(v) == pytest.approx(0.5 * (0.04 + 0.5 * 0.2 + 0.5))


def test_init_from_unfolds_the_checkpoint_and_relative_score(short_run, tmp_path):
    """`init_from` starts TD3 from a checkpoint's actor: the unfolded network computes what the
    folded one does; 'relative' selection divides each condition's score by the baselines'."""
    from dataclasses import replace

    from train.td3 import _init_from_checkpoint
    from train.tracker_env import EnvConfig, TrackerEnv
    from uav.controllers import GeometricController
    from uav.references import sample_family

    path, _ = short_run
    cfg = replace(ci_config(), init_from=str(path), pretrain_steps=20)
    env = TrackerEnv(sample_family("line", 4, seed=3, n_samples=400), EnvConfig(n_envs=8, extended=True), seed=0)
    actor = Actor(42)
    scale = _init_from_checkpoint(actor, cfg, env, GeometricController(), np.random.default_rng(0))
    assert scale.shape == (4,) and bool((scale > 0).all()) and bool((actor.obs_std != 1).any())
    data = load_checkpoint(path, kind=KIND)
    folded = build_actor(data["config"], data["state_dict"])
    x = torch.randn(32, 42) * actor.obs_std + actor.obs_mean
    with torch.no_grad():
        np.testing.assert_allclose(actor(x).numpy(), folded(x).numpy(), rtol=1e-4, atol=1e-5)
    with pytest.raises(Exception, match="does not match"):
        _init_from_checkpoint(Actor(42, (32, 32, 32)), replace(cfg, hidden=(32, 32, 32)), env,
                              GeometricController(), np.random.default_rng(0))
    v = {"pos_err_l1": 0.04, "crashed": 0.0, "robust_pos_err_l1": 0.3, "robust_crashed": 0.5}
    assert _score(v) == pytest.approx(0.5 * (0.04 + 0.65))
    assert _score(v, {"": 0.02, "robust_": 0.65}) == pytest.approx(0.5 * (2.0 + 1.0))


def test_settled_weights_and_teacher_gains():
    """Imitation weights grow near the reference and have mean 1; expert_gains set the teacher."""
    from dataclasses import replace

    from train.td3 import TrackerConfig, expert_controller, settled_weights

    obs = torch.zeros(3, 42)
    obs[:, 0] = torch.tensor([0.0, 0.05, 1.0])  # distance to the reference [m]
    w = settled_weights(obs, 4.0)
    assert float(w.mean()) == pytest.approx(1.0) and w[0] > w[1] > w[2]
    assert torch.allclose(settled_weights(obs, 0.0), torch.ones(3))
    lee = expert_controller(TrackerConfig(), PARAMS)
    assert lee.kx == pytest.approx(16.0 * PARAMS.mass)
    stiff = expert_controller(replace(TrackerConfig(), expert_gains=(25.0, 7.0, 8.81, 2.54, 1.2)), PARAMS)
    assert stiff.kx == pytest.approx(25.0 * PARAMS.mass) and stiff.max_feedback_acc == pytest.approx(1.2 * GRAVITY)


def test_join_preset_is_the_polish_recipe_with_the_joining_teacher():
    from dataclasses import replace

    from train.td3 import expert_controller
    from train.tracker_presets import JOIN_TEACHER, join_config, polish_config
    from uav.joining import JoiningGeometric

    cfg = join_config("some.pt")
    assert cfg.expert_gains == JOIN_TEACHER and replace(cfg, expert_gains=()) == polish_config("some.pt")
    teacher = expert_controller(cfg, PARAMS)
    assert isinstance(teacher, JoiningGeometric) and (teacher.kr, teacher.kr_far) == (6.0, 15.0)


def test_refine_preset_is_the_join_recipe_with_smaller_steps():
    from dataclasses import replace

    from train.tracker_presets import join_config, refine_config

    cfg, join = refine_config("some.pt"), join_config("some.pt")
    assert cfg.pretrain_lr < join.pretrain_lr and cfg.settled_weight > join.settled_weight
    assert replace(cfg, pretrain_lr=join.pretrain_lr, settled_weight=join.settled_weight,
                   pretrain_epochs=join.pretrain_epochs) == join


def test_polish_preset_imitates_from_the_checkpoint(short_run, tmp_path):
    """`init_imitation`: DAgger rounds start from the checkpoint's actor (no untrained phase, no
    TD3 with td3_steps 0); the saved actor is never worse on validation than the start."""
    from dataclasses import replace

    from train.tracker_presets import polish_config

    path, _ = short_run
    cfg = replace(polish_config(str(path)), n_envs=16, pretrain_rounds=2, pretrain_steps=30, pretrain_epochs=1,
                  validate_robust=False, select="absolute", val_per_shape=1)
    assert polish_config(str(path)).init_imitation and polish_config(str(path)).td3_steps == 0
    result = train_tracker(cfg, out_path=tmp_path / "polish.pt")
    val = result["curves"]["validation"]
    assert [v["phase"] for v in val] == ["init", "pretrain", "pretrain"]
    assert len(result["curves"]["pretrain"]) == 2 and not result["curves"]["td3"]
    assert result["state"]["best_score"] == pytest.approx(min(_score(v) for v in val))

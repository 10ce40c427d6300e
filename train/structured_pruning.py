"""Structured pruning machinery shared by the planner and tracker pipelines (train/prune.py).

Owns: per-layer ratio parsing and checks, Torch-Pruning dependency groups (a conv filter or
linear row with its BatchNorm channel and the next layer's input slice), the Euclidean
projection onto the structured sparsity set, masks, physical removal, and Algorithm 2's ADMM
variables (Z, U, the penalty and the Z/U step). The choices are documented in train/prune.py.
Must not: train or know about checkpoints (train/prune.py does).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch_pruning as tp

from uav.errors import InputError


def parse_ratios(text: str | dict) -> dict[str, float]:
    """'conv2=0.7,conv3=0.82' -> {'conv2': 0.7, 'conv3': 0.82}; InputError on malformed input."""
    if isinstance(text, dict):
        items = list(text.items())
    else:
        items = []
        for part in str(text).split(","):
            if not part.strip():
                continue
            if "=" not in part:
                raise InputError(f"--ratios entry {part.strip()!r} is not LAYER=RATIO")
            k, v = part.split("=", 1)
            try:
                items.append((k.strip(), float(v)))
            except ValueError:
                raise InputError(f"--ratios entry {part.strip()!r}: {v.strip()!r} is not a number") from None
    if not items:
        raise InputError("--ratios is empty; give e.g. conv2=0.7,conv3=0.82")
    out = {}
    for k, v in items:
        if not (0.0 <= float(v) < 1.0) or not math.isfinite(float(v)):
            raise InputError(f"pruning ratio of {k} must lie in [0, 1), got {v}")
        out[str(k)] = float(v)
    return out


def check_ratios(ratios: dict, layers: dict[str, object], protected: tuple[str, ...]) -> None:
    for name in ratios:
        if name in protected:
            raise InputError(f"layer {name} is kept unpruned (the output layer: its rows are the actions); prunable: "
                             f"{', '.join(n for n in layers if n not in protected)}")
        if name not in layers:
            raise InputError(f"unknown layer {name!r}; prunable: {', '.join(n for n in layers if n not in protected)}")


class Group:
    """The dependency group of one layer's output channels: for each root channel j, the slices
    (tensor, dim, index) that removing channel j removes. `slices` holds (module, attr, dim,
    idx LongTensor, root LongTensor): tensor `getattr(module, attr)` index `idx[k]` along `dim`
    belongs to root channel `root[k]`."""

    def __init__(self, name: str, module: nn.Module, n: int, slices: list):
        self.name, self.module, self.n, self.slices = name, module, n, slices

    def sq_norms(self, values: dict | None = None) -> torch.Tensor:
        """(n,) squared L2 norm of each root channel's slices; `values` maps (id(module), attr) to
        replacement tensors (e.g. W + U), default the module's own parameters."""
        out = torch.zeros(self.n, dtype=torch.float64)
        for mod, attr, dim, idx, root in self.slices:
            t = values[(id(mod), attr)] if values is not None else getattr(mod, attr).detach()
            sq = t.double().pow(2)
            if t.dim() > 1:
                sq = sq.sum(dim=[d for d in range(t.dim()) if d != dim])
            out.index_add_(0, root, sq[idx])
        return out


def _root_fn(module):
    return tp.prune_conv_out_channels if isinstance(module, nn.Conv3d) else tp.prune_linear_out_channels


def dependency_groups(model: nn.Module, example_inputs, named: dict[str, nn.Module]) -> tuple:
    """(DependencyGraph, {name: Group}) for the output channels of the named Conv3d/Linear layers."""
    model.eval()
    graph = tp.DependencyGraph().build_dependency(model, example_inputs=example_inputs)
    groups = {}
    for name, mod in named.items():
        n = mod.out_channels if isinstance(mod, nn.Conv3d) else mod.out_features
        slices = []
        for item in graph.get_pruning_group(mod, _root_fn(mod), idxs=list(range(n))):
            target, how = item.dep.target.module, getattr(item.dep.handler, "__name__", "")
            idx, root = torch.as_tensor(item.idxs, dtype=torch.long), torch.as_tensor(item.root_idxs, dtype=torch.long)
            if isinstance(target, (nn.Conv3d, nn.Linear)):
                if how == "prune_out_channels":
                    slices.append((target, "weight", 0, idx, root))
                    if target.bias is not None:
                        slices.append((target, "bias", 0, idx, root))
                elif how == "prune_in_channels":
                    slices.append((target, "weight", 1, idx, root))
            elif isinstance(target, nn.modules.batchnorm._BatchNorm) and how == "prune_out_channels":
                slices += [(target, "weight", 0, idx, root), (target, "bias", 0, idx, root)]
            elif isinstance(target, nn.Module) and any(True for _ in target.parameters(recurse=False)):
                raise InputError(f"layer {name}: dependent {type(target).__name__} is not supported by the pruner")
        groups[name] = Group(name, mod, n, slices)
    return graph, groups


def keep_count(n: int, ratio: float) -> int:
    return max(1, int(round((1.0 - ratio) * n)))


def select_kept(sq_norms: torch.Tensor, ratio: float) -> torch.Tensor:
    """Bool (n,): the round((1 - ratio) n) groups of largest norm (ties: the lower index)."""
    n = len(sq_norms)
    order = sorted(range(n), key=lambda j: (-float(sq_norms[j]), j))
    keep = torch.zeros(n, dtype=torch.bool)
    keep[order[:keep_count(n, ratio)]] = True
    return keep


def masks_for(groups: dict[str, Group], kept: dict[str, torch.Tensor]) -> dict:
    """{(id(module), attr): (tensor, 0/1 mask)} zeroing every slice of every dropped group."""
    masks = {}
    for name, keep in kept.items():
        for mod, attr, dim, idx, root in groups[name].slices:
            key = (id(mod), attr)
            t = getattr(mod, attr)
            if key not in masks:
                masks[key] = (t, torch.ones_like(t))
            drop = idx[~keep[root]]
            masks[key][1].index_fill_(dim, drop, 0.0)
    return masks


def project(groups: dict[str, Group], ratios: dict[str, float], values: dict | None = None) -> tuple[dict, dict]:
    """Projection onto the structured sparsity set: (kept {name: bool (n,)}, masks) for `values`
    (W + U; default the weights). Z = values * mask."""
    kept = {name: select_kept(groups[name].sq_norms(values), r) for name, r in ratios.items()}
    return kept, masks_for(groups, kept)


@torch.no_grad()
def apply_masks(masks: dict) -> None:
    for t, m in masks.values():
        t.mul_(m)


def physically_prune(graph, groups: dict[str, Group], kept: dict[str, torch.Tensor]) -> None:
    """Remove the dropped channels (and their dependents) with Torch-Pruning, in place."""
    for name, keep in kept.items():
        drop = torch.nonzero(~keep).flatten().tolist()
        if drop:
            mod = groups[name].module
            graph.get_pruning_group(mod, _root_fn(mod), idxs=drop).prune()


def admm_state(masks: dict) -> tuple[dict, dict]:
    """Z = W * mask (initial projection) and U = 0 for every masked tensor."""
    z = {k: (t.detach() * m).clone() for k, (t, m) in masks.items()}
    u = {k: torch.zeros_like(t) for k, (t, _) in masks.items()}
    return z, u


def admm_residual(tensors: dict, z: dict) -> float:
    """||W - Z|| over the ADMM tensors."""
    return float(math.sqrt(sum(float((tensors[k].detach() - z[k]).pow(2).sum()) for k in z)))


class ADMM:
    """Algorithm 2's ADMM variables for the tensors {key: Parameter} under one round's ratios.

    Called, it is the penalty rho/2 sum ||W - Z + U||^2 (a tensor to add to the loss).
    `update()` is the Z/U step: Z = proj(W + U), U = U + W - Z; `after_update()` runs it after
    an optimizer step when `every == 'minibatch'` (Algorithm 2) and does nothing for 'episode'
    (the caller updates once per penalty episode).
    """

    def __init__(self, groups, ratios: dict, tensors: dict, rho: float, every: str = "minibatch"):
        if every not in ("minibatch", "episode"):
            raise InputError(f"admm_update must be 'minibatch' or 'episode', got {every!r}")
        self.groups, self.ratios, self.tensors, self.rho, self.every = groups, ratios, tensors, rho, every
        self.kept, masks = project(groups, ratios)
        self.z, self.u = admm_state(masks)
        self.updates = 0

    def __call__(self) -> torch.Tensor:
        t, z, u = self.tensors, self.z, self.u
        return 0.5 * self.rho * sum((t[k] - z[k] + u[k]).pow(2).sum() for k in z)

    def update(self) -> None:
        with torch.no_grad():
            wu = {k: self.tensors[k].detach() + self.u[k] for k in self.z}
            self.kept, masks = project(self.groups, self.ratios, wu)
            self.z = {k: wu[k] * masks[k][1] for k in self.z}
            for k in self.u:
                self.u[k] += self.tensors[k].detach() - self.z[k]
        self.updates += 1

    def after_update(self) -> None:
        if self.every == "minibatch":
            self.update()

    def residual(self) -> float:
        return admm_residual(self.tensors, self.z)


def admm_round(groups, ratios, tensors: dict, train_fn, rho0: float, penalty_episodes: int,
               every: str = "minibatch") -> dict:
    """One ADMM round (Algorithm 2's inner loop) on the tensors {key: Parameter}:
    Z = proj(W), U = 0; for t < T: train W on loss + rho_t/2 ||W - Z + U||^2 (rho_t = 10^t rho0),
    train_fn(admm) calling admm() for the penalty and admm.after_update() after each optimizer
    step (the Z/U step per minibatch; with every='episode' the Z/U step runs once after each
    penalty episode instead). Returns the residuals ||W - Z|| after each penalty episode, the
    Z/U step count and the final kept sets."""
    admm = ADMM(groups, ratios, tensors, rho0, every)
    residuals = []
    for t in range(penalty_episodes):
        admm.rho = rho0 * 10.0 ** t
        train_fn(admm)
        if every == "episode":
            admm.update()
        residuals.append(admm.residual())
    return {"kept": admm.kept, "residuals": residuals, "zu_updates": admm.updates}

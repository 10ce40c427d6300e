"""Training FLOPs counted by torch (train/flops.py): counting each distinct call once equals
counting every call, and the counts are what the layers' shapes give by hand."""

import torch
import torch.nn as nn
from torch.utils.flop_counter import FlopCounterMode

from train.flops import FlopLedger


def _net(width=8):
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv3d(1, width, 3, padding=1), nn.ReLU(), nn.Flatten(), nn.Linear(width * 64, 5))


def test_forward_flops_are_twice_the_macs():
    net, x = _net(), torch.zeros(3, 1, 4, 4, 4)
    ledger = FlopLedger()
    ledger.count("act", net, x, lambda: net(x))
    macs = 3 * (4 ** 3 * 8 * 27 + 8 * 64 * 5)  # conv: every output voxel and channel, 27 taps; then the linear
    assert ledger.total == 2 * macs


def test_ledger_equals_counting_every_call():
    net = _net()
    calls = [torch.randn(b, 1, 4, 4, 4) for b in (2, 5, 2, 2, 5, 7)]
    ledger = FlopLedger()
    every = 0
    for x in calls:
        def step(x=x):
            net.zero_grad()
            net(x).pow(2).sum().backward()

        ledger.count("update", net, x, step)
        with FlopCounterMode(display=False) as mode:
            step()
        every += mode.get_total_flops()
    assert ledger.calls == len(calls) and ledger.total == every > 0


def test_a_smaller_network_is_a_new_key():
    big, small, x = _net(8), _net(4), torch.zeros(1, 1, 4, 4, 4)
    ledger = FlopLedger()
    ledger.count("act", big, x, lambda: big(x))
    after_big = ledger.total
    ledger.count("act", small, x, lambda: small(x))
    assert 0 < ledger.total - after_big < after_big

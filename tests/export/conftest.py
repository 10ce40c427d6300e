"""Fixtures of the export tests (builders in export_testnets.py)."""

import pytest

from export.graph import graph_from_layers

from export_testnets import (
    PLANNER_LAYERS,
    PlannerNet,
    numpy_state,
    planner_inputs,
    tracker_inputs,
    tracker_layers,
    tracker_torch,
)


@pytest.fixture(scope="session")
def tracker():
    net = tracker_torch()
    g = graph_from_layers("tracker", "tracker_actor", {"state": (36,)}, tracker_layers(), numpy_state(net))
    return net, g


@pytest.fixture(scope="session")
def planner():
    net = PlannerNet()
    g = graph_from_layers("planner", "planner_dqn", {"grid": (1, 6, 6, 6), "state": (9,)}, PLANNER_LAYERS,
                          numpy_state(net))
    return net, g


@pytest.fixture(scope="session")
def tracker_bundle(tracker):
    from export.quantize import quantize_graph

    return quantize_graph(tracker[1], tracker_inputs(400, seed=1))


@pytest.fixture(scope="session")
def planner_bundle(planner):
    from export.quantize import quantize_graph

    return quantize_graph(planner[1], planner_inputs(200, seed=1))

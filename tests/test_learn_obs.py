"""Observations, candidate features and neighbour lists of the learned agent policy."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import hand_world

from sjrl import guidance
from sjrl.grid import Map
from sjrl.guidance import CostRows, HeuristicTable
from sjrl.learn.obs import (
    BLOCKED_CANDIDATE,
    BLOCKED_HEURISTIC,
    HEURISTIC_CLIP,
    OBS_LAYOUT,
    OBS_VERSION,
    ObservationBuilder,
    action_mask,
    candidate_mask,
    neighbours,
)
from sjrl.planners.common import candidate_order
from sjrl.world import World

# Vertex (1, 1) is blocked. 3 rows x 5 columns, 14 free cells.
SMALL = """
.....
.@...
.....
"""

OPEN = """
.......
.......
.......
.......
.......
"""


def unit_table(world: World) -> CostRows:
    table = HeuristicTable(world.map, None, rotations=world.model.rotates, unit_cost=True)
    return table.rows(world.goal)


def test_layout_names_version_and_shape():
    assert OBS_LAYOUT.startswith(f"{OBS_VERSION}: 7x11x11")
    builder = ObservationBuilder(Map.from_text(SMALL), view=5, edge_cost=1.0)
    assert builder.layout.startswith(f"{OBS_VERSION}: 7x5x5")
    assert builder.layout != OBS_LAYOUT
    with pytest.raises(ValueError, match="odd"):
        ObservationBuilder(Map.from_text(SMALL), view=4)


def test_obstacles_at_known_offsets_and_outside_padding():
    world = hand_world(SMALL, "r2", [(0, 0)], [(0, 2)])
    h = unit_table(world)
    obs = ObservationBuilder(world.map, view=5).build(world, h, np.zeros(1, bool), np.zeros(1))
    assert obs.shape == (1, 7, 5, 5) and obs.dtype == np.float32
    # View cell (a, b) is map cell (a - 2, b - 2): rows -2, -1 and columns -2, -1 are outside.
    expected = np.array(
        [
            [1, 1, 1, 1, 1],
            [1, 1, 1, 1, 1],
            [1, 1, 0, 0, 0],
            [1, 1, 0, 1, 0],  # map row 1: (1, 1) is blocked
            [1, 1, 0, 0, 0],
        ],
        dtype=np.float32,
    )
    np.testing.assert_array_equal(obs[0, 0], expected)
    # Blocked and outside cells hold the constant in every heuristic channel.
    assert np.all(obs[0, 3:][:, expected == 1] == BLOCKED_HEURISTIC)


def test_default_view_covers_whole_small_map():
    world = hand_world(SMALL, "r2", [(0, 0), (2, 4)], [(0, 2), (0, 0)])
    h = unit_table(world)
    obs = ObservationBuilder(world.map).build(world, h, np.zeros(2, bool), np.zeros(2))
    assert obs.shape == (2, 7, 11, 11)
    # Every free cell of the 3x5 map lies in an 11x11 view centred anywhere on it.
    assert (obs[:, 0] == 0).sum(axis=(1, 2)).tolist() == [14, 14]
    # Agent 1 at (2, 4) sees the blocked cell (1, 1) at view (5 - 1, 5 - 3).
    assert obs[1, 0, 4, 2] == 1 and obs[1, 0, 5, 5] == 0


def test_priority_and_busy_channels():
    starts = [(0, 0), (0, 2), (2, 0)]
    world = hand_world(SMALL, "r2", starts, [(2, 4), (2, 4), (2, 4)])
    h = unit_table(world)
    priority = np.array([0.5, 0.9, 0.1])
    busy = np.array([True, False, True])
    obs = ObservationBuilder(world.map, view=5).build(world, h, busy, priority)

    prio = np.zeros((3, 5, 5))
    prio[0, 2, 4], prio[0, 4, 2] = 1, -1  # A: B (higher) to the E, C (lower) to the S
    prio[1, 2, 0], prio[1, 4, 0] = -1, -1  # B: both lower
    prio[2, 0, 2], prio[2, 0, 4] = 1, 1  # C: both higher
    np.testing.assert_array_equal(obs[:, 1], prio)

    status = np.zeros((3, 5, 5))
    for i, (r, c) in enumerate(starts):
        for j, (rj, cj) in enumerate(starts):
            a, b = rj - r + 2, cj - c + 2
            if 0 <= a < 5 and 0 <= b < 5:
                status[i, a, b] = 1 if busy[j] else -1
    np.testing.assert_array_equal(obs[:, 2], status)
    assert obs[0, 2, 2, 2] == 1 and obs[1, 2, 2, 2] == -1  # the agent's own status


def test_heuristic_channels_hand_values():
    # Agent at (0, 0) facing E, goal (0, 2): two forward moves with unit costs.
    world = hand_world(SMALL, "r2", [(0, 0)], [(0, 2)], oris=[0])
    h = unit_table(world)
    builder = ObservationBuilder(world.map, view=5, edge_cost=1.0)
    assert builder.scale == 5.0
    obs = builder.build(world, h, np.zeros(1, bool), np.zeros(1))
    h = obs[0, 3:]  # [4, 5, 5], channel o = orientation o
    assert h[0, 2, 2] == 0.0  # own state
    np.testing.assert_allclose(h[:, 2, 4], -2 / 5)  # the goal, every orientation
    assert h[3, 2, 2] == pytest.approx((3 - 2) / 5)  # own cell facing N: one turn more
    assert h[0, 2, 3] == pytest.approx((1 - 2) / 5)  # (0, 1) facing E


def test_heuristic_channels_match_table():
    world = World(Map.from_text(OPEN), "r2", 6, seed=3)
    w = guidance.uniform(world.map)
    h = HeuristicTable(world.map, w, rotations=True).rows(world.goal)
    table, row = h.costs(), h.row
    builder = ObservationBuilder(world.map, view=7)
    obs = builder.build(world, h, np.zeros(6, bool), np.zeros(6))
    m = world.map
    for i in range(6):
        r0, c0 = m.cells[world.pos[i]]
        own = table[row[i], 4 * world.pos[i] + world.ori[i]]
        for a in range(7):
            for b in range(7):
                r, c = r0 + a - 3, c0 + b - 3
                if not (0 <= r < m.height and 0 <= c < m.width):
                    continue
                v = m.index[r, c]
                for o in range(4):
                    want = np.clip((table[row[i], 4 * v + o] - own) / builder.scale, -4, 4)
                    assert obs[i, 3 + o, a, b] == pytest.approx(want, abs=1e-6)


def test_vertex_model_table_fills_all_orientations():
    world = hand_world(SMALL, "robust", [(0, 0)], [(0, 2)])
    h = unit_table(world)
    assert h.table.shape[1] == world.map.num_vertices
    obs = ObservationBuilder(world.map, view=5, edge_cost=1.0).build(
        world, h, np.zeros(1, bool), np.zeros(1)
    )
    for o in range(1, 4):
        np.testing.assert_array_equal(obs[0, 3 + o], obs[0, 3])
    assert obs[0, 3, 2, 2] == 0 and obs[0, 3, 2, 4] == pytest.approx(-2 / 5)
    assert obs[0, 3, 4, 2] == pytest.approx((4 - 2) / 5)  # (2, 0): 4 moves away


def test_heuristic_values_are_clipped_and_bad_tables_refused():
    world = hand_world(SMALL, "r2", [(0, 0)], [(2, 4)])
    h = unit_table(world)
    builder = ObservationBuilder(world.map, view=5, edge_cost=0.01)
    obs = builder.build(world, h, np.zeros(1, bool), np.zeros(1))
    assert np.abs(obs[0, 3:]).max() == HEURISTIC_CLIP
    with pytest.raises(ValueError, match="heuristic table"):
        cut = CostRows(h.table[:, :-1], h.row, h.levels)
        builder.build(world, cut, np.zeros(1, bool), np.zeros(1))
    with pytest.raises(ValueError, match="shape"):
        builder.build(world, h, np.zeros(2, bool), np.zeros(1))


def test_candidate_mask_and_features_hand_case():
    # (0, 1): S is the blocked (1, 1), N is outside the map.
    world = hand_world(SMALL, "r2", [(0, 1)], [(0, 3)], oris=[0])
    h = unit_table(world)
    mask = candidate_mask(world)
    assert mask.tolist() == [[True, False, True, False, True]]
    feat = ObservationBuilder(world.map, view=5, edge_cost=1.0).candidate_features(world, h)
    assert feat.shape == (1, 5) and feat.dtype == np.float32
    # own h = 2; E: 1 + h((0,2),E) = 2; W: 2 turns + 1 + h((0,0),W) = 2 + 1 + 5; stay: 1 + 2.
    np.testing.assert_allclose(
        feat[0], [0.0, BLOCKED_CANDIDATE, (8 - 2) / 5, BLOCKED_CANDIDATE, 1 / 5], atol=1e-6
    )
    assert np.all(feat[~mask] == BLOCKED_CANDIDATE)
    assert np.all(feat[mask] < BLOCKED_CANDIDATE)


def test_stay_is_always_a_valid_candidate():
    world = World(Map.from_text(SMALL), "robust", 14, seed=0)  # every free cell occupied
    mask = candidate_mask(world)
    assert mask[:, 4].all()
    np.testing.assert_array_equal(mask[:, :4], world.map.nbr[world.pos] >= 0)


def test_action_mask_forward_needs_free_cell_ahead():
    world = hand_world(SMALL, "r2", [(0, 1), (0, 0)], [(0, 3), (2, 0)], oris=[1, 1])
    assert action_mask(world).tolist() == [[False, True, True, True], [True, True, True, True]]


@pytest.mark.parametrize("model", ["r2", "robust"])
def test_candidate_features_order_like_candidate_order(model):
    world = World(Map.from_text(SMALL + SMALL.strip()), model, 8, seed=5)
    w = guidance.expert(world.map)
    h = HeuristicTable(world.map, w, rotations=world.model.rotates).rows(world.goal)
    feat = ObservationBuilder(world.map).candidate_features(world, h, w)
    zero = np.zeros((8, 5))
    order = candidate_order(world.pos, world.ori, world.map.nbr, w, h, world.model.rotates, zero)
    nb = world.map.nbr[world.pos]
    cand = np.concatenate([np.where(nb >= 0, nb, -1), world.pos[:, None]], axis=1)
    mine = np.take_along_axis(cand, np.argsort(feat, axis=1, kind="stable"), axis=1)
    np.testing.assert_array_equal(mine, order)


def test_neighbours_radius_two_hand_case():
    world = hand_world(OPEN, "robust", [(0, 0), (1, 2), (4, 6)], [(4, 0), (4, 1), (0, 6)])
    index, valid = neighbours(world, 2)
    assert index.dtype == np.int64 and valid.dtype == bool
    assert index.shape == (3, 1)
    assert valid.tolist() == [[True], [True], [False]]
    assert index[:2, 0].tolist() == [1, 0]
    assert index[2, 0] == 2  # padding holds the agent's own index


def test_neighbours_radius_five_and_zero():
    world = hand_world(OPEN, "robust", [(0, 0), (1, 2), (4, 6)], [(4, 0), (4, 1), (0, 6)])
    index, valid = neighbours(world, 5)
    assert index.shape == (3, 2)
    assert valid.tolist() == [[True, False], [True, True], [True, False]]
    assert index.tolist() == [[1, 0], [0, 2], [1, 2]]  # row-major window order, then padding
    index, valid = neighbours(world, 0)
    assert index.shape == valid.shape == (3, 0)


def test_agent_inputs_bundle():
    world = World(Map.from_text(OPEN), "r2", 5, seed=1)
    h = HeuristicTable(world.map, guidance.uniform(world.map), rotations=True).rows(world.goal)
    builder = ObservationBuilder(world.map)
    inputs = builder.agent_inputs(world, h, np.zeros(5, bool), np.arange(5.0))
    assert inputs.obs.shape == (5, 7, 11, 11)
    assert inputs.cand.shape == inputs.mask.shape == (5, 5)
    assert inputs.nbr_index.shape == inputs.nbr_valid.shape
    index, valid = neighbours(world, 5)
    np.testing.assert_array_equal(inputs.nbr_index, index)
    np.testing.assert_array_equal(inputs.nbr_valid, valid)
    np.testing.assert_array_equal(inputs.mask, candidate_mask(world))

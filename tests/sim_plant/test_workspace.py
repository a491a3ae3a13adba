"""Truth clearance to the Target (python-fcl) and to the JEM walls, with contact events."""

import math

import numpy as np
import pytest

from sim_plant.assets import load_target_geometry
from sim_plant.rotations import quat_exp
from sim_plant.workspace import Workspace

GEOM = load_target_geometry()
P_WT = np.array([0.0, -0.75, 0.0])
ID = np.array([0.0, 0.0, 0.0, 1.0])


def _ws():
    return Workspace(GEOM, np.array([2.8, 3.4, 1.4]), np.zeros(3))


def test_clearance_to_bus_face_and_rotated_target():
    ws = _ws()
    rep = ws.clearance([0.0, 0.75, 0.0], P_WT, ID)
    assert rep.target_clearance_m == pytest.approx(1.5 - 0.13 - 0.20, abs=1e-6)
    assert rep.target_nearest == "bus" and not rep.target_collision
    # 90 deg about z: the bus's +x end (0.25 m) faces the Chaser
    rep = ws.clearance([0.0, 0.75, 0.0], P_WT, quat_exp(np.array([0.0, 0.0, math.pi / 2])))
    assert rep.target_clearance_m == pytest.approx(1.5 - 0.25 - 0.20, abs=1e-6)


def test_penetration_and_events():
    ws = _ws()
    _, ev = ws.check(0, [0.0, 0.75, 0.0], P_WT, ID)
    assert ev == []
    rep, ev = ws.check(1, [0.0, -0.75 + 0.30, 0.0], P_WT, ID)
    assert rep.target_collision and rep.target_clearance_m == pytest.approx(0.30 - 0.13 - 0.20, abs=1e-4)
    assert [e.kind for e in ev] == ["target_collision_begin"]
    _, ev = ws.check(2, [0.0, -0.75 + 0.31, 0.0], P_WT, ID)
    assert ev == []  # still in contact: no new event
    _, ev = ws.check(3, [0.0, 0.75, 0.0], P_WT, ID)
    assert [e.kind for e in ev] == ["target_collision_end"]


def test_panel_is_part_of_the_geometry():
    ws = _ws()
    # above the solar panel (T x = -0.65, half thickness 0.01): sphere centre 0.25 m above it
    rep = ws.clearance(P_WT + np.array([-0.65, 0.0, 0.01 + 0.25]), P_WT, ID)
    assert rep.target_nearest == "solar_panel"
    assert rep.target_clearance_m == pytest.approx(0.05, abs=1e-6)


def test_wall_clearance_and_contact():
    ws = _ws()
    rep = ws.clearance([0.0, 0.75, 0.0], P_WT, ID)
    assert rep.wall_clearance_m == pytest.approx(0.7 - 0.2) and rep.wall_nearest in ("+z", "-z")
    rep = ws.clearance([0.0, 1.6, 0.0], P_WT, ID)
    assert rep.wall_nearest == "+y" and rep.wall_clearance_m == pytest.approx(1.7 - 1.6 - 0.2)
    assert rep.wall_collision
    _, ev = ws.check(0, [0.0, 0.75, -0.6], P_WT, ID)
    assert [e.kind for e in ev] == ["wall_contact_begin"]

"""One grasp in PyBullet: held, infeasible, refused; the object's material; the affordance checks."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from affordgrasp.errors import DatasetError, InputError
from affordgrasp.evaluation.sim.checks import CheckOptions, check_part, in_opening
from affordgrasp.evaluation.sim.execute import SimGrasp, SimOptions, check_grasp, execute_grasp
from affordgrasp.evaluation.sim.objects import DEFAULT_MATERIAL, MATERIALS, ObjectPhysics, sim_object
from affordgrasp.geometry.hand import load_hand

pytest.importorskip("pybullet")

HAND = load_hand("franka_hand")
# Shorter phases than the defaults keep the suite quick; the trial is the same.
QUICK = SimOptions(settle_s=0.1, close_s=0.4, lift_s=0.5, hold_s=0.2, shake_s=0.5)


def _box(width_m: float, depth_m: float = 0.03, height_m: float = 0.10) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=(width_m, depth_m, height_m))
    box.apply_translation((0.0, 0.0, height_m / 2))
    return box


def _grasp(tcp_m: np.ndarray, approach: np.ndarray, closing: np.ndarray, *, norm: float = 1.0) -> SimGrasp:
    rotation = np.column_stack([closing, np.cross(approach, closing), approach])
    quaternion = Rotation.from_matrix(rotation).as_quat() * norm
    return SimGrasp(tcp_m - HAND.grasp_depth_m * approach, quaternion, "test", 1)


DOWN, X = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])


def test_a_centred_grasp_from_above_holds_the_box_upright_and_runs_the_same_twice() -> None:
    box = sim_object("box", _box(0.05), "plastic")
    grasp = _grasp(np.array([0.0, 0.0, 0.07]), DOWN, X)
    first, again = execute_grasp(box, grasp, QUICK), execute_grasp(box, grasp, QUICK)
    assert first.status == "held", first.reason
    assert first.lifted_m == pytest.approx(QUICK.lift_m, abs=0.01)
    assert first.tilt_deg < 2.0 and first.contact_both
    assert (again.status, again.lifted_m, again.tilt_deg) == (first.status, first.lifted_m, first.tilt_deg)


def test_fingers_closing_on_the_edge_of_a_cylinder_let_it_slip() -> None:
    can = trimesh.creation.cylinder(radius=0.03, height=0.12)
    can.apply_translation((0.0, 0.0, 0.06))
    obj = sim_object("can", can, "aluminium")
    side = np.array([1.0, 0.0, 0.0])  # approach along +x, closing along y
    centred = execute_grasp(obj, _grasp(np.array([0.0, 0.0, 0.06]), side, np.array([0.0, 1.0, 0.0])), QUICK)
    on_surface = execute_grasp(obj, _grasp(np.array([-0.03, 0.0, 0.06]), side, np.array([0.0, 1.0, 0.0])), QUICK)
    assert centred.status == "held", centred.reason
    assert on_surface.status == "dropped" and on_surface.lifted_m < QUICK.min_lift_m


def test_an_approach_into_the_object_or_the_table_is_infeasible_and_says_which() -> None:
    wide = sim_object("wide", _box(0.095), "plastic")
    into_object = execute_grasp(wide, _grasp(np.array([0.0, 0.0, 0.07]), DOWN, X), QUICK)
    assert into_object.status == "infeasible" and "object" in into_object.reason
    assert into_object.lifted_m is None
    narrow = sim_object("narrow", _box(0.03, height_m=0.03), "plastic")
    # From the side, level with the table: the hand's body is wider than the object is high.
    into_table = execute_grasp(narrow, _grasp(np.array([0.0, 0.0, 0.015]), X, np.array([0.0, 0.0, 1.0])), QUICK)
    assert into_table.status == "infeasible" and "table" in into_table.reason


def test_a_non_unit_quaternion_is_an_error_outcome_naming_it() -> None:
    box = sim_object("box", _box(0.05), "plastic")
    outcome = execute_grasp(box, _grasp(np.array([0.0, 0.0, 0.07]), DOWN, X, norm=1.1), QUICK)
    assert outcome.status == "error" and "unit quaternion" in outcome.reason and not outcome.held
    with pytest.raises(InputError, match="unit quaternion"):
        check_grasp(np.zeros(3), [0.0, 0.0, 0.0, 0.5])
    with pytest.raises(InputError, match="3 finite"):
        check_grasp([0.0, np.nan, 0.0], [0.0, 0.0, 0.0, 1.0])


def test_the_material_gives_mass_and_friction_and_a_flat_mesh_is_refused() -> None:
    box = _box(0.05, 0.05, 0.10)  # 2.5e-4 m^3
    glass = sim_object("b", box, "glass")
    assert glass.mass_kg == pytest.approx(MATERIALS["glass"].density_kg_m3 * 2.5e-4)
    assert glass.friction == MATERIALS["glass"].friction
    assert sim_object("b", box, "unobtainium").friction == DEFAULT_MATERIAL.friction
    light = sim_object("b", _box(0.01, 0.01, 0.01), "fabric")
    assert light.mass_kg == ObjectPhysics().min_mass_kg
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], faces=[[0, 1, 2], [1, 3, 2]])
    with pytest.raises(DatasetError, match="volume"):
        sim_object("flat", flat, "glass")
    with pytest.raises(InputError):
        ObjectPhysics(min_mass_kg=2.0, max_mass_kg=1.0)


def _cup() -> trimesh.Trimesh:
    """An open tube 8 cm across and 10 cm high (its rim's vertices only at the top and bottom)."""
    outer = trimesh.creation.annulus(r_min=0.036, r_max=0.04, height=0.10)
    outer.apply_translation((0.0, 0.0, 0.05))
    return outer


def test_points_over_the_rim_are_in_the_opening_and_beside_the_wall_are_not() -> None:
    cup = sim_object("cup", _cup(), "smooth")
    points = np.array([[0.0, 0.0, 0.09], [0.0, 0.0, 0.12], [0.06, 0.0, 0.09], [0.0, 0.0, 0.03]])
    assert in_opening(points, cup).tolist() == [True, True, False, False]
    side = np.array([[0.05, 0.0, 0.05], [-0.05, 0.0, 0.05]])
    assert check_part(("to_contain",), cup, side, 3.0).free is True
    inside = check_part(("to_contain", "to_hand_over"), cup, np.vstack([side, [[0.01, 0.0, 0.095]]]), 20.0)
    assert (inside.part, inside.free, inside.upright) == ("opening", False, False)


def test_the_part_each_affordance_needs() -> None:
    bar = sim_object("bar", _box(0.20, 0.03, 0.04), "plastic")  # 20 cm long along x
    end = np.array([[0.08, 0.02, 0.02], [0.09, -0.02, 0.02]])
    middle = np.array([[-0.05, 0.02, 0.02], [0.05, -0.02, 0.02]])
    assert check_part(("to_hand_over",), bar, end, 0.0).free is True
    assert check_part(("to_hand_over",), bar, middle, 0.0).free is False
    top = np.array([[0.0, 0.0, 0.039]])
    assert check_part(("to_eat",), bar, top, 0.0).free is False
    assert check_part(("to_squeeze",), bar, end - [0, 0, 0.015], 0.0).free is True
    unchecked = check_part(("to_wear",), bar, end, 0.0)
    assert unchecked.part is None and unchecked.free is None
    assert check_part(("to_contain",), bar, None, None).free is None
    with pytest.raises(InputError):
        CheckOptions(top_band=1.5)

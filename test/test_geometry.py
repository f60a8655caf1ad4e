"""Geometry as data (model/geometry.py): the shipped mechanism files load, `orthoglide` is
bit for bit Orthoglide.nominal(), the linear Delta runs on the Orthoglide's code, and a file
with a missing or non-physical value is refused with one line naming the field."""
import copy
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from orthocal_ros.errors import InvalidInputError
from orthocal_ros.estimate.identify import IdentificationProblem, solve
from orthocal_ros.model import Delta, Orthoglide, load_mechanism, rank
from orthocal_ros.model.geometry import MECHANISM_DIR, SHIPPED, mechanism_from_dict
from orthocal_ros.model.hexapod import Hexapod
from orthocal_ros.model.workspace import box_poses, cube_grid
from orthocal_ros.model.scaling import extremal_scaling


def shipped(name):
    return yaml.safe_load((MECHANISM_DIR / f"{name}.yaml").read_text())


def test_orthoglide_file_is_the_nominal_model_bit_for_bit():
    a, b = Orthoglide.nominal(), load_mechanism()
    for f in ("params", "camera_centre", "R_bc", "home_base"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert (a.workspace_box, a.reach, a.chain_names) == (b.workspace_box, b.reach, b.chain_names)
    assert (b.actuator_range, b.max_leg_angle) == (None, None)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_files_load_by_name_and_path(name):
    m = load_mechanism(name)
    m2 = load_mechanism(MECHANISM_DIR / f"{name}.yaml")
    np.testing.assert_array_equal(m.params, m2.params)
    assert isinstance(m, {"delta": Delta, "hexapod": Hexapod}.get(name, Orthoglide))
    assert np.all(m.reachable(m.base_to_camera(box_poses(m, 5))))
    # each file opens with where its nominal geometry comes from (a paper, a firmware, a
    # machine simulator's configuration)
    header = (MECHANISM_DIR / f"{name}.yaml").read_text().split("\nfamily:")[0]
    assert header.startswith("#"), header
    assert re.search(r"the paper.s|firmware|simulator", header, re.I), header


def test_setup_ships_the_mechanism_files():
    setup = (Path(__file__).resolve().parents[1] / "setup.py").read_text()
    assert '"data/mechanisms/*.yaml"' in setup


def test_linear_delta_on_the_orthoglide_code():
    """Parallel actuators: rank 6 per chain on its box, base frame and identification work."""
    m = load_mechanism("linear_delta")
    X = m.base_to_camera(cube_grid(5, *m.workspace_box))
    s = extremal_scaling(m, X)
    assert rank.deficient_chains(rank.scaled_rows(m.jacobians(X)[1], s)) == []
    c, R = m.base_frame(m)
    np.testing.assert_allclose(c, m.camera_centre, atol=1e-12)
    np.testing.assert_allclose(R, m.R_bc, atol=1e-12)
    rng = np.random.default_rng(1)
    sig = np.array([1e-3] * 4 + [1e-2] * 2)
    truth = m.with_params(m.params + rng.standard_normal((3, 6)) * sig)
    Xs = X[rng.choice(len(X), 30, replace=False)]
    res = solve(IdentificationProblem(m, Xs, truth.inverse(Xs), scaling=s))
    assert res.success and np.max(np.abs((res.params - truth.params) * s)) < 1e-9


def _broken(name, path, value):
    doc = copy.deepcopy(shipped(name))
    node = doc
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return doc


BAD = [  # (file, field, value, the field the one-line message must name)
    ("delta", "geometry.arm_length", KeyError, "geometry.arm_length"),
    ("delta", "workspace.box", KeyError, "workspace.box"),
    ("orthoglide", "camera.centre", KeyError, "camera.centre"),
    ("linear_delta", "joints.names", KeyError, "joints.names"),
    ("delta", "family", KeyError, "family"),
    ("delta", "geometry.forearm_length", -0.305, "geometry.forearm_length"),
    ("orthoglide", "geometry.leg_length", 0.0, "geometry.leg_length"),
    ("delta", "workspace.box", [0.06, -0.06], "workspace.box"),
    ("delta", "workspace.home", [0.0, 0.0, 0.5], "workspace.home"),            # unreachable
    ("linear_delta", "workspace.home", [0.0, 0.0, "a"], "workspace.home"),
    ("delta", "joints.actuator_range", [10.0, -10.0], "joints.actuator_range"),
    ("delta", "joints.max_skew_deg", -5.0, "joints.max_skew_deg"),
    ("delta", "family", "gantry", "family"),
    ("delta", "workspace.box", [-0.12, 0.12], "workspace.box"),     # beyond the joint limits
    ("orthoglide", "workspace.box", [-0.30, 0.20], "workspace.box"),   # beyond the legs' reach
]


@pytest.mark.parametrize("name,path,value,field", BAD)
def test_bad_files_are_refused_with_one_line_naming_the_field(name, path, value, field):
    with pytest.raises(InvalidInputError) as info:
        mechanism_from_dict(_broken(name, path, value), "bad.yaml")
    msg = str(info.value)
    assert f"'{field}'" in msg and "\n" not in msg and msg.startswith("mechanism file bad.yaml")


def test_a_singular_workspace_is_refused():
    """The Orthoglide's box grown to [-0.20, 0.10]: every checked point reachable, but near
    (-0.2, -0.2, -0.125) dq/dX is nearly singular (a parallel singularity)."""
    with pytest.raises(InvalidInputError, match="'workspace.box' reaches a parallel singularity"):
        mechanism_from_dict(_broken("orthoglide", "workspace.box", [-0.20, 0.10]), "bad.yaml")


def test_unknown_name_is_refused():
    with pytest.raises(InvalidInputError, match="neither a shipped name"):
        load_mechanism("no_such_robot")

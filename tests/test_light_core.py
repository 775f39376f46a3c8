"""The light core: safefilters imports and filters without torch or cvxpy, quickly; the numpy SSA index agrees with
the torch one; ArmParams refuses bad fields; the package ships its type marker and names."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import safefilters
from safefilters.arm import ArmParams
from safefilters.geometry import segment_distance
from safefilters.ssa import SSAConfig, SSAFilter
from safefilters.ssa_index import CapsulePairIndex

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("phi", "lf", "lg", "distance", "distance_dot", "s", "t")

# Run in a fresh interpreter: BLOCK (a set of top-level module names) is made unimportable first.
BLOCKER = r"""
import json, sys, time
BLOCK = {block!r}


class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked by the test)", name=name)
        return None


sys.meta_path.insert(0, Blocker())
"""
# then import safefilters, build and run the SSA, the box filter and the value filter, print what was seen as JSON
SCRIPT = (
    BLOCKER
    + r"""
t0 = time.perf_counter()
import safefilters
import_s = time.perf_counter() - t0
import numpy as np
from safefilters import ActuatorBoxFilter, ArmParams, SSAConfig, SSAFilter, ValueThresholdFilter
from safefilters import *  # every exported name resolves (and none loads torch: checked below)

states = np.array({states!r})
robot, obstacle = ArmParams(), ArmParams(base=(0.6, 0.0), base_angle=3.141592653589793, torque_limit=(10.0, 10.0))
ssa = SSAFilter(robot, obstacle, SSAConfig())
nominal = np.tile([[15.0, -12.0]], (len(states), 1))
u_ssa, rep = ssa.filter(states, nominal)
terms = ssa.index.evaluate(states[:, :4], states[:, 4:])
box = ActuatorBoxFilter(np.array([-1.0, -2.0]), np.array([1.0, 2.0]))
u_box, rep_box = box.filter(states, np.array(json.loads({box_nominal!r})))
value = ValueThresholdFilter(lambda s, u: s[:, 0] - 0.5, lambda s: np.zeros((len(s), 2)), [-3.0, -3.0], [3.0, 3.0])
u_val, rep_val = value.filter(states, np.tile([[2.0, -4.0]], (len(states), 1)))
loaded = {{m: m in sys.modules for m in ("torch", "cvxpy")}}  # before the cvxpy twin, which imports cvxpy
try:
    ssa.cvxpy_problem(states[0], nominal[0])
    cvxpy_error = None
except ImportError as err:
    cvxpy_error = str(err)
print(json.dumps(dict(
    import_s=import_s, **loaded, backend=ssa.index.backend,
    u_ssa=u_ssa.tolist(), status=rep.solver_status.tolist(), phi=terms.phi.tolist(), lf=terms.lf.tolist(),
    lg=terms.lg.tolist(), u_box=u_box.tolist(), box_status=rep_box.solver_status.tolist(), u_val=u_val.tolist(),
    val_fallback=rep_val.fallback_used.tolist(), cvxpy_error=cvxpy_error,
)))
"""
)
# import each of `modules` and print {module: its ImportError or None}
IMPORT_ALL = (
    BLOCKER
    + r"""
import importlib
errors = {{}}
for name in {modules!r}:
    try:
        importlib.import_module(name)
        errors[name] = None
    except ImportError as err:
        errors[name] = str(err)
print(json.dumps(dict(errors=errors, torch="torch" in sys.modules, cvxpy="cvxpy" in sys.modules)))
"""
)
TORCH_MODULES = {"safefilters.arm_torch"}  # the only modules of the package that need torch

ROBOT = ArmParams()
OBSTACLE = ArmParams(base=(0.6, 0.0), base_angle=math.pi, torque_limit=(10.0, 10.0))
# the two arms reaching toward each other at speed (the SSA must act), at rest far apart, and in between
STATES = [
    [0.3, 0.2, 1.5, 1.0, -0.3, -0.2, 1.0, 0.5],
    [1.2, 0.4, 0.0, 0.0, -1.2, -0.4, 0.0, 0.0],
    [0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 2.0, 0.0],
    [0.6, -0.5, -1.0, 2.0, 0.4, 0.3, 0.5, -1.5],
]
BOX_NOMINAL = [[0.5, 0.5], [3.0, -5.0], [float("nan"), 1.0], [-1.0, 2.0]]


def run_python(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_light(block: tuple[str, ...]) -> dict:
    return run_python(SCRIPT.format(block=set(block), states=STATES, box_nominal=json.dumps(BOX_NOMINAL)))


@pytest.fixture(scope="module")
def blocked() -> dict:
    return run_light(("torch", "cvxpy"))


def test_filters_run_with_torch_and_cvxpy_unimportable(blocked):
    assert not blocked["torch"] and not blocked["cvxpy"] and blocked["backend"] == "numpy"
    # the box filter: np.clip, and the box centre in place of a NaN (a fallback)
    np.testing.assert_array_equal(blocked["u_box"], [[0.5, 0.5], [1.0, -2.0], [0.0, 1.0], [-1.0, 2.0]])
    assert blocked["box_status"] == ["passthrough", "clipped", "fallback", "passthrough"]
    # the value filter: Q = q1 - 0.5 > 0 (unsafe) in rows 1 and 3 -> the fallback (0, 0); else the nominal clipped
    np.testing.assert_array_equal(blocked["u_val"], [[2.0, -3.0], [0.0, 0.0], [2.0, -3.0], [0.0, 0.0]])
    assert blocked["val_fallback"] == [False, True, False, True]
    # the cvxpy twin says how to get cvxpy
    assert "pip install 'slide-safefilters[cvxpy]'" in blocked["cvxpy_error"]


def test_light_ssa_matches_the_torch_index_and_meets_its_constraints(blocked):
    """The subprocess's numpy index against the torch evaluation here; its actions against the torch terms:
    in the box, and φ̇ <= −η on every active pair wherever the QP was solved (not relaxed)."""
    x = np.array(STATES)
    ref = CapsulePairIndex(ROBOT, OBSTACLE, 0.05, 0.05, backend="torch").evaluate(x[:, :4], x[:, 4:])
    for name in ("phi", "lf", "lg"):
        np.testing.assert_allclose(blocked[name], getattr(ref, name), rtol=1e-12, atol=1e-12)
    u = np.array(blocked["u_ssa"])
    assert np.all(np.abs(u) <= np.array(ROBOT.torque_limit))
    active = ref.phi >= 0
    assert active[0].any() and not active[1].any()  # the fixture: row 0 approaches, row 1 rests far apart
    solved = np.array(blocked["status"]) == "solved"
    assert solved[0]
    slack = ref.phi_dot(u) - (-0.1)  # SSAConfig().eta = 0.1
    assert np.all(slack[solved][active[solved]] <= 1e-9)
    assert blocked["status"][1] == "passthrough"  # every φ < 0 and (15, -12) inside the ±20 box: kept
    np.testing.assert_array_equal(u[1], [15.0, -12.0])


def test_import_does_not_load_torch_or_cvxpy_even_when_installed():
    seen = run_light(())
    assert not seen["torch"] and not seen["cvxpy"] and seen["backend"] == "numpy"
    assert seen["cvxpy_error"] is None  # the twin imports cvxpy when asked for


def test_every_module_but_the_torch_ones_imports_without_torch_and_cvxpy():
    files = sorted((ROOT / "safefilters").rglob("*.py"))
    modules = [".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__") for f in files]
    assert TORCH_MODULES <= set(modules) and "safefilters.ssa" in modules and "safefilters.systems" in modules
    seen = run_python(IMPORT_ALL.format(block={"torch", "cvxpy"}, modules=modules))
    failed = {m: e for m, e in seen["errors"].items() if e is not None}
    assert set(failed) == TORCH_MODULES, failed
    assert all("torch" in e for e in failed.values())  # the control: they fail for want of torch
    assert not seen["cvxpy"]


def test_import_is_fast(blocked):
    print(f"import safefilters: {blocked['import_s']:.3f} s")
    assert blocked["import_s"] < 2.0  # generous against a loaded machine; about 0.1 s more than numpy's own import


# --- the numpy index and geometry against torch -------------------------------------------------------------------


def random_states(n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.uniform(-np.pi, np.pi, (n, 4))
    qd = rng.normal(0, 2.0, (n, 4))
    return np.concatenate([q[:, :2], qd[:, :2], q[:, 2:], qd[:, 2:]], 1)


def degenerate_states() -> np.ndarray:
    """Collinear, overlapping, parallel and folded links, at rest and moving: the segment distance's corner cases."""
    rows = [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # both arms stretched along one line, overlapping
        [0.0, 0.0, 1.0, -1.0, 0.0, 0.0, -1.0, 1.0],
        [np.pi / 2, 0.0, 0.5, 0.0, -np.pi / 2, 0.0, 0.5, 0.0],  # parallel links side by side
        [0.3, np.pi, 0.0, 1.0, 0.2, np.pi, 1.0, 0.0],  # folded arms
        [0.0, 0.0, 0.0, 0.0, np.pi, 0.0, 0.0, 0.0],  # collinear again, the obstacle pointing away
    ]
    return np.array(rows)


@pytest.mark.parametrize("witness_motion", [True, False])
@pytest.mark.parametrize("obstacle", [OBSTACLE, ArmParams(base=(0.3, 0.2), link_lengths=(0.3, 0.45), link_radius=0.05)])
def test_numpy_index_agrees_with_torch_to_1e_12(witness_motion, obstacle):
    """To 1e-12 wherever the links' centre lines are at least 1 mm apart (already deep in collision: the capsules'
    radii are 4-5 cm). Where the centre lines cross, d is held at `min_distance` (1e-6) in the 1/d of d̈, which
    magnifies the last bits of |v|² − ḋ² by 1e6: there L_f φ agrees to 1e-8."""
    x = np.concatenate([random_states(3000, np.random.default_rng(7)), degenerate_states()])
    kw = dict(d_min=0.05, k=0.1, witness_motion=witness_motion)
    a = CapsulePairIndex(ROBOT, obstacle, backend="numpy", **kw).evaluate(x[:, :4], x[:, 4:])
    b = CapsulePairIndex(ROBOT, obstacle, backend="torch", **kw).evaluate(x[:, :4], x[:, 4:])
    apart = b.distance >= 1e-3
    assert apart.mean() > 0.9 and (~apart).any()  # both regimes are exercised
    for name in FIELDS:
        u, v = getattr(a, name), getattr(b, name)
        assert u.shape == v.shape and u.dtype == np.float64
        np.testing.assert_allclose(u[apart], v[apart], rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(u[~apart], v[~apart], rtol=1e-12, atol=1e-8 if name == "lf" else 1e-12, err_msg=name)


def test_numpy_ssa_on_extreme_states_acts_as_the_torch_one_finite_and_in_the_box():
    """Speeds of 1e150-1e200 (the index overflows: the emergency action), coincident and folded links: the SSA on
    the numpy index gives the torch index's statuses and actions, finite and in the box, with no stray warning."""
    rng = np.random.default_rng(11)
    x = np.concatenate([random_states(300, rng), degenerate_states()])
    x[::3, 2:4] *= 1e150
    x[1::3, 6:8] *= 1e200
    x[2::5] *= 1e5
    nominal = rng.uniform(-40, 40, (len(x), 2))
    runs = {}
    for backend in ("numpy", "torch"):
        f = SSAFilter(ROBOT, OBSTACLE, SSAConfig())
        f.index.backend = backend
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            runs[backend] = f.filter(x, nominal)
    (u, rep), (u_ref, rep_ref) = runs["numpy"], runs["torch"]
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= np.array(ROBOT.torque_limit))
    np.testing.assert_array_equal(rep.solver_status, rep_ref.solver_status)
    assert {"failed", "relaxed", "solved", "passthrough", "clipped"} <= set(rep.solver_status)  # every branch met
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-9)


def test_index_backend_is_explicit_never_read_from_what_is_imported():
    # torch is imported in this process, yet the default stays numpy: only a config or argument picks torch
    assert "torch" in sys.modules and CapsulePairIndex(ROBOT, OBSTACLE, 0.05, 0.05).backend == "numpy"
    assert SSAFilter(ROBOT, OBSTACLE).index.backend == "numpy"
    assert SSAFilter(ROBOT, OBSTACLE, SSAConfig(index_backend="torch")).index.backend == "torch"
    with pytest.raises(ValueError, match="backend must be one of numpy, torch, got 'jax'"):
        CapsulePairIndex(ROBOT, OBSTACLE, 0.05, 0.05, backend="jax")
    with pytest.raises(ValueError, match="index_backend must be one of numpy, torch, got 'auto'"):
        SSAConfig(index_backend="auto")


def test_numpy_segment_distance_against_closed_forms_and_torch():
    # closed forms: crossing segments touch; parallel ones at offset 0.5 are 0.5 apart; a point 1 from a segment's end
    p0 = np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    p1 = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    q0 = np.array([[0.0, -1.0], [0.0, 0.5], [2.0, 0.0]])
    q1 = np.array([[0.0, 1.0], [1.0, 0.5], [3.0, 0.0]])
    r = segment_distance(p0, p1, q0, q1)
    assert isinstance(r.distance, np.ndarray)
    np.testing.assert_allclose(r.distance, [0.0, 0.5, 2.0], atol=1e-15)
    np.testing.assert_allclose(r.normal[1], [0.0, -1.0], atol=1e-15)  # from Q's witness point to P's
    rng = np.random.default_rng(3)
    for dim in (2, 3):
        segs = [rng.uniform(-1, 1, (500, dim)) for _ in range(4)]
        segs[1][0] = segs[0][0]  # a point segment
        segs[2][1], segs[3][1] = segs[0][1] + 0.1, segs[1][1] + 0.1  # parallel
        a, b = segment_distance(*segs), segment_distance(*(torch.from_numpy(s) for s in segs))
        for name in ("distance", "s", "t", "point_p", "point_q", "normal"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name).numpy(), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="dimension 2 or 3"):
        segment_distance(*(np.zeros((2, 4)),) * 4)


# --- ArmParams validation ------------------------------------------------------------------------------------------

BAD_ARMS = [
    (dict(link_lengths=(float("nan"), 0.35)), "link_lengths[0]"),
    (dict(link_lengths=(0.35, 0.0)), "link_lengths[1]"),
    (dict(link_lengths=(0.35,)), "link_lengths"),
    (dict(link_masses=(-1.0, 5.0)), "link_masses[0]"),
    (dict(link_masses=(5.0, float("inf"))), "link_masses[1]"),
    (dict(link_radius=0.0), "link_radius"),
    (dict(link_radius=float("nan")), "link_radius"),
    (dict(torque_limit=(20.0, 0.0)), "torque_limit[1]"),
    (dict(torque_limit=20.0), "torque_limit"),
    (dict(max_joint_speed=(1.0, -1.0)), "max_joint_speed[1]"),
    (dict(max_joint_speed=(1.0, 1.0, 1.0)), "max_joint_speed"),
    (dict(joint_friction=(-0.1, 0.0)), "joint_friction[0]"),
    (dict(base=(0.0, float("nan"))), "base[1]"),
    (dict(base=(0.0,)), "base"),
    (dict(base_angle=float("inf")), "base_angle"),
    (dict(base_angle="0"), "base_angle"),
    (dict(link_lengths="ab"), "link_lengths"),
]


@pytest.mark.parametrize("kwargs, field", BAD_ARMS)
def test_arm_params_reject_bad_fields_naming_them(kwargs, field):
    with pytest.raises(ValueError) as err:
        ArmParams(**kwargs)
    assert f"ArmParams.{field} " in str(err.value)


def test_arm_params_accept_the_edges_of_their_ranges():
    ArmParams(joint_friction=(0.0, 0.0), max_joint_speed=None, base=(-1.0, 2.0), base_angle=-np.pi)
    ArmParams(link_lengths=[0.3, 0.4], torque_limit=np.array([1e6, 1e6]), max_joint_speed=(1e-3, 5))


# --- the package ------------------------------------------------------------------------------------------------


def test_package_names_version_and_type_marker():
    assert isinstance(safefilters.__version__, str) and safefilters.__version__
    for name in safefilters.__all__:
        assert getattr(safefilters, name) is not None, name
    from safefilters import systems

    assert set(systems.__all__) <= set(safefilters.__all__)  # every system is exported from the package
    with pytest.raises(AttributeError, match="no attribute"):
        safefilters.TorchArm  # noqa: B018 (torch-backed names stay in their modules)
    assert (ROOT / "safefilters" / "py.typed").is_file()
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "py.typed" in config["tool"]["setuptools"]["package-data"]["safefilters"]
    deps = config["project"]["dependencies"]
    extras = config["project"]["optional-dependencies"]
    assert not any(d.startswith("cvxpy") for d in deps)
    assert any(d.startswith("cvxpy") for d in extras["cvxpy"]) and any(d.startswith("cvxpy") for d in extras["test"])

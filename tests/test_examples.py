"""The scripts in examples/ run as a user runs them (a subprocess) and print what they claim.

Each script runs once per session (module fixtures); the tests parse its printed numbers.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(name):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]), MPLBACKEND="Agg")
    res = subprocess.run([sys.executable, str(ROOT / "examples" / name)], capture_output=True,
                         text=True, timeout=600, cwd=ROOT, env=env)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    return res.stdout


def _number(pattern, text):
    m = re.search(pattern, text)
    assert m is not None, f"no line matching {pattern!r} in:\n{text}"
    return [float(g) for g in m.groups()]


@pytest.fixture(scope="module")
def car():
    return _run("car_lane_change.py")


@pytest.fixture(scope="module")
def carts():
    return _run("spring_carts.py")


def test_car_changes_lane_without_fallback(car):
    assert _number(r"fallbacks: (\d+) of (\d+) updates", car) == [0, 12]
    y, theta = _number(r"final y = (\S+) m, theta = (\S+) rad", car)
    # 6 s after the start the car is in the new lane (3.5 m) and straight: measured to 1e-4
    assert y == pytest.approx(3.5, abs=0.01) and abs(theta) < 1e-3


def test_car_steering_bound_at_timepts_and_reported_between_per_input(car):
    (at_timepts,) = _number(r"max \|delta\| at the collocation timepts of every plan: (\S+)",
                            car)
    # collocation enforces |δ| <= 0.1 at the timepts (IPOPT's tolerance 1e-8); the bound is
    # active (the lane change is steering-limited)
    assert 0.1 - 1e-3 < at_timepts <= 0.1 + 1e-6
    v_max, v_out = _number(r"v: max \|u\| on the closed loop's 0.01 s grid (\S+), beyond its "
                           r"bound by (\S+)", car)
    d_max, d_out = _number(r"delta: max \|u\| on the closed loop's 0.01 s grid (\S+), beyond "
                           r"its bound by (\S+)", car)
    assert 5.0 <= v_max <= 15.0 and v_out == 0.0
    # between the timepts the spline's steering overshoots (measured 0.1016), within the
    # runner's 2 % inter-sample tolerance; the report is per input (v's is separate)
    assert 0.1 < d_max < 0.102
    assert d_out == pytest.approx(d_max - 0.1, abs=1e-4)


def test_spring_carts_distributed_on_a_process_pool(carts):
    assert _number(r"fallbacks: (\d+)", carts) == [0]
    (norm,) = _number(r"final state norm: (\S+)", carts)
    assert norm < 0.05          # from 1.37 at t = 0; measured 1.07e-2 at t = 5 s
    (cost,) = _number(r"closed-loop cost: (\S+)", carts)
    # regression: 1.541721798755 measured in-process and on fork and spawn pools alike (to 12
    # digits); IPOPT's tolerance 1e-8 and the integrator's rtol 1e-8 reproduce it far better
    # than the 1e-3 asked here, which leaves room for another BLAS or code generator
    assert cost == pytest.approx(1.5417, rel=1e-3)


@pytest.fixture(scope="module")
def control_user():
    pytest.importorskip("control")
    return _run("python_control_lane_change.py")


def test_python_control_user_lane_change(control_user):
    ok, cost, _ = _number(r"point_to_point: success (\w+), cost (\S+), (\d+) iterations",
                          control_user.replace("True", "1").replace("False", "0"))
    assert ok == 1
    # python-control's own SLSQP reaches 1.26113131 on this problem (tests/interop); IPOPT's
    # tol 1e-8 reproduces ntgpy's 1.26113121 to far better than the 1e-6 asked here
    assert cost == pytest.approx(1.26113121, rel=1e-6)
    (d_max,) = _number(r"max \|delta\| at the interior timepts (\S+)", control_user)
    assert d_max <= 0.1 + 1e-6                       # the steering bound, active
    ok4, cost4 = _number(r"solve_flat_ocp: success (\w+), cost (\S+),",
                         control_user.replace("True", "1").replace("False", "0"))
    assert ok4 == 1 and cost4 == pytest.approx(0.01929855, rel=1e-5)
    assert "coefficients per output (6, 8)" in control_user      # degrees 4 and 6
    y, theta = _number(r"final y (\S+) m, theta (\S+) rad", control_user)
    assert y == pytest.approx(2.0, abs=1e-3) and abs(theta) < 1e-3

"""paper/coupling_study.py: the κ × δ study on a reduced grid, and its marking of unstable points.

The reduced grid (κ ∈ {1, 3, 30}, δ = 0.3 s, 1.5 s simulated, 2 worker processes) runs end to
end in about 30 s on the project's 2-core machine (κ = 30 is marked, not run). κ = 3 rather
than 10 keeps it there: at κ = 10 the centralized solves alone take ~3 s per update.
"""

import importlib.util
import json
import math
import os
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def study():
    path = ROOT / "paper" / "coupling_study.py"
    spec = importlib.util.spec_from_file_location("paper_coupling_study", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["paper_coupling_study"] = module   # worker processes look it up by name
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def reduced(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("coupling_study")
    old = os.environ.get("NTGPY_FIGURES")
    os.environ["NTGPY_FIGURES"] = str(out)
    try:
        data = study.main(["--kappa", "1", "3", "30", "--delta", "0.3", "--t-final", "1.5",
                           "--workers", "2"])
    finally:
        if old is None:
            del os.environ["NTGPY_FIGURES"]
        else:
            os.environ["NTGPY_FIGURES"] = old
    return out, data


def test_reduced_grid_writes_valid_json_and_png(reduced):
    out, data = reduced
    on_disk = json.loads((out / "coupling_study.json").read_text())
    assert on_disk["kappa"] == [1.0, 3.0, 30.0] and on_disk["delta_s"] == [0.3]
    assert on_disk["t_final_s"] == 1.5
    assert len(on_disk["points"]) == 3
    assert on_disk["timing"]["workers"] == 2 and on_disk["timing"]["n_points_run"] == 2
    assert (out / "coupling_study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for p in on_disk["points"]:
        assert {"kappa", "delta", "theory", "status", "marked_unstable"} <= set(p)
    # the returned dict is what was written (up to JSON cleaning)
    assert on_disk["findings"][0]["cost_gap"] == pytest.approx(data["findings"][0]["cost_gap"])


def test_from_json_rearranges_without_simulating(study, reduced, tmp_path, monkeypatch):
    out, data = reduced
    monkeypatch.setenv("NTGPY_FIGURES", str(tmp_path))
    monkeypatch.setattr(study, "simulate_point", None)      # would raise if called
    again = study.main(["--from-json", str(out / "coupling_study.json")])
    assert [p["status"] for p in again["points"]] == [p["status"] for p in data["points"]]
    assert again["timing"]["wall_s"] == pytest.approx(data["timing"]["wall_s"])
    assert (tmp_path / "coupling_study.png").is_file()
    (tmp_path / "coupling_study.png").unlink()
    study.main(["--replot"])
    assert (tmp_path / "coupling_study.png").read_bytes()[:4] == b"\x89PNG"


def test_reduced_grid_runs_both_controllers(reduced):
    _, data = reduced
    by = {p["kappa"]: p for p in data["points"]}
    for k in (1.0, 3.0):
        p = by[k]
        assert p["status"] == "ran", p.get("error")
        assert p["n_updates"] == 5                      # ceil(1.5 / 0.3)
        assert p["distributed"]["n_agent_solves"] == 3 * (5 - 1)
        assert math.isfinite(p["cost_C"]) and p["cost_C"] > 0
        assert p["cost_gap"] == pytest.approx((p["cost_D"] - p["cost_C"]) / p["cost_C"])
        assert len(p["max_abs_theta_D_minus_C"]) == 3
        assert p["failed"] == bool(p["centralized"]["n_fallbacks"]
                                   or p["distributed"]["n_fallbacks"])


def test_kappa_1_gap_is_small(reduced):
    # Fig. 3's run (δ = 0.15 s, 10 s) has a gap of 0.05 % and max |θ_D − θ_C| = 0.005 rad;
    # over 1.5 s at δ = 0.3 s the measured gap is 0.08 %, 0.008 rad. Tolerances 1 % and
    # 0.03 rad: an order of magnitude above, far below what a broken loop gives (tens of %).
    _, data = reduced
    p = next(p for p in data["points"] if p["kappa"] == 1.0)
    assert abs(p["cost_gap"]) < 0.01
    assert p["max_abs_theta_D_minus_C_all"] < 0.03
    assert p["distributed"]["n_fallbacks"] == 0 and p["centralized"]["n_fallbacks"] == 0


def test_unstable_point_marked_not_run(reduced):
    _, data = reduced
    p = next(p for p in data["points"] if p["kappa"] == 30.0)
    assert p["marked_unstable"] is True
    assert p["status"].startswith("not run")
    assert "cost_gap" not in p and "wall_s" not in p
    assert p["theory"]["assumption2"]["max_real_eig_Ac"] > 0
    assert data["findings"][2]["deltas_run"] == []


def test_marking_boundary(study):
    # A_c = A − BK loses stability between κ = 24 and 25: the antisymmetric knee mode
    # (θ2 = −θ3) has damping 0.01 + 0.1 κ − 5 (A_d2) + 0.1 κ (A_23), eigenvalues with real
    # part (0.2 κ − 4.99)/2, i.e. 0.005 at κ = 25
    assert study.theory_point(24.0, 0.15)["terminal_gains_stabilise"] is True
    t25 = study.theory_point(25.0, 0.15)
    assert t25["terminal_gains_stabilise"] is False
    assert t25["assumption2"]["max_real_eig_Ac"] == pytest.approx(0.005, abs=1e-9)
    # beyond κ ≈ 50 even A_d2 is unstable: no P_i, no problems to build
    t100 = study.theory_point(100.0, 0.15)
    assert t100["assumption3"] is None and "A_d not Hurwitz" in t100["note"]
    p = study.run_point(100.0, 0.15, 10.0)      # returns at once, simulates nothing
    assert p["marked_unstable"] and "n_updates" not in p


def test_theory_at_the_paper_point(study):
    t = study.theory_point(1.0, 0.15)
    assert t["assumption2"]["holds"] and t["assumption3"]["holds"]
    c = t["conditions_paper_design"]
    assert c["delta_scaled"] == pytest.approx(0.025)
    # erratum 5: 0.025 lies 0.3 % below the lower bound 0.025076 of (11)
    assert c["cond11_lower"] == pytest.approx(0.025076, abs=1e-6)
    assert not c["cond11_lower_holds"] and not t["conditions_hold_paper_design"]
    lo, hi = c["cond11_delta_window_s"]
    assert lo == pytest.approx(6 * 0.025076, abs=1e-5) and hi == pytest.approx(0.16349, abs=1e-4)
    # inside the window the paper's design satisfies (11)-(13)
    assert study.theory_point(1.0, 0.16)["conditions_hold_paper_design"] is True
    # a slightly larger q does it at δ = 0.15 s
    des = t["certifying_design"]
    assert des is not None and des["q"] > 90
    assert t["conditions_hold_consistent_scaling"] is False


def test_certifying_design_is_valid_and_absent_beyond_kappa_1(study):
    from ntgpy import theory

    for kappa, delta in ((1.0, 0.15), (1.0, 0.0375), (1.0, 0.3)):
        t = study.theory_point(kappa, delta)
        des = t["certifying_design"]
        assert des is not None
        c = t["conditions_paper_design"]
        ds = c["delta_scaled"]
        c11 = theory.condition11(c["decay_rate"], c["c"], c["gamma_K"], des["q"], des["r"], ds, 3)
        assert c11.holds
        assert theory.condition12(c["beta"], c["gamma_K"], 1.0, ds, des["r"]).holds
        assert theory.condition13(1.0, ds, des["q"]).holds
    # (11) is infeasible for every (q, r) once β doubles: the ratio of its bounds does not
    # depend on q, and c grows with κ
    for delta in (0.6, 0.15, 0.0375):
        assert study.theory_point(2.0, delta)["certifying_design"] is None
    # (13) needs T >= 8 δ: δ = 0.8 s (δ_scaled = 0.133) is never certified
    assert study.certifying_design((0.88, 0.19, 0.68, 0.025), 0.8 / 6) is None


def test_findings_and_cli(study):
    pts = [{"kappa": 1.0, "delta": d, "status": "ran", "cost_gap": g,
            "max_abs_theta_D_minus_C_all": 0.0, "failed": False,
            "distributed": {"n_fallbacks": 0, "n_agent_solves": 3},
            "theory": {"terminal_gains_stabilise": True}}
           for d, g in ((0.3, 0.02), (0.15, 0.01), (0.075, 0.005))]
    row = study.findings(pts, [1.0], [0.3, 0.15, 0.075])[0]
    assert row["deltas_run"] == [0.3, 0.15, 0.075]
    assert row["gap_decreases_as_delta_shrinks"] and row["gap_smaller_at_smallest_delta"]
    a = study.parse_args([])
    assert a.kappa == [1.0, 3.0, 5.0, 10.0, 30.0, 100.0] and a.t_final == 10.0 and a.workers == 2
    assert np.allclose(a.delta, [0.6, 0.3, 0.15, 0.075, 0.0375])
    for bad in (["--workers", "0"], ["--delta", "7"], ["--t-final", "0"]):
        with pytest.raises(SystemExit):
            study.parse_args(bad)

"""paper/coupling_study.py: the κ × δ study on a reduced grid, its marking of unstable points,
and the cross-only coupling mode (``ChainSetup(cross_coupling_only=True)``).

The reduced grid (scaled κ ∈ {1, 3, 30}, cross-only κ ∈ {1, 3}, δ = 0.3 s, 1.5 s simulated,
2 worker processes) runs end to end in about 30 s on the project's 2-core machine (κ = 30 is
marked, not run). κ = 3 rather than 10 keeps it there: at κ = 10 the centralized solves alone
take ~3 s per update.
"""

import importlib.util
import json
import math
import os
import pathlib
import sys

import numpy as np
import pytest
import sympy as sp

from ntgpy.models import oscillator_chain as oc

from ntgpy.models import chain_systems as cs

from ntgpy.models import chain_linear as cl
from ntgpy.models import walking_robot as wr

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
        data = study.main(["--kappa", "1", "3", "30", "--cross-kappa", "1", "3", "--delta",
                           "0.3", "--t-final", "1.5", "--workers", "2"])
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
    cross = on_disk["cross_coupling_only"]
    assert cross["kappa"] == [1.0, 3.0] and cross["delta_s"] == [0.3]
    assert [p["mode"] for p in cross["points"]] == ["cross_only"] * 2
    assert {p["mode"] for p in on_disk["points"]} == {"scaled"}
    assert on_disk["timing"]["workers"] == 2 and on_disk["timing"]["n_points_run"] == 4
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
    assert [r["summary"] for r in again["cross_coupling_only"]["findings"]] == \
        [r["summary"] for r in data["cross_coupling_only"]["findings"]]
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


# measured on the reduced grid (κ = 1, δ = 0.3 s, 1.5 s), identical before and after the port
# to the new controllers up to 1e-13 relative: gap (D − C)/C and max |θ_D − θ_C| (θ2)
GAP_K1 = 8.0054e-4
THETA_K1 = 0.0083917


def test_kappa_1_gap_is_the_measured_one(reduced):
    # Margin 1 % of each measured value: ~1e10 times the spread between implementations
    # (1e-13), and far above what another BLAS/IPOPT build can move it (IPOPT's tolerance
    # 1e-8 moves the costs ~37 by ~1e-8, the gap by ~1e-6 of itself); far below what a change
    # of the loop gives (Fig. 3's δ = 0.15 s run: 0.05 %, 0.0048 rad; the old test allowed 1 %
    # and 0.03 rad, 12 and 3.6 times the measured values).
    _, data = reduced
    p = next(p for p in data["points"] if p["kappa"] == 1.0)
    assert p["cost_gap"] == pytest.approx(GAP_K1, rel=0.01)
    assert p["max_abs_theta_D_minus_C_all"] == pytest.approx(THETA_K1, rel=0.01)
    assert p["distributed"]["n_fallbacks"] == 0 and p["centralized"]["n_fallbacks"] == 0


def test_cross_only_mode_at_kappa_1_is_the_scaled_model(reduced):
    # at κ = 1 the two modes are one model, bit for bit: identical closed loops
    _, data = reduced
    s = next(p for p in data["points"] if p["kappa"] == 1.0)
    c = next(p for p in data["cross_coupling_only"]["points"] if p["kappa"] == 1.0)
    for key in ("cost_C", "cost_D", "cost_gap", "max_abs_theta_D_minus_C",
                "final_theta_error_C", "final_theta_error_D"):
        assert np.array_equal(c[key], s[key]), key
    assert c["theory"] == s["theory"]


def test_cross_only_mode_keeps_the_knee_damping(reduced):
    _, data = reduced
    s = next(p for p in data["points"] if p["kappa"] == 3.0)
    c = next(p for p in data["cross_coupling_only"]["points"] if p["kappa"] == 3.0)
    assert s["theory"]["knee_own_damping"] == pytest.approx([0.31, 0.31], abs=1e-12)
    assert c["theory"]["knee_own_damping"] == pytest.approx([0.11, 0.11], abs=1e-12)
    assert c["status"] == "ran" and c["cost_C"] != s["cost_C"]
    f = data["cross_coupling_only"]["findings"][1]
    assert f["kappa"] == 3.0 and f["knee_own_damping"] == c["theory"]["knee_own_damping"]


@pytest.mark.parametrize("module", ["walking_robot", "oscillator_chain"])
def test_cross_only_mode_on_symbols(module):
    # the knee's own damping: 0.01 (1 − p e²) + 0.1 κ (scaled) or + 0.1 (cross-only); the
    # cross terms −0.1 κ θ̇_j and 0.057 κ θ1 θ̇1 in both modes
    drift = wr.drift if module == "walking_robot" else oc.drift
    th, w, k = sp.symbols("theta1:4", real=True), sp.symbols("dtheta1:4", real=True), \
        sp.Symbol("kappa", positive=True)
    p = wr.STANCE
    for cross, own in ((False, 0.1 * k), (True, 0.1)):
        f = drift(th, w, p, k, cross_coupling_only=cross)
        assert sp.simplify(f[0] - wr.drift(th, w, p, k)[0]) == 0        # the hip: unchanged
        for i, j, te, pi in ((1, 2, p.theta2e, p.p2), (2, 1, p.theta3e, p.p3)):
            e = th[i] - te
            assert sp.simplify(sp.diff(f[i], w[i]) - 0.01 * (1 - pi * e**2) - own) == 0
            assert sp.simplify(sp.diff(f[i], w[j]) + 0.1 * k) == 0
            assert sp.simplify(sp.diff(f[i], th[0], w[0]) - 0.057 * k) == 0
        # the default is the paper's form, and the mode is exactly it at κ = 1
        ref = wr.drift(th, w, p, k) if not cross else None
        if ref is not None:
            assert all(sp.simplify(a - b) == 0 for a, b in zip(f, ref))
    x = (0.3, -0.1, 0.4), (0.2, -0.7, 0.5)
    assert drift(*x, p, 1.0, cross_coupling_only=True) == drift(*x, p, 1.0)
    with pytest.raises(ValueError, match="coupling != 0"):
        drift(*x, p, 0.0, cross_coupling_only=True)
    with pytest.raises(TypeError, match="cross_coupling_only must be a bool"):
        drift(*x, p, 1.0, cross_coupling_only="yes")


def test_cross_only_mode_is_one_model_in_every_form():
    # N = 5 (knees with two neighbours): the vectorised plant, the scalar drift, the agents'
    # dynamics and the linearisation agree in the cross-only mode; A's knee damping stays at
    # κ = 1's (0.11 with one knee neighbour, 0.21 with two) for κ = 4
    s = oc.ChainSetup(5, coupling=4.0, cross_coupling_only=True)
    rng = np.random.default_rng(0)
    z = rng.normal(scale=0.3, size=(10, 7))
    x = oc.from_z(z)
    f = oc.drift(list(x[0::2]), list(x[1::2]), s.params, 4.0, cross_coupling_only=True)
    assert np.allclose(oc.plant_z(s)(0.0, z)[1::2], np.array(f), rtol=0, atol=1e-13)
    g = oc.coupling_graph(5, s.params, 4.0)
    for i, t in enumerate(oc.agent_types(s, g)):
        dyn = cs.AgentDynamics(t, s.params, 4.0, cross_coupling_only=True)
        zo = np.concatenate([z[2 * j:2 * j + 2] for j in g.upstream[i] if j != i]) \
            if t.n_others else np.zeros((0, 7))
        assert np.allclose(dyn.drift(z[2 * i:2 * i + 2], zo), f[i], rtol=0, atol=1e-13)
    A = cl.linearization(5, s.params, 4.0, cross_coupling_only=True).A
    assert np.allclose(np.diag(A)[3::2], [0.11, 0.21, 0.21, 0.11], atol=1e-14)
    assert np.allclose(np.diag(cl.linearization(5, s.params, 4.0).A)[3::2],
                       [0.41, 0.81, 0.81, 0.41], atol=1e-14)
    assert oc.ChainSetup().cross_coupling_only is False
    with pytest.raises(ValueError, match="coupling != 0"):
        oc.ChainSetup(coupling=0.0, cross_coupling_only=True)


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
    assert row["close"] == [False, True, True]          # |gap| <= 1 %
    assert row["summary"] == (
        "kappa = 1: as delta goes 0.3 -> 0.075 s the cost gap shrinks from 2.00 % to 0.500 % "
        "while max|theta_D - theta_C| stays at 0.00 rad, with no fallback; 'close' "
        "holds at 2 of 3 delta (0.15, 0.075 s)")
    a = study.parse_args([])
    assert a.kappa == [1.0, 3.0, 5.0, 10.0, 30.0, 100.0] and a.t_final == 10.0 and a.workers == 2
    assert a.cross_kappa == [1.0, 3.0, 5.0, 10.0]
    assert study.parse_args(["--cross-kappa"]).cross_kappa == []
    assert np.allclose(a.delta, [0.6, 0.3, 0.15, 0.075, 0.0375])
    for bad in (["--workers", "0"], ["--delta", "7"], ["--t-final", "0"],
                ["--cross-kappa", "0"]):
        with pytest.raises(SystemExit):
            study.parse_args(bad)


def test_finding_sentence_reads_the_numbers(study):
    # the κ = 10 finding as the committed grid gives it (issue 11): the words come from the row
    row = {"kappa": 10.0, "deltas_run": [0.6, 0.3, 0.15, 0.075, 0.0375],
           "cost_gap": [0.7855332835250113, 0.5751644924432309, 0.5275193449925094,
                        0.21567323257142648, 0.048129543580273895],
           "max_abs_theta_D_minus_C": [1.0041873390246363, 1.0226844933231471,
                                       1.1160756343086544, 1.2894048572940626,
                                       1.33189293067286],
           "distributed_fallback_fraction": [0.5833333333333334, 0.6060606060606061,
                                             0.5959595959595959, 0.5137844611528822,
                                             0.506265664160401],
           "close": [False] * 5, "terminal_gains_stabilise": True}
    text = study.finding_summary(row)
    assert "0.6 -> 0.0375 s the cost gap shrinks from 78.6 % to 4.81 %" in text
    assert "max|theta_D - theta_C| grows from 1.00 to 1.33 rad" in text
    assert "51-61 % of agent solves falling back" in text
    assert "not supported at this kappa" in text


def test_committed_json_sentences_match_its_numbers(study):
    # figures/coupling_study.json: every finding's sentence is what its numbers give, for
    # both modes, and the description names the knee's own damping
    data = json.loads((ROOT / "figures" / "coupling_study.json").read_text())
    rows = data["findings"] + (data.get("cross_coupling_only") or {}).get("findings", [])
    for row in rows:
        assert row["summary"] == study.finding_summary(row)
    assert data["conclusions"] == [r["summary"] for r in data["findings"]]
    assert "0.01 + 0.1 kappa" in data["description"]

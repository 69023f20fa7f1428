"""paper/report.py: REPORT.md generated from the committed figures/ JSON files (into a tmp dir),
robust to missing and unreadable files, numbers taken from the JSON."""

import importlib.util
import json
import pathlib
import re
import shutil
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIGURES = ROOT / "figures"


@pytest.fixture(scope="module")
def report():
    path = ROOT / "paper" / "report.py"
    spec = importlib.util.spec_from_file_location("paper_report", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["paper_report"] = module   # dataclasses look it up by name
    spec.loader.exec_module(module)
    return module


def _load(name):
    """A committed figures/<name>.json (all are committed: a missing one is a failure)."""
    path = FIGURES / f"{name}.json"
    assert path.is_file(), f"figures/{name}.json is committed; run `make figures`"
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def text(report, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "REPORT.md"
    written = report.main(["--figures", str(FIGURES), "--out", str(out)])
    assert written == out
    return out.read_text()


def test_sections_and_inputs(report, text):
    for head in ("## At a glance", "## Verdicts", "## Inputs", "## Fig. 1", "## Fig. 2",
                 "## Fig. 3",
                 "## Fig. 4", "## Section V theory: the conditions table", "## Errata",
                 "## Beyond the paper"):
        assert head in text
    for name in report.FILES:
        assert f"| `{name}.json` | read |" in text
    assert "do not edit by hand" in text


def test_numbers_come_from_the_json(report, text):
    fmt = report.fmt
    f1, f2, f3, th = _load("fig1"), _load("fig2"), _load("fig3"), _load("fig3_theory_ab")
    assert fmt(f1["theta1_amplitude_start"]) in text
    assert fmt(f1["theta1_amplitude_end"]) in text
    assert fmt(f2["max_abs_theta_error_at_pi"]) in text
    assert f"| NLP variables | 81 | {f2['n_variables']} |" in text
    assert fmt(f3["summary"]["max_abs_theta_D_minus_C"]) in text
    assert fmt(f3["max_feasible_violation"]) in text
    pct = round(100 * th["n_failed_solves"] / th["n_agent_solves"])
    assert f"{th['n_failed_solves']} of {th['n_agent_solves']} ({pct} %)" in text
    cs = _load("coupling_study")
    study = text.split("## Beyond the paper")[1]
    for p in cs["points"]:
        if p.get("status") == "ran":
            assert report.pct(p["cost_gap"]) in study
        elif p.get("marked_unstable"):
            assert "not Hurwitz (not run)" in study


def _verdict(text, claim_start, paper_part):
    rows = [ln for ln in text.split("## Verdicts")[1].split("## Inputs")[0].splitlines()
            if ln.startswith(f"| {claim_start}") and paper_part in ln]
    assert len(rows) == 1, (claim_start, paper_part, rows)
    return rows[0]


def test_verdicts_read_the_json(report, text):
    fmt = report.fmt
    f3, f4 = _load("fig3"), _load("fig4")
    # Theorem 1: both readings of the feasible pair's violation, labelled
    at_timepts = max(a["feasible_violation_timepts"] for u in f3["updates"]
                     for a in u["agents"])
    row = _verdict(text, "Theorem 1", "feasible")
    assert f"at the timepts {fmt(at_timepts)}" in row
    assert f"between them (fine grid) {fmt(f3['max_feasible_violation'])}" in row
    assert at_timepts < 1e-6 < f3["max_feasible_violation"]
    # Fig. 4 and Section VI: the JSON's ratios and spans, against the paper's 43-58x / 50x
    for name in ("slsqp-fd", "ipopt"):
        b = f4["backends"][name]
        txt = (f"{fmt(b['ratio_cpu']['min'], 3)}–{fmt(b['ratio_cpu']['max'], 3)}× (mean "
               f"{fmt(b['ratio_cpu']['mean'], 3)}×)")
        assert txt in _verdict(text, "Fig. 4", "43–58×")
        assert txt in _verdict(text, "§VI", "two orders")
    assert "over the first 10 updates" in _verdict(text, "Fig. 4", "43–58×")
    assert f"{fmt(f4['paper']['ratio']['mean'])}× on average" in _verdict(text, "§VI",
                                                                           "two orders")
    # theta2's overshoot: zero in both runs
    s = f3["summary"]
    assert s["overshoot_D"][1] == s["overshoot_C"][1] == 0.0
    row = _verdict(text, "Fig. 3", "overshoot")
    assert "θ2 **not reproduced**" in row and "no overshoot in either run" in row
    # the coupling study's kappa = 10 finding, and the damping caveat
    row = _verdict(text, "§V hypothesis", "worth testing")
    k10 = next(f for f in _load("coupling_study")["findings"] if f["kappa"] == 10.0)
    assert report.pct(k10["cost_gap"][0]) in row and report.pct(k10["cost_gap"][-1]) in row
    assert "0.01 + 0.1κ" in row


def test_no_attribution_beyond_the_paper_text(text):
    # issue 11: sentences that said "the paper" beyond what its text says
    for wrong in ("MATLAB fmincon (NTG)", "≈ 10 s shown", "fmincon, finite differences",
                  "made the distributed problems infeasible", "W = Qhat/2", "0 (feasible)",
                  "only the transposed Lyapunov equation does"):
        assert wrong not in text, wrong


@pytest.fixture(scope="module")
def rows():
    data = _load("conditions")
    assert data is not None, "figures/conditions.json is committed; run `make figures`"
    return data


def test_conditions_table_is_the_json(report, text, rows):
    section = text.split("## Section V theory")[1].split("## Errata")[0]
    body = [ln for ln in section.splitlines() if ln.startswith("| ") and "**" in ln]
    ordered = [r for r in rows if r["status"] != "input"] + \
        [r for r in rows if r["status"] == "input"]       # inputs in their own table
    assert len(body) == len(rows)
    assert "Restated inputs (not counted as reproductions)" in section
    for ln, r in zip(body, ordered):
        assert ln.startswith(f"| {r['id']} |")
        assert f"**{r['status']}**" in ln
        comp = report.fmt_eigs(r["computed"]) if r["id"].startswith("eig") \
            else report.fmt(r["computed"])
        assert report.cell(comp) in ln
    counts = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    for s, n in counts.items():
        assert f"{n} {s}" in text


def test_errata_evidence(report, text, rows):
    errata = text.split("## Errata")[1].split("## Beyond")[0]
    assert errata.count("*Computed:*") == 7
    assert "not generated" not in errata
    transposed = next(r for r in rows if r["id"] == "lyapunov_decrease"
                      and "transposed" in r["reading"])
    assert report.fmt(max(transposed["computed"])) in errata
    plus = next(r for r in rows if r["id"] == "eig_Ac" and "+Kz" in r["reading"])
    worst = max(x[0] if isinstance(x, list) else x for x in plus["computed"])
    assert report.fmt(worst) in errata
    cons = next(r for r in rows if r["id"] == "cond12_lhs" and "consistent" in r["reading"])
    assert report.fmt(cons["computed"]) in errata


def test_links_are_relative_and_exist(report, tmp_path):
    # written beside the JSON files (the real layout), links point into the tree
    src = tmp_path / "figures"
    src.mkdir()
    for name in ("fig2",):
        shutil.copy(FIGURES / f"{name}.json", src)
        shutil.copy(FIGURES / f"{name}.png", src)
    out = tmp_path / "figures" / "REPORT.md"
    report.main(["--figures", str(src), "--out", str(out)])
    for target in re.findall(r"\]\(([^)]+)\)", out.read_text()):
        assert (out.parent / target).resolve().exists(), target


def test_missing_and_unreadable_files(report, tmp_path):
    (tmp_path / "fig2.json").write_text("{not json")
    text = report.build(tmp_path)
    assert "| `fig2.json` | not generated (unreadable: JSONDecodeError) |" in text
    for name in ("conditions", "fig1", "fig3", "fig3_theory_ab", "fig4", "coupling_study"):
        assert f"`{name}.json` not generated" in text or f"| `{name}.json` | not generated |" \
            in text
    assert "timing ratios are missing" in text
    assert "`conditions.json` not generated: the evidence below is missing." in text


def test_fig4_ratios_and_study_section(report, tmp_path):
    (tmp_path / "fig4.json").write_text(json.dumps({
        "ipopt": {"ratio_wall": {"min": 11.5, "mean": 20.25, "max": 31.0}},
        "scipy": {"ratio_cpu": {"min": 43.0, "median": 47.0, "mean": 50.0, "max": 58.0}},
        "elsewhere": {"cpu_s_stats": {"min": 1.0, "max": 2.0}}}))
    pt = {"kappa": 1.0, "delta": 0.3, "status": "ran", "marked_unstable": False,
          "cost_gap": 0.0123, "max_abs_theta_D_minus_C_all": 0.0456,
          "distributed": {"n_fallbacks": 2, "n_agent_solves": 12},
          "centralized": {"n_fallbacks": 0},
          "theory": {"assumption2": {"holds": True}, "assumption3": {"holds": True},
                     "conditions_hold_paper_design": False,
                     "certifying_design": {"q": 91, "r": 4}}}
    bad = {"kappa": 30.0, "delta": 0.3, "status": "not run", "marked_unstable": True,
           "theory": {"assumption2": {"holds": False},
                      "assumption3": {"holds": False, "max_eig": 41.3}}}
    (tmp_path / "coupling_study.json").write_text(json.dumps({
        "kappa": [1.0, 30.0], "delta_s": [0.3], "t_final_s": 1.5, "points": [pt, bad],
        "hypothesis": "H", "description": "D", "horizon_note": "N", "theory_reading": "R",
        "findings": [{"kappa": 1.0, "deltas_run": [0.3], "cost_gap": [0.0123],
                      "distributed_fallback_fraction": [0.1667]},
                     {"kappa": 30.0, "deltas_run": [], "cost_gap": []}],
        "timing": {"wall_s": 12.5, "workers": 2, "n_points": 2, "n_points_run": 1,
                   "machine": "m"}}))
    text = report.build(tmp_path)
    assert "cpu_s_stats" not in text                       # not a ratio
    assert "| ipopt / ratio_wall | 11.5 | — | 20.25 | 31 |" in text
    assert "| scipy / ratio_cpu | 43 | 47 | 50 | 58 |" in text
    study = text.split("## Beyond the paper")[1]
    assert "+1.23 %" in study and "0.0456" in study and "fallbacks D 2/12, C 0" in study
    assert "A_c not Hurwitz (not run)" in study
    assert "q = 91, r = 4" in study
    assert "12.5 s wall" in study


def test_map_rows_survive_an_unescaped_pipe(report, tmp_path, monkeypatch):
    (tmp_path / "README.md").write_text(
        "| paper (section) | code | test |\n|---|---|---|\n"
        "| Problem 1: |u_i| <= 1 | `distributed.problem1` | `tests/test_distributed.py` |\n")
    monkeypatch.setattr(report, "HERE", tmp_path)
    rows, source = report.read_map()
    assert source == "paper/README.md"
    assert rows == [("Problem 1:|u_i|<= 1", "`distributed.problem1`",
                     "`tests/test_distributed.py`")]

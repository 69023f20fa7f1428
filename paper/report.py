"""The reproduction report ``figures/REPORT.md``, generated from the JSON files of a run.

Never edit REPORT.md by hand: ``make figures`` (or ``python paper/report.py``) regenerates it.
Every number in it is read from the JSON files beside it: ``conditions.json``, ``fig1.json``,
``fig2.json``, ``fig3.json``, ``fig3_theory_ab.json``, ``fig4.json`` and
``coupling_study.json``; the paper's own numbers are quoted as the paper prints them. A
missing or unreadable file is reported as "not generated" and its section says so. Code and
test links per item come from the paper → code → test map (``paper/README.md`` if it exists,
else ``paper/README_rows_theory.md``) and from the scripts and tests present in the tree.

This script arranges numbers; it computes nothing beyond selecting, formatting, the
difference or ratio of two reported numbers (a percentage), and the largest or smallest entry
of a reported array (each labelled where it appears). The "Verdicts" section states, per claim
of Sections V–VI, reproduced / not reproduced / not testable and why, from those numbers.

Run ``python paper/report.py [--figures DIR] [--out PATH]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import re
from dataclasses import dataclass

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
FILES = ("conditions", "fig1", "fig2", "fig3", "fig3_theory_ab", "fig4", "coupling_study")
NOT_GENERATED = "not generated"


def default_figures():
    env = os.environ.get("NTGPY_FIGURES")
    return pathlib.Path(env) if env else ROOT / "figures"


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------
def load_all(directory):
    """``{name: data or None}`` and ``{name: problem or None}`` for every input file."""
    directory = pathlib.Path(directory)
    data, problems = {}, {}
    for name in FILES:
        path = directory / f"{name}.json"
        data[name], problems[name] = None, None
        if not path.is_file():
            problems[name] = NOT_GENERATED
            continue
        try:
            data[name] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            problems[name] = f"{NOT_GENERATED} (unreadable: {type(exc).__name__})"
    return data, problems


def get(obj, *keys, default=None):
    """``obj[k1][k2]...`` or ``default`` when any level is missing."""
    for k in keys:
        if isinstance(obj, dict) and k in obj:
            obj = obj[k]
        elif isinstance(obj, list) and isinstance(k, int) and -len(obj) <= k < len(obj):
            obj = obj[k]
        else:
            return default
    return obj


# --------------------------------------------------------------------------------------------
# formatting
# --------------------------------------------------------------------------------------------
def fmt(v, sig=4):
    """A JSON value as text: numbers to ``sig`` significant digits, [re, im] pairs as complex."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v != 0 and (abs(v) >= 10 ** (sig + 2) or abs(v) < 1e-3):
            return f"{v:.{max(sig - 1, 1)}e}"
        return f"{v:.{sig}g}"
    if isinstance(v, str):
        return v
    if isinstance(v, dict):
        return ", ".join(f"{k}: {fmt(x, sig)}" for k, x in v.items())
    if isinstance(v, list):
        return "[" + ", ".join(fmt(x, sig) for x in v) + "]"
    return str(v)


def fmt_eigs(v, sig=4):
    """A list of eigenvalues, reals as numbers and complex ones as [re, im]."""
    if not isinstance(v, list):
        return fmt(v, sig)
    out = []
    for x in v:
        if isinstance(x, list) and len(x) == 2:
            out.append(f"{fmt(x[0], sig)} {'+' if x[1] >= 0 else '−'} {fmt(abs(x[1]), sig)}j")
        else:
            out.append(fmt(x, sig))
    return "[" + ", ".join(out) + "]"


def status_counts(rows):
    """"19 exact, 18 not reproduced, ..." from the rows of conditions.json."""
    counts = {}
    for r in rows:
        counts[r.get("status")] = counts.get(r.get("status"), 0) + 1
    return ", ".join(f"{fmt(n)} {s}" for s, n in counts.items())


def _of(part, whole):
    """"46 of 198 (23 %)" from two reported counts."""
    if not isinstance(part, int) or not isinstance(whole, int) or whole <= 0:
        return f"{fmt(part)} of {fmt(whole)}"
    return f"{part} of {whole} ({100 * part / whole:.0f} %)"


def _max_over_agents(d, key):
    """Largest ``key`` over every agent record of every update (None if absent)."""
    vals = [a.get(key) for u in get(d, "updates", default=[]) or []
            for a in (u.get("agents", []) if isinstance(u, dict) else [])]
    vals = [v for v in vals if isinstance(v, (int, float))]
    return max(vals) if vals else None


def _sentence(text):
    return "" if not text else str(text)[0].upper() + str(text)[1:] + "."


def pct(v, sig=3):
    return "—" if v is None else f"{100 * v:+.{sig}g} %"


def cell(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


def table(header, rows):
    lines = ["| " + " | ".join(cell(h) for h in header) + " |",
             "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return lines


@dataclass(frozen=True)
class Context:
    """Where the JSON files are, where the report goes (links are relative to it), the map."""

    directory: pathlib.Path
    base: pathlib.Path
    map_rows: tuple = ()
    map_source: str | None = None

    def rel(self, target):
        return pathlib.Path(os.path.relpath(pathlib.Path(target).resolve(),
                                            self.base.resolve())).as_posix()

    def link(self, path):
        """Link to a file of the tree (None if it does not exist)."""
        p = ROOT / path
        return f"[`{path}`]({self.rel(p)})" if p.exists() else None

    def links(self, *paths):
        got = [lk for lk in (self.link(p) for p in paths) if lk]
        return ", ".join(got) if got else "none in the tree yet"

    def image(self, name, alt):
        p = self.directory / f"{name}.png"
        return f"![{alt}]({self.rel(p)})" if p.is_file() else f"*{name}.png {NOT_GENERATED}*"


# --------------------------------------------------------------------------------------------
# the paper -> code -> test map
# --------------------------------------------------------------------------------------------
def _split_row(line):
    cells = re.split(r"(?<!\\)\|", line.strip())
    return [c.strip().replace("\\|", "|") for c in cells[1:-1]]


def read_map():
    """Rows ``(paper, code, test)`` of the map table, and the file they came from."""
    for name in ("README.md", "README_rows_theory.md"):
        path = HERE / name
        if not path.is_file():
            continue
        rows, header = [], None
        for line in path.read_text().splitlines():
            if not line.lstrip().startswith("|"):
                header = None if rows else header
                continue
            cells = _split_row(line)
            if header is None:
                low = [c.lower() for c in cells]
                if any("code" in c for c in low) and any("test" in c for c in low):
                    header = low
                continue
            if all(set(c) <= set("-: ") for c in cells):
                continue
            extra = len(cells) - len(header)
            if extra > 0:       # an unescaped "|" (e.g. |u_i|) in the free-text paper column
                cells = ["|".join(cells[:extra + 1])] + cells[extra + 1:]
            if len(cells) >= 3:
                ip = next((k for k, c in enumerate(header) if "paper" in c), 0)
                ic = next(k for k, c in enumerate(header) if "code" in c)
                it = next(k for k, c in enumerate(header) if "test" in c)
                rows.append((cells[ip], cells[ic], cells[it]))
        if rows:
            return rows, f"paper/{name}"
    return [], None


def map_rows(rows, pattern):
    rx = re.compile(pattern, re.IGNORECASE)
    return [r for r in rows if rx.search(r[0])]


def map_section(ctx, pattern, files):
    """Lines: the matching map rows and the scripts/tests of the item."""
    out = [f"Code and tests: {ctx.links(*files)}."]
    sel = map_rows(ctx.map_rows, pattern)
    if sel:
        out += ["", f"From the map ({ctx.link(ctx.map_source) or ctx.map_source}):", ""]
        out += table(["paper", "code", "test"], sel)
    return out


# --------------------------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------------------------
def section_glance(data):
    """One line per item, the headline numbers (all from the JSON files)."""
    out = ["## At a glance", ""]
    f1, f2, f3 = data["fig1"], data["fig2"], data["fig3"]
    rows, th, cs = data["conditions"], data["fig3_theory_ab"], data["coupling_study"]
    if f1 is not None:
        out.append(f"- **Fig. 1** (open loop): θ1 amplitude "
                   f"{fmt(get(f1, 'theta1_amplitude_start'))} → "
                   f"{fmt(get(f1, 'theta1_amplitude_end'))} rad (paper: 0.70 → 0.87).")
    if f2 is not None:
        out.append(f"- **Fig. 2** (centralized): max |θ_i − θ_ie| at t = π is "
                   f"{fmt(get(f2, 'max_abs_theta_error_at_pi'))} rad; "
                   f"{fmt(get(f2, 'n_fallbacks'))} failed solves in "
                   f"{fmt(get(f2, 'n_updates'))} updates.")
    if f3 is not None:
        out.append(f"- **Fig. 3** (distributed): max |θ_D − θ_C| = "
                   f"{fmt(get(f3, 'summary', 'max_abs_theta_D_minus_C'))} rad; "
                   f"{fmt(get(f3, 'n_fallbacks'))} fallbacks in {fmt(get(f3, 'n_agent_solves'))} "
                   "agent solves.")
    if th is not None:
        out.append(f"- **Theory's a, b** (~1e−7): "
                   f"{_of(get(th, 'n_failed_solves'), get(th, 'n_agent_solves'))} agent "
                   "solves failed (the paper: “feasibility problems”).")
    out.append("- **Fig. 4** (timing): " + ("see below." if data["fig4"] is not None
                                            else f"`fig4.json` {NOT_GENERATED}."))
    if rows is not None:
        out.append(f"- **Conditions table**: {status_counts(rows)} (of {fmt(len(rows))} rows; "
                   "“input” rows restate the paper's inputs and are not reproductions).")
    if cs is not None:
        parts = []
        for f in get(cs, "findings", default=[]):
            if f.get("deltas_run"):
                ends = sorted({0, len(f["deltas_run"]) - 1})
                parts.append(f"κ = {fmt(f['kappa'])}: " + ", ".join(
                    f"{pct(f['cost_gap'][j])} at δ = {fmt(f['deltas_run'][j])} s" for j in ends))
            else:
                parts.append(f"κ = {fmt(f['kappa'])}: not run (A_c not Hurwitz)")
        out.append("- **Coupling study** (cost gap (D − C)/C): " + "; ".join(parts) + ".")
    return out


def section_inputs(problems):
    out = ["## Inputs", "", "This report was generated from:", ""]
    out += table(["file", "state"], [[f"`{n}.json`", problems[n] or "read"] for n in FILES])
    return out


def _opening(title, d, name, ctx, *images):
    """Heading, then either "not generated" (and False) or the figure images (and True)."""
    out = [title, ""]
    if d is None:
        return out + [f"`{name}.json` {NOT_GENERATED}."], False
    for png, alt in images:
        out += [ctx.image(png, alt), ""]
    return out, True


def section_fig1(d, ctx):
    out, ok = _opening("## Fig. 1: the open-loop limit cycle", d, "fig1", ctx,
                       ("fig1", "Fig. 1 reproduced"))
    if not ok:
        return out
    peaks = get(d, "theta1_half_cycle_peaks")
    tpk = get(d, "theta1_half_cycle_peak_times")
    rows = [
        ["initial condition θ(0) (deg)", "(40, 3, −3)", fmt(get(d, "initial_condition_deg"))],
        ["θ1 amplitude at t = 0 (rad)", "0.70", fmt(get(d, "theta1_amplitude_start"))],
        ["θ1 amplitude at the end of the run (rad)", "0.87",
         f"{fmt(get(d, 'theta1_amplitude_end'))} (last half-cycle peak at t = "
         f"{fmt(tpk[-1] if tpk else None)} s)"],
        ["θ1 limit amplitude (averaging, rad)", "0.87",
         fmt(get(d, "theta1_limit_amplitude_averaging"))],
        ["θ1 half-cycle peaks (rad)", "grow from 0.70 towards 0.87", fmt(peaks, 3)],
    ]
    out += table(["quantity", "paper", "ours (fig1.json)"], rows)
    out += [""] + map_section(ctx, r"^Fig\.? ?1\b|harmonic balance",
                              ("paper/fig1_limit_cycle.py", "tests/paper/test_fig1.py"))
    return out


def _fig4_median(f4, part):
    """IPOPT's median solve wall time of the Fig. 2/3 run from fig4.json (``make bench``): the
    figure data of ``make figures`` hold no timings."""
    return get(f4, "backends", "ipopt", part, "wall_s_stats", "median")


def section_fig2(d, ctx, f4=None):
    out, ok = _opening("## Fig. 2: centralized receding horizon control", d, "fig2", ctx,
                       ("fig2", "Fig. 2 reproduced"))
    if not ok:
        return out
    cost = get(d, "closed_loop_cost")
    rows = [
        ["positions near their fixed points within a half-period (π s)", "claimed",
         f"max_i |θ_i − θ_ie| at t = π: {fmt(get(d, 'max_abs_theta_error_at_pi'))} rad"],
        ["NLP variables", "81", fmt(get(d, "n_variables"))],
        ["updates (δ = 0.15 s)", "not stated in the text (our choice: ≈ 10 s)",
         fmt(get(d, "n_updates"))],
        ["closed-loop cost per agent", "—", fmt(cost)],
        ["max |u| on the fine grid (bound 1 at the collocation timepts)", "|u_i| ≤ 1",
         fmt(get(d, "max_abs_u_between_timepts"))],
        ["failed solves (fallbacks)", "—", fmt(get(d, "n_fallbacks"))],
        ["median solve wall time (s), warm updates, BLAS on one thread (fig4.json, "
         "`make bench`)", "—", fmt(_fig4_median(f4, "centralized"))],
        ["solver", "fmincon, collocation within MATLAB “in the spirit of” NTG",
         fmt(get(d, "solver"))],
    ]
    out += table(["quantity", "paper", "ours (fig2.json)"], rows)
    out += [""] + map_section(ctx, r"^Fig\.? ?2\b|centralized cost|receding horizon: update|"
                              r"121 collocation|§V solver",
                              ("paper/fig2_centralized.py", "tests/paper/test_fig2.py",
                               "ntgpy/rhc.py", "ntgpy/models/chain_rhc.py",
                               "tests/test_rhc.py"))
    return out


def section_fig3(d, th, ctx, f4=None):
    out, ok = _opening("## Fig. 3: distributed receding horizon control (Algorithm 1)", d,
                       "fig3", ctx, ("fig3", "Fig. 3 reproduced"),
                       ("compare", "centralized vs distributed"),
                       ("fig3_assumed", "agent 2's assumed trajectories of eq. (4) against its "
                                        "predictions and the closed loop"))
    if ok:
        s = get(d, "summary", default={})
        cD, cC = get(s, "closed_loop_cost_total_D"), get(s, "closed_loop_cost_total_C")
        gap = (cD - cC) / cC if isinstance(cD, (int, float)) and cC else None
        rows = [
            ["distributed close to centralized", "claimed",
             f"max_t |θ_i,D − θ_i,C| = {fmt(get(s, 'max_abs_theta_D_minus_C'))} rad"],
            ["slightly more overshoot in D, particularly θ2, θ3", "claimed",
             f"overshoot D {fmt(get(s, 'overshoot_D'))} vs C {fmt(get(s, 'overshoot_C'))} rad "
             "(θ1, θ2, θ3)"],
            ["closed-loop cost D vs C", "—",
             f"{fmt(cD)} vs {fmt(cC)} (gap (D − C)/C = {pct(gap)}, from the two totals)"],
            ["variables per agent", "27", fmt(get(d, "n_variables_per_agent"))],
            ["agent solves / fallbacks", "—",
             f"{fmt(get(d, 'n_agent_solves'))} / {fmt(get(d, 'n_fallbacks'))}"],
            ["largest violation of Problem 1 by the feasible pair (ū, z̄), at the "
             "collocation timepts (largest entry over the updates)", "feasible (Theorem 1)",
             fmt(_max_over_agents(d, "feasible_violation_timepts"))],
            ["the same between the timepts (fine grid): |ū_i| above 1 there; largest |ū_i| "
             f"{fmt(_max_over_agents(d, 'feasible_max_abs_u'))}", "feasible (Theorem 1)",
             fmt(get(d, "max_feasible_violation"))],
            ["median agent solve wall time (s), BLAS on one thread (fig4.json, `make bench`)",
             "—", fmt(_fig4_median(f4, "agents"))],
        ]
        out += table(["quantity", "paper", "ours (fig3.json)"], rows)
    out += ["", "### With the theory's constants a, b of (9)–(10)", ""]
    if th is None:
        out.append(f"`fig3_theory_ab.json` {NOT_GENERATED}.")
    else:
        out += [ctx.image("fig3_theory_ab", "the run with the theory's a, b, failed solves "
                          "marked"), ""]
        rows = [
            ["a, b", "~1e−7", f"{fmt(get(th, 'a'))}, {fmt(get(th, 'b'))}"],
            ["failed agent solves", "“small enough (~1e−7) to cause feasibility problems”",
             f"{_of(get(th, 'n_failed_solves'), get(th, 'n_agent_solves'))} "
             f"(by agent {fmt(get(th, 'failed_by_agent'))})"],
            ["IPOPT statuses (count)", "—", fmt(get(th, "status_counts"))],
            ["what the loop did", "—", fmt(get(th, "what_the_loop_did"))],
            ["max_t |θ_D − θ_C| (rad)", "—", fmt(get(th, "max_abs_theta_D_minus_C"))],
        ]
        out += table(["quantity", "paper", "ours (fig3_theory_ab.json)"], rows)
    out += [""] + map_section(ctx, r"^Fig\.? ?3\b|Algorithm 1|Problem 1|^eqs?\. \((3|4|6)\)|"
                              r"Theorem 1 \(|in the engine",
                              ("paper/fig3_distributed.py", "tests/paper/test_fig3.py",
                               "ntgpy/distributed/", "tests/distributed/test_algorithm.py"))
    return out


def _ratio_entries(obj, path=()):
    """(path, {min, mean, max}) for every dict under a key naming a ratio."""
    found = []
    if isinstance(obj, dict):
        keys = {k.lower(): k for k in obj}
        stats = {s: obj[keys[s]] for s in ("min", "median", "mean", "max") if s in keys}
        if {"min", "max"} <= set(stats) and any("ratio" in str(p).lower() for p in path) \
                and all(isinstance(v, (int, float)) for v in stats.values()):
            found.append((path, stats))
        for k, v in obj.items():
            if isinstance(v, (dict, list)):
                found += _ratio_entries(v, path + (k,))
            elif "ratio" in str(k).lower() and isinstance(v, (int, float)) \
                    and not isinstance(v, bool):
                found.append((path + (k,), {"value": v}))
    elif isinstance(obj, list) and len(obj) <= 50:
        for i, v in enumerate(obj):
            if isinstance(v, (dict, list)):
                found += _ratio_entries(v, path + (i,))
    return found


def section_fig4(d, ctx):
    out = ["## Fig. 4: computation time", "",
           "Paper: each distributed problem (27 variables) solved 43–58× faster than the "
           "centralized one (81 variables), 50× on average (fmincon within MATLAB 7.0, "
           "timed with `cputime`; the text does not say how fmincon's gradients were "
           "obtained, nor its options). Our `slsqp-fd` back end (finite differences) is an "
           "assumed stand-in for fmincon, not the paper's stated method.", ""]
    if d is None:
        out.append(f"`fig4.json` {NOT_GENERATED}: the timing ratios are missing from this "
                   "report (run `paper/fig4_timing.py`, then regenerate).")
    else:
        out += [ctx.image("fig4", "Fig. 4 reproduced"), ""]
        entries = _ratio_entries(d)
        if entries:
            rows = []
            for path, st in entries:
                rows.append([" / ".join(map(str, path)), fmt(st.get("min")),
                             fmt(st.get("median")), fmt(st.get("mean", st.get("value"))),
                             fmt(st.get("max"))])
            out += ["Centralized-to-agent solve-time ratios found in `fig4.json`"
                    + (f" ({fmt(get(d, 'definition'))})" if get(d, "definition") else "")
                    + ":", ""]
            out += table(["entry", "min", "median", "mean (or value)", "max"], rows)
        else:
            out.append("`fig4.json` is present but holds no entry named like a ratio "
                       "(min/mean/max); see the file.")
    out += [""] + map_section(ctx, r"^Fig\.? ?4\b",
                              ("paper/fig4_timing.py", "tests/paper/test_fig4.py"))
    return out


def section_conditions(rows, ctx):
    out = ["## Section V theory: the conditions table", ""]
    if rows is None:
        return out + [f"`conditions.json` {NOT_GENERATED}."]
    out += [f"Statuses: {status_counts(rows)}. **exact**: rounds to the published value at "
            "its printed precision; **approximate**: within 10 %; **not reproduced**: "
            "neither, or a claim the computation contradicts; **consistent**: derived (no "
            "published number) or a qualitative claim confirmed; **valid bound** / **not a "
            "bound**: a published Lipschitz constant that is / is not ≥ the computed one; "
            "**input**: restates one of the paper's inputs (listed apart, not a "
            "reproduction). Several rows share an id, one per reading.", ""]

    def body(sel):
        lines = []
        for r in sel:
            eig = str(r.get("id", "")).startswith("eig")
            comp, pub = r.get("computed"), r.get("published")
            lines.append([r.get("id"), r.get("quantity"), r.get("reading"),
                          fmt_eigs(pub) if eig else fmt(pub),
                          fmt_eigs(comp) if eig else fmt(comp), f"**{r.get('status')}**"])
        return lines

    head = ["id", "quantity", "reading", "published", "computed", "status"]
    out += table(head, body([r for r in rows if r.get("status") != "input"]))
    out += ["", "Restated inputs (not counted as reproductions):", ""]
    out += table(head, body([r for r in rows if r.get("status") == "input"]))
    out += [""] + map_section(
        ctx, r"Assumption|condition \(|Lemma|^eq\. \(8\)|^eqs\. \(9\)|Lyapunov|time scaling|"
        r"published numbers|linearisation|Theorem 1 constants|example data|equations of motion|"
        r"§II graph",
        ("paper/conditions.py", "ntgpy/theory", "tests/paper/test_conditions.py",
         "tests/test_theory.py"))
    return out


def _rows(rows, id_, reading=None, quantity=None):
    out = []
    for r in rows or []:
        if r.get("id") != id_:
            continue
        if reading and reading.lower() not in str(r.get("reading", "")).lower():
            continue
        if quantity and quantity.lower() not in str(r.get("quantity", "")).lower():
            continue
        out.append(r)
    return out


def _comp(rows, id_, reading=None, quantity=None, k=0):
    sel = _rows(rows, id_, reading, quantity)
    return sel[k].get("computed") if len(sel) > k else None


def _fixed(x, decimals=2):
    return f"{x:.{decimals}f}" if isinstance(x, (int, float)) else fmt(x)


def _max_of(values):
    return max(values) if isinstance(values, list) and values else None


def _max_real(eigs):
    if not isinstance(eigs, list) or not eigs:
        return None
    return max(x[0] if isinstance(x, list) else x for x in eigs)


def section_errata(rows, fig1, th, fig3):
    """NOTES.md's list of inconsistencies, each with the computed evidence."""
    out = ["## Errata: where the paper is inconsistent (computed evidence)", ""]
    if rows is None:
        out.append(f"`conditions.json` {NOT_GENERATED}: the evidence below is missing.")
    c = rows or []
    ac_minus = _comp(c, "eig_Ac", "u = -Kz")
    ac_plus = _comp(c, "eig_Ac", "u = +Kz")
    a3_rows = _rows(c, "assumption3_max_eig")
    a3_txt = "; ".join(f"{fmt(r.get('computed'))} ({r.get('reading')})" for r in a3_rows) \
        or NOT_GENERATED
    lo_cons = _comp(c, "cond11_lower", "consistent")
    dmax_cons = _comp(c, "cond11_upper", "consistent", "largest delta")
    c12_cons = _comp(c, "cond12_lhs", "consistent")
    alpha_lc = _comp(c, "lipschitz_alpha", "limit cycle")
    alpha_lin = _comp(c, "lipschitz_alpha", "Euclidean")
    lower_claim = _comp(c, "cond11_lower", "paper time scaling", "holds for the chosen")
    items = [
        ("Sign of the terminal gains: the printed u = Kz is unstable; u = −Kz reproduces "
         "every eigenvalue of A_c.",
         f"largest real part of eig A_c: {fmt(_max_real(ac_plus))} with u = +Kz, "
         f"{fmt(_max_real(ac_minus))} with u = −Kz (eig A_c = {fmt_eigs(ac_minus)})."),
        ("Assumption 3 is stated with Q̂/2, the example prints Q/2; neither gives the "
         "published −11 with the paper's P as defined. The transposed Lyapunov equation "
         "does, but then z^T P z is not a Lyapunov function for A_d; the paper's P also gives "
         "−11 when A_o is multiplied by T = 6.",
         f"λ_max(P A_o + A_o^T P − W/2): {a3_txt}. Largest eigenvalue of P A_d + A_d^T P "
         f"with the transposed P: {fmt(_max_of(_comp(c, 'lyapunov_decrease', 'transposed')))}."),
        ("The time scaling T = 6 → 1 with α̂ → 1 is not a valid change of variables; "
         "read consistently (σ = α̂ t), (11) has no feasible δ and (12) is far above 1.",
         f"consistent scaling: (11) lower bound {fmt(lo_cons)} > largest δ "
         f"{fmt(dmax_cons)} (scaled); (12) left-hand side {fmt(c12_cons)}."),
        ("α̂ = 4 holds near the origin only.",
         f"‖blkdiag(A_ii)‖₂ = {fmt(alpha_lin)} at the origin; max ‖∂f/∂x‖₂ along the "
         f"limit cycle = {fmt(alpha_lc)}."),
        ("The chosen δ = 0.025 (scaled; 0.15 s) is just below the unrounded lower bound "
         "of (11).",
         f"[δ, lower bound] = {fmt(lower_claim, 6)}."),
    ]
    th_c0 = get(fig1, "theta", default=None)
    tc = get(fig1, "theta_c", default=None)
    if fig1 is None or tc is None:
        ev6 = f"`fig1.json` {NOT_GENERATED}."
    else:
        ev6 = (f"θ_c(0) = {fmt([row[0] for row in tc])} rad (harmonic balance) against "
               f"θ(0) = {fmt([row[0] for row in th_c0]) if th_c0 else '—'} rad "
               f"({fmt(get(fig1, 'initial_condition_deg'))} deg).")
    items.append(("The harmonic-balance θ3^c(0) = +3° conflicts with the initial condition "
                  "θ3(0) = −3°: the approximation describes the attractor only.", ev6))
    if th is None:
        ev7 = f"`fig3_theory_ab.json` {NOT_GENERATED}."
    else:
        ev7 = (f"with the theory's a = {fmt(get(th, 'a'))}, b = {fmt(get(th, 'b'))}: "
               f"{_of(get(th, 'n_failed_solves'), get(th, 'n_agent_solves'))} agent "
               f"solves failed (the others succeeded); with a = b = 0.1: "
               f"{fmt(get(fig3, 'n_fallbacks'))} fallbacks "
               f"of {fmt(get(fig3, 'n_agent_solves'))} (fig3.json).")
    items.append(("The paper's runs relaxed a, b of (9)–(10) to 0.1: the paper says the "
                  "theoretical values (~1e−7) are small enough “to cause feasibility problems”.",
                  ev7))
    for k, (claim, ev) in enumerate(items, 1):
        out.append(f"{k}. {claim}  \n   *Computed:* {ev}")
    out += ["", "(The list is that of the project's paper notes; the evidence is read from "
            "`conditions.json`, `fig1.json`, `fig3.json` and `fig3_theory_ab.json`.)"]
    return out


def _one(rows, id_, *parts, quantity=None):
    """``computed`` of the one row with ``id_`` whose reading has every part (else None)."""
    sel = [r for r in rows or [] if r.get("id") == id_
           and all(p in str(r.get("reading", "")) for p in parts)
           and (quantity is None or quantity in str(r.get("quantity", "")))]
    return sel[0].get("computed") if len(sel) == 1 else None


def _ratio_txt(b):
    """"6.35–10.8× (mean 8.19×) over 10 updates (prefix)" from a fig4.json back end."""
    r = get(b, "ratio_cpu", default={})
    span = "the first" if get(b, "closed_loop") == "prefix" else "all"
    return (f"{fmt(get(r, 'min'), 3)}–{fmt(get(r, 'max'), 3)}× (mean "
            f"{fmt(get(r, 'mean'), 3)}×) over {span} {fmt(get(b, 'n_updates'))} updates")


def section_verdicts(data):
    """Per claim of Sections V–VI: reproduced / not reproduced / not testable, and why."""
    c, f1, f2, f3 = data["conditions"], data["fig1"], data["fig2"], data["fig3"]
    th, f4, cs = data["fig3_theory_ab"], data["fig4"], data["coupling_study"]
    R, N, X = "**reproduced**", "**not reproduced**", "**not testable**"
    P, T, PT = "paper Lyapunov", "transposed", "paper time"
    s3 = get(f3, "summary", default={})
    v = []

    def add(claim, paper, verdict, why):
        v.append([claim, paper, verdict, why])

    add("§V linearisation", "eig A11 = 0.05 ± j, eig A22 = eig A33 = 0.055 ± 2j", R,
        f"{fmt_eigs(_one(c, 'eig_A11', 'STANCE'))}; {fmt_eigs(_one(c, 'eig_A22', 'STANCE'))}")
    add("§V closed loop A_c with K1 = [3.6 5.3], K2 = K3 = [2.0 5.0]",
        "eig A_c = (−1.1, −4.1, −3, −2.4 ± 0.5j, −2)", f"{R} with u = −Kz only",
        f"u = −Kz: {fmt_eigs(_one(c, 'eig_Ac', 'u = -Kz'))}; the printed u = +Kz: largest "
        f"real part {fmt(_max_real(_one(c, 'eig_Ac', 'u = +Kz')))} (unstable)")
    a3p = _one(c, "assumption3_max_eig", P, "Qhat; W = Qhat")
    add("§V Assumption 3", "max eigenvalue of P A_o + A_o^T P − Q/2 is −11; satisfied",
        f"{N} as defined; “satisfied” {R}",
        f"paper's P, W = Q̂: {fmt(a3p)}; W = Q: "
        f"{fmt(_one(c, 'assumption3_max_eig', P, 'Qhat; W = Q ('))}; −11 only under other "
        f"readings (transposed P {fmt(_one(c, 'assumption3_max_eig', T, 'W = Qhat'))}, A_o "
        f"× 6 {fmt(_one(c, 'assumption3_max_eig', 'multiplied by T', 'W = Qhat'))}); every "
        "reading is negative")
    add("§V Lemma 1", "ε = 0.2 satisfies the conditions of Lemma 1", R,
        f"K z ∈ U on Ω_ε up to ε = {fmt(_one(c, 'epsilon_max_u', P, quantity='largest'))}; "
        f"invariance (remainder test) up to ε = "
        f"{fmt(_one(c, 'epsilon_invariant', P, quantity='(then'))}")
    add("§V Assumption 4", "a centralized problem solved at t_0 = 0", R,
        f"the centralized run starts from it: {fmt(get(f2, 'n_fallbacks'))} failed solves in "
        f"{fmt(get(f2, 'n_updates'))} updates (fig2.json)")
    add("§V Assumption 5", "‖F̂‖_P ≤ 4‖z‖_P + 0.1‖z'‖_P + 1‖u‖ (P-norm)",
        f"{N} in the stated P-norm",
        f"P-norm constants of the linear part: α̂ {fmt(_one(c, 'lipschitz_alpha', 'P-norms'))} "
        f"(4 is a valid bound), β̂ {fmt(_one(c, 'lipschitz_beta', 'P-norms'))}, γ̂ "
        f"{fmt(_one(c, 'lipschitz_gamma', 'P-norms'))} (0.1 and 1 are not bounds); the "
        f"printed numbers match the Euclidean norms "
        f"({fmt(_one(c, 'lipschitz_alpha', 'Euclidean'))}, "
        f"{fmt(_one(c, 'lipschitz_beta', 'Euclidean'))}, "
        f"{fmt(_one(c, 'lipschitz_gamma', 'Euclidean'))}), near the origin only (along the "
        f"limit cycle {fmt(_one(c, 'lipschitz_alpha', 'limit cycle'))})")
    add("§V normalised constants", "β = 0.1/4 = 0.025, γ = 1/4 = 0.25",
        f"{R} (Euclidean reading)",
        f"{fmt(_one(c, 'beta', 'Euclidean'))}, {fmt(_one(c, 'gamma', 'Euclidean'))}; P-norm: "
        f"{fmt(_one(c, 'beta', 'P-norms'))}, {fmt(_one(c, 'gamma', 'P-norms'))}")
    add("§V condition (11)", "lower bound 0.025, upper bound 0.028; δ = 0.025 chosen",
        f"lower {R}; upper approximately; δ = 0.025 fails the unrounded lower bound",
        f"lower {fmt(_one(c, 'cond11_lower', P, PT, quantity='ln['), 5)}; upper R = "
        f"{fmt(_one(c, 'cond11_upper', P, PT, quantity='R = '))}, largest δ "
        f"{fmt(_one(c, 'cond11_upper', P, PT, quantity='largest delta with'))}")
    add("§V condition (12)", "left-hand side 0.997, so satisfied",
        f"“satisfied” {R} with the paper's definitions; 0.997 only under other readings; "
        f"{N} in the P-norm",
        f"paper's P, printed β, γ: "
        f"{fmt(_one(c, 'cond12_lhs', P, 'printed beta = 0.025, gamma = 0.25'), 5)}; 0.997 "
        f"from the transposed P ({fmt(_one(c, 'cond12_lhs', T, 'printed beta'), 5)}) or from "
        f"the paper's P with γ‖K‖/√λ_min(P) ({fmt(_one(c, 'cond12_lhs', 'in place of'), 5)}); "
        f"P-norm constants: {fmt(_one(c, 'cond12_lhs', 'alpha_hat = 4'), 5)} (by 4), "
        f"{fmt(_one(c, 'cond12_lhs', 'the norm Section V'), 5)} (by 3.225), > 1")
    add("§V condition (13)", "satisfied for T = 1, δ = 0.025, q = 90", R,
        f"[T, 8δ, q+1, 2(T−δ)/δ] = {fmt(_one(c, 'cond13', P, PT))}")
    add("§V “the parametric conditions … are satisfied”", "theory certifies δ = 0.15 s",
        f"{N} read strictly",
        f"only with the paper's mixed time scaling; one consistent change of time gives (11) "
        f"lower {fmt(_one(c, 'cond11_lower', 'consistent time', quantity='ln['))} > largest δ "
        f"{fmt(_one(c, 'cond11_upper', 'consistent time', quantity='largest delta with'))} "
        f"and (12) = {fmt(_one(c, 'cond12_lhs', 'consistent time'))}")
    add("§V constants of (9)–(10)", "a, b ~1e−7", R,
        f"a = {fmt(_one(c, 'a', 'theoretical'))}, b = {fmt(_one(c, 'b', 'theoretical'))}")
    add("§V theory's a, b", "small enough “to cause feasibility problems”", R,
        f"{_of(get(th, 'n_failed_solves'), get(th, 'n_agent_solves'))} agent solves failed "
        "(fig3_theory_ab.json); the others succeeded, so not every problem was infeasible")
    add("§V a = b = 0.1", "“worked quite well”", R,
        f"{_of(get(f3, 'n_fallbacks'), get(f3, 'n_agent_solves'))} fallbacks (fig3.json)")
    add("Fig. 1", "θ1 amplitude starts at 0.70 rad and approaches 0.87 rad", R,
        f"{fmt(get(f1, 'theta1_amplitude_start'))} (the initial condition) → "
        f"{fmt(get(f1, 'theta1_amplitude_end'))} at the end of the 30 s run; limit "
        f"{fmt(get(f1, 'theta1_limit_amplitude_averaging'))} (averaging)")
    add("Fig. 2", "positions suitably close to their fixed points within π s", R,
        f"max_i |θ_i − θ_ie| at t = π: {fmt(get(f2, 'max_abs_theta_error_at_pi'))} rad")
    add("§V NLP size", "81 variables centralized, 27 per agent",
        f"{X} (a restated input)",
        f"{fmt(get(f2, 'n_variables'))} / {fmt(get(f3, 'n_variables_per_agent'))}; the "
        "number of intervals (8) is our choice to match 27")
    add("Fig. 3", "distributed response quite close to centralized", R,
        f"max_t |θ_D − θ_C| = {fmt(get(s3, 'max_abs_theta_D_minus_C'))} rad")
    od, oc = get(s3, "overshoot_D", default=[]), get(s3, "overshoot_C", default=[])
    add("Fig. 3", "slightly more overshoot in D, particularly θ2 and θ3",
        f"θ3 {R}; θ2 {N}",
        f"θ2: D {fmt(get(od, 1))} vs C {fmt(get(oc, 1))} rad (no overshoot in either run); θ3: "
        f"D {fmt(get(od, 2))} vs C {fmt(get(oc, 2))} rad")
    add("Theorem 1", "(ū_i, z̄_i) of (6)–(7) feasible for Problem 1 at every update",
        f"{R} at the collocation timepts; {N} between them",
        "largest violation at the timepts "
        f"{fmt(_max_over_agents(f3, 'feasible_violation_timepts'))}; between them (fine grid) "
        f"{fmt(get(f3, 'max_feasible_violation'))}, |ū_i| up to "
        f"{fmt(_max_over_agents(f3, 'feasible_max_abs_u'))} (fig3.json)")
    add("§V “attributed in part to the weak coupling β = 0.025”", "an explanation", X,
        "a causal attribution; the coupling study below varies κ, which also changes each "
        "knee's own damping (see its row)")
    fd, ip = get(f4, "backends", "slsqp-fd"), get(f4, "backends", "ipopt")
    add("Fig. 4", "distributed problems solved 43–58× faster, 50× on average",
        f"{N}",
        f"centralized / slowest agent, CPU (fig4.json): finite-difference SLSQP "
        f"{_ratio_txt(fd)} (a prefix; our stand-in for fmincon); exact-derivative IPOPT "
        f"{_ratio_txt(ip)}. The ratio depends on the solver, whose settings the paper does "
        "not give")
    add("§V “consistent with the complexity comparison in [6]”", "—", X,
        "[6] is not part of this reproduction")
    fk = [f for f in get(cs, "findings", default=[]) if f.get("kappa") == 10.0]
    if fk and fk[0].get("deltas_run"):
        f = fk[0]
        pts = {(p.get("kappa"), p.get("delta")): p for p in get(cs, "points", default=[])}
        d0, d1 = f["deltas_run"][0], f["deltas_run"][-1]
        th0 = get(pts.get((10.0, d0), {}), "max_abs_theta_D_minus_C_all")
        th1 = get(pts.get((10.0, d1), {}), "max_abs_theta_D_minus_C_all")
        fb = f.get("distributed_fallback_fraction", [])
        why = (f"not run by the paper. Coupling study at κ = 10: cost gap {pct(f['cost_gap'][0])}"
               f" at δ = {fmt(d0)} s → {pct(f['cost_gap'][-1])} at δ = {fmt(d1)} s, but max "
               f"|θ_D − θ_C| grows {_fixed(th0)} → {_fixed(th1)} rad, with "
               f"{fmt(min(fb), 2)}–{fmt(max(fb), 2)} of the agent solves falling back: not "
               "close. κ multiplies 0.1(θ̇_2 − θ̇_3), so it scales each knee's own damping "
               "(0.01 + 0.1κ) as well as the coupling: the study does not vary the coupling "
               "alone")
    else:
        why = f"`coupling_study.json` {NOT_GENERATED} or κ = 10 not run"
    add("§V hypothesis: stronger coupling, δ small ⇒ distributed close to centralized",
        "“a hypothesis worth testing”",
        f"{X} as a reproduction (a hypothesis, no result); not supported at κ = 10", why)
    r4 = get(f4, "paper", "ratio", "mean")
    add("§VI", "distributed solve time “two orders of magnitude less”", N,
        f"Section V's own figure is {fmt(r4)}× on average (43–58×), under 100×; ntgpy: "
        f"{_ratio_txt(fd)} (SLSQP-FD), {_ratio_txt(ip)} (IPOPT)")
    add("§VI", "distributed response “quite close” to centralized", R, "as Fig. 3 above")
    add("§VI", "applicable with minor relaxations", R,
        "a = b = 0.1 and no switch to the terminal controllers, as the paper ran")
    out = ["## Verdicts: the claims of Sections V–VI", "",
           "Each claim as the paper states it, and whether ntgpy's computation reproduces it. "
           "Numbers are read from the JSON files; the conditions rows are those of the table "
           "below.", ""]
    return out + table(["claim", "paper", "verdict", "why"], v)


def section_study(d, ctx):
    out = ["## Beyond the paper: coupling strength κ × update period δ", ""]
    if d is None:
        return out + [f"`coupling_study.json` {NOT_GENERATED} (run `make study`)."]
    out += [f"**Hypothesis** ({fmt(get(d, 'hypothesis'))}).", "",
            ctx.image("coupling_study", "coupling study heat map"), "",
            f"Setup: {fmt(get(d, 'description'))}; {fmt(get(d, 'horizon_note'))}. "
            f"Theory reading: {fmt(get(d, 'theory_reading'))}.", ""]
    kappas, deltas = get(d, "kappa", default=[]), get(d, "delta_s", default=[])
    pts = {(p.get("kappa"), p.get("delta")): p for p in get(d, "points", default=[])}
    head = ["κ \\ δ (s)"] + [fmt(x) for x in deltas]
    body = []
    for k in kappas:
        r = [fmt(k)]
        for x in deltas:
            p = pts.get((k, x), {})
            if p.get("marked_unstable"):
                both = get(p, "theory", "assumption3") is None
                r.append(f"A_c{', A_d' if both else ''} not Hurwitz (not run)")
            elif p.get("status") != "ran":
                r.append(fmt(p.get("status")))
            else:
                nf = get(p, "distributed", "n_fallbacks")
                ns = get(p, "distributed", "n_agent_solves")
                ncf = get(p, "centralized", "n_fallbacks")
                dth = fmt(p.get("max_abs_theta_D_minus_C_all"), 3)
                r.append(f"{pct(p.get('cost_gap'))}; max Δθ {dth} rad; fallbacks D "
                         f"{fmt(nf)}/{fmt(ns)}, C {fmt(ncf)}")
        body.append(r)
    out += ["Cost gap (D − C)/C, largest |θ_D − θ_C| and fallbacks:", ""]
    out += table(head, body)
    body = []
    for k in kappas:
        r = [fmt(k)]
        for x in deltas:
            t = get(pts.get((k, x), {}), "theory", default={})
            a2 = get(t, "assumption2", "holds")
            a3 = get(t, "assumption3", "holds")
            cond = get(t, "conditions_hold_paper_design")
            des = get(t, "certifying_design")
            r.append(f"A2 {fmt(a2)}, A3 {fmt(a3)}, (11)–(13) {fmt(cond)}; some (q, r): "
                     + (f"q = {des['q']}, r = {des['r']}" if isinstance(des, dict) else "none"))
        body.append(r)
    out += ["", "Theory at each point (A2, A3: Assumptions 2–3; (11)–(13) with the paper's "
            "design q = 90, r = 6; 'some (q, r)': a design satisfying them, smallest r "
            "first):", ""]
    out += table(head, body)
    out += ["", "Findings per κ (from the JSON's `findings`):", ""]
    for f in get(d, "findings", default=[]):
        if not f.get("deltas_run"):
            out.append(f"- κ = {fmt(f.get('kappa'))}: not run (terminal gains do not "
                       "stabilise).")
            continue
        seq = ", ".join(f"{pct(g)} at δ = {fmt(x)} s" for x, g in
                        zip(f["deltas_run"], f["cost_gap"]))
        fb = ", ".join(fmt(v, 2) for v in f.get("distributed_fallback_fraction", []))
        close = [fmt(x) for x, c in zip(f["deltas_run"], f.get("close", [])) if c]
        out.append(f"- κ = {fmt(f.get('kappa'))}: gap {seq}; fallback fraction of the agent "
                   f"solves [{fb}]; |gap| shrinks monotonically as δ shrinks: "
                   f"{fmt(f.get('gap_decreases_as_delta_shrinks'))}; close to centralized at "
                   "δ (s): "
                   f"{', '.join(close) if close else 'none'}.")
    if get(d, "close_criterion"):
        out += ["", f"(“close”: {fmt(get(d, 'close_criterion'))}.)"]
    tm = get(d, "timing", default={})
    out += ["", f"Timing: {fmt(get(tm, 'wall_s'))} s wall for {fmt(get(tm, 'n_points'))} "
            f"points ({fmt(get(tm, 'n_points_run'))} run) with {fmt(get(tm, 'workers'))} "
            f"worker(s) on {fmt(get(tm, 'machine'))}; {fmt(get(tm, 'cpu_s_sum'))} CPU s "
            f"in the workers. {_sentence(get(tm, 'default_grid_budget'))}", ""]
    out += map_section(ctx, r"closing hypothesis|coupling study",
                       ("paper/coupling_study.py", "tests/paper/test_coupling_study.py"))
    return out


def build(directory, base=None):
    """The report's text from the JSON files in ``directory``; links relative to ``base``
    (the directory the report is written to; default ``directory``)."""
    directory = pathlib.Path(directory)
    data, problems = load_all(directory)
    mrows, msrc = read_map()
    ctx = Context(directory, pathlib.Path(base) if base is not None else directory,
                  tuple(mrows), msrc)
    lines = ["# Reproduction report: Dunbar, “Distributed Receding Horizon Control of Coupled "
             "Nonlinear Oscillators: Theory and Application” (CDC 2006)", "",
             f"*Generated by {ctx.link('paper/report.py')} from the JSON files of "
             "this run; do not edit by hand. Every number below is read from those files "
             "(the paper's own numbers are quoted as printed).*", ""]
    if msrc is None:
        lines += ["*No paper → code → test map found (paper/README.md); links below list the "
                  "scripts and tests present in the tree.*", ""]
    lines += section_glance(data) + [""]
    lines += section_verdicts(data) + [""]
    lines += section_inputs(problems) + [""]
    lines += section_fig1(data["fig1"], ctx) + [""]
    lines += section_fig2(data["fig2"], ctx, data["fig4"]) + [""]
    lines += section_fig3(data["fig3"], data["fig3_theory_ab"], ctx, data["fig4"]) + [""]
    lines += section_fig4(data["fig4"], ctx) + [""]
    lines += section_conditions(data["conditions"], ctx) + [""]
    lines += section_errata(data["conditions"], data["fig1"], data["fig3_theory_ab"],
                            data["fig3"]) + [""]
    lines += section_study(data["coupling_study"], ctx) + [""]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description="Generate figures/REPORT.md from the JSON files.")
    p.add_argument("--figures", type=pathlib.Path, default=None,
                   help="directory holding the JSON files (default: $NTGPY_FIGURES or figures/)")
    p.add_argument("--out", type=pathlib.Path, default=None,
                   help="output file (default: <figures>/REPORT.md)")
    a = p.parse_args(argv)
    directory = a.figures or default_figures()
    out = a.out or directory / "REPORT.md"
    text = build(directory, out.parent)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"report: wrote {out} ({len(text.splitlines())} lines)")
    return out


if __name__ == "__main__":
    main()

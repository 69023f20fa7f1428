"""Fig. 3 of Dunbar (CDC 2006): the distributed RHC response (θ_i,D left, u_i,D right).

Runs Algorithm 1 on the three oscillators (27 coefficients per agent, a = b = 0.1 as the paper
ran, δ = 0.15 s, T = 6 s, 67 updates), initialised by the centralized solve at t_0
(Assumption 4); compares it with the centralized run of Fig. 2; then runs again with the
theory's constants a, b ≈ 1e−7 of constraints (9)–(10). Writes ``figures/fig3.png``,
``figures/fig3.json``, ``figures/compare.png`` and ``figures/fig3_theory_ab.json``.
"""

from __future__ import annotations

import sys

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import figure_path, write_json  # noqa: E402
from fig2_centralized import N_UPDATES, closed_loop_json, plot_response  # noqa: E402

from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402


def distributed_json(res):
    data = closed_loop_json(res)
    data["n_variables_per_agent"] = int(cr.PAPER_COLLOCATION.basis().ncoef)
    solved = [u for u in res.updates if u.kind == "solve"]   # update 0 applies the initial plan
    data["updates"] = [{"t": float(u.t), "agents": [r.as_dict() for r in u.agents]}
                       for u in solved]
    recs = [r for u in solved for r in u.agents]
    data["n_agent_solves"] = len(recs)
    data["n_fallbacks"] = res.n_fallbacks
    data["max_feasible_violation"] = max(r.feasible_violation for r in recs)
    data["max_feasible_violation_timepts"] = max(r.feasible_violation_timepts for r in recs)
    data["agent_solve_wall_s_median"] = float(np.median([r.solve_wall_s for r in recs]))
    return data


def plot_compare(cen, dis, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(cen["t"])
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True, constrained_layout=True)
    for i in range(3):
        c = f"C{i}"
        axes[0, 0].plot(t, np.rad2deg(cen["theta"][i]), color=c, label=fr"$\theta_{{{i+1},C}}$")
        axes[0, 0].plot(t, np.rad2deg(dis["theta"][i]), color=c, ls="--",
                        label=fr"$\theta_{{{i+1},D}}$")
        axes[1, 0].plot(t, np.rad2deg(np.subtract(dis["theta"][i], cen["theta"][i])), color=c,
                        label=fr"$\theta_{{{i+1},D}} - \theta_{{{i+1},C}}$")
        axes[0, 1].plot(t, cen["u"][i], color=c, label=fr"$u_{{{i+1},C}}$")
        axes[0, 1].plot(t, dis["u"][i], color=c, ls="--", label=fr"$u_{{{i+1},D}}$")
        axes[1, 1].plot(t, np.subtract(dis["u"][i], cen["u"][i]), color=c,
                        label=fr"$u_{{{i+1},D}} - u_{{{i+1},C}}$")
    axes[0, 0].set(ylabel="angle (deg)",
                   title="positions: centralized (solid), distributed (dashed)")
    axes[1, 0].set(xlabel="time (s)", ylabel="difference (deg)")
    axes[0, 1].set(ylabel="torque", title="controls")
    axes[1, 1].set(xlabel="time (s)", ylabel="difference")
    for ax in axes.ravel():
        ax.legend(fontsize=7, ncol=2)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    init = cr.initial_solve()
    cen_res = cr.run_centralized(n_updates=N_UPDATES)
    dis_res = cr.run_distributed(n_updates=N_UPDATES, initial=init)
    cen, dis = closed_loop_json(cen_res), distributed_json(dis_res)
    th_e = oc.equilibrium(3)[0::2]
    diff = np.abs(np.subtract(dis["theta"], cen["theta"]))
    dis["summary"] = {
        "max_abs_theta_D_minus_C": diff.max(axis=1),
        "overshoot_D": cr.overshoot(dis["theta"], th_e),
        "overshoot_C": cr.overshoot(cen["theta"], th_e),
        "closed_loop_cost_D": dis["closed_loop_cost"],
        "closed_loop_cost_C": cen["closed_loop_cost"],
        "closed_loop_cost_total_D": float(np.sum(dis["closed_loop_cost"])),
        "closed_loop_cost_total_C": float(np.sum(cen["closed_loop_cost"])),
        "paper_claim": "distributed close to centralized, slightly more overshoot in θ2, θ3",
    }
    write_json("fig3", dis)
    plot_response(dis, figure_path("fig3"), "D", "Distributed RHC")
    plot_compare(cen, dis, figure_path("compare"))
    s = dis["summary"]
    print(f"fig3: {dis['n_agent_solves']} agent solves, {dis['n_fallbacks']} fallbacks, "
          f"median agent solve {dis['agent_solve_wall_s_median']*1e3:.1f} ms, run "
          f"{dis_res.wall_s:.1f} s; max|θD−θC| = {np.round(s['max_abs_theta_D_minus_C'], 4)} rad;"
          f" overshoot D {np.round(s['overshoot_D'], 4)} vs C {np.round(s['overshoot_C'], 4)};"
          f" cost D {s['closed_loop_cost_total_D']:.3f} vs C {s['closed_loop_cost_total_C']:.3f};"
          f" max feasible-pair violation {dis['max_feasible_violation']:.3g}")
    # the theory's constants: the paper reports feasibility problems
    a, b = cr.theory_constraint_constants()
    th_res = cr.run_distributed(n_updates=N_UPDATES, initial=init, options=DistributedOptions(
        deviation_bound=a, consistency_bound=b))
    th = distributed_json(th_res)
    solved = [u for u in th_res.updates if u.kind == "solve"]
    recs = [r for u in solved for r in u.agents]
    th["a"], th["b"] = a, b
    th["n_failed_solves"] = sum(not r.success for r in recs)
    th["failed_by_agent"] = [sum(not u.agents[i].success for u in solved) for i in range(3)]
    th["status_counts"] = {str(k): int(v) for k, v in zip(*np.unique(
        [r.status for r in recs], return_counts=True))}
    th["what_the_loop_did"] = ("each failed agent solve applied the agent's feasible control "
                               "ū_i of eq. (7) (Theorem 1) and the run continued")
    th["max_abs_theta_D_minus_C"] = np.abs(np.subtract(th["theta"], cen["theta"])).max(axis=1)
    write_json("fig3_theory_ab", th)
    print(f"fig3 (theory a={a:.3g}, b={b:.3g}): {th['n_failed_solves']} of {len(recs)} agent "
          f"solves failed (by agent {th['failed_by_agent']}), statuses {th['status_counts']}; "
          f"max|θD−θC| = {np.round(th['max_abs_theta_D_minus_C'], 4)}")


if __name__ == "__main__":
    main()

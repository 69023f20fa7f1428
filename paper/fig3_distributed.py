"""Fig. 3 of Dunbar (CDC 2006): the distributed RHC response (θ_i,D left, u_i,D right).

Runs Algorithm 1 on the three oscillators (27 coefficients per agent, a = b = 0.1 as the paper
ran, δ = 0.15 s, T = 6 s, 67 updates), initialised by the centralized solve at t_0
(Assumption 4); compares it with the centralized run of Fig. 2; then runs again with the
theory's constants a, b ≈ 1e−7 of constraints (9)–(10). Writes ``figures/fig3.png``,
``figures/fig3.json``, ``figures/compare.png``, ``figures/fig3_assumed.png`` (one agent's
assumed trajectories of eq. (4)), ``figures/fig3_theory_ab.json`` and
``figures/fig3_theory_ab.png`` (that run, its failed solves marked). Solve times go to the
git-ignored ``figures/timing/`` (see ``_common.py``).
"""

from __future__ import annotations

import sys

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import figure_path, save_figure, write_json  # noqa: E402
from fig2_centralized import N_UPDATES, closed_loop_json, plot_response  # noqa: E402

from ntgpy.closed_loop import run  # noqa: E402
from ntgpy.distributed import DistributedOptions  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402
from ntgpy.plot import PlanRecorder, plot_assumed, plot_closed_loop  # noqa: E402

ASSUMED_AGENT = 1   # θ2's oscillator (0-based), where D and C differ most
ASSUMED_UPDATES = (1, 2, 4, 7, 12)   # t_k = 0.15 ... 1.8 s, the transient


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


def plot_compare(cen, dis, cen_res, dis_res, path):
    """Centralized (solid) and distributed (dashed) runs over each other, and D − C."""
    import matplotlib.pyplot as plt

    t = np.asarray(cen["t"])
    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True, constrained_layout=True)
    top = {"states": axes[0, 0], "inputs": axes[0, 1]}
    deg = (lambda z, xe=oc.equilibrium(3): np.rad2deg(z[0::2] + xe[0::2, None]))
    for res, mark, ls in ((cen_res, "C", "-"), (dis_res, "D", "--")):
        plot_closed_loop(res, state_map=deg, axes=top, line_kw={"ls": ls},
                         state_labels=[fr"$\theta_{{{i+1},{mark}}}$" for i in range(3)],
                         input_labels=[fr"$u_{{{i+1},{mark}}}$" for i in range(3)])
    for i in range(3):
        c = f"C{i}"
        axes[1, 0].plot(t, np.rad2deg(np.subtract(dis["theta"][i], cen["theta"][i])), color=c,
                        label=fr"$\theta_{{{i+1},D}} - \theta_{{{i+1},C}}$")
        axes[1, 1].plot(t, np.subtract(dis["u"][i], cen["u"][i]), color=c,
                        label=fr"$u_{{{i+1},D}} - u_{{{i+1},C}}$")
    axes[0, 0].set(ylabel="angle (deg)",
                   title="positions: centralized (solid), distributed (dashed)")
    axes[1, 0].set(xlabel="time (s)", ylabel="difference (deg)")
    axes[0, 1].set(ylabel="torque", title="controls")
    axes[1, 1].set(xlabel="time (s)", ylabel="difference")
    for ax in axes.ravel():
        ax.legend(fontsize=7, ncol=2)
    save_figure(fig, path, dpi=110)


def plot_theory_ab(res, a, b, path):
    """The run with the theory's a, b: closed loop, iterations, each failed solve marked."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 2)
    axd = {"states": fig.add_subplot(grid[0, 0]), "inputs": fig.add_subplot(grid[0, 1]),
           "iterations": fig.add_subplot(grid[1, :])}
    plot_closed_loop(res, state_map=lambda z, xe=oc.equilibrium(3): np.rad2deg(
        z[0::2] + xe[0::2, None]), axes=axd,
        state_labels=[fr"$\theta_{{{i + 1},D}}$" for i in range(3)],
        input_labels=[fr"$u_{{{i + 1},D}}$" for i in range(3)])
    for line in axd["iterations"].get_lines():   # agents 1-based, as in the paper
        if line.get_gid() == "iterations":
            line.set_label(f"agent {int(line.get_label().split()[-1]) + 1}")
    axd["iterations"].legend(fontsize=8, ncol=2)
    axd["states"].set(xlabel="time (s)", ylabel="angle (deg)", title="positions")
    axd["inputs"].set(xlabel="time (s)", ylabel="torque (rad/s²)", title="controls")
    axd["iterations"].set(xlabel="update time $t_k$ (s)", ylabel="IPOPT iterations",
                          title="each agent's iterations; a failed solve applies ū_i of "
                                "eq. (7) (Theorem 1)")
    fig.suptitle(f"Distributed RHC with the theory's constants a = {a:.3g}, b = {b:.3g} of "
                 "(9)–(10) (vertical lines: updates where an agent fell back)", fontsize=10)
    save_figure(fig, path, dpi=110)


def plot_assumed_agent(res, coupled, history, agent, path):
    """Algorithm 1 for one agent: assumed ẑ_i (eq. (4)), predicted z_i^p and closed loop."""
    i = agent + 1
    fig, axd = plot_assumed(res, coupled, agent, history, updates=ASSUMED_UPDATES,
                            figsize=(10, 7.5), state_labels=[
        fr"$z_{{{i},1}} = \theta_{i} - \theta_{{{i}e}}$ (rad)",
        fr"$z_{{{i},2}} = \dot\theta_{i}$ (rad/s)"])
    axd["gap"].set(xlabel="time, update time $t_k$ (s)", ylabel=r"$\|\cdot\|_{P_%d}$" % i,
                   yscale="log", xlim=(res.time[0], res.time[-1]))
    fig.suptitle(f"Algorithm 1, agent {i} (a = b = 0.1): the assumed trajectory its neighbours "
                 r"use, $\hat z_%d(\cdot; t_k)$ of eq. (4), against its prediction and the "
                 "closed loop" % i, fontsize=10)
    save_figure(fig, path, dpi=110)


def main():
    init = cr.initial_solve()
    cen_res = cr.run_centralized(n_updates=N_UPDATES)
    # cr.run_distributed, with the agents' plans kept for the assumed-trajectory figure
    recorder = PlanRecorder(cr.distributed_rhc(initial=init))
    dis_res = run(recorder, oc.plant_z(oc.PAPER_CHAIN), oc.PAPER_CHAIN.z0(), n_updates=N_UPDATES)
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
    plot_response(dis_res, figure_path("fig3"), "D", "Distributed RHC")
    plot_compare(cen, dis, cen_res, dis_res, figure_path("compare"))
    plot_assumed_agent(dis_res, recorder.coupled, recorder.history, ASSUMED_AGENT,
                       figure_path("fig3_assumed"))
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
    plot_theory_ab(th_res, a, b, figure_path("fig3_theory_ab"))
    print(f"fig3 (theory a={a:.3g}, b={b:.3g}): {th['n_failed_solves']} of {len(recs)} agent "
          f"solves failed (by agent {th['failed_by_agent']}), statuses {th['status_counts']}; "
          f"max|θD−θC| = {np.round(th['max_abs_theta_D_minus_C'], 4)}")


if __name__ == "__main__":
    main()

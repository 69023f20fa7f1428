"""Fig. 2 of Dunbar (CDC 2006): the centralized RHC response (θ_i,C left, u_i,C right).

Runs the paper's centralized problem (81 spline coefficients, 121 timepts, T = 6 s,
δ = 0.15 s, 67 updates ≈ 10 s) with IPOPT and writes ``figures/fig2.png`` and
``figures/fig2.json``. All computation is in :mod:`ntgpy`; this script only plots and saves.
"""

from __future__ import annotations

import sys

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import figure_path, save_figure, write_json  # noqa: E402

from ntgpy.closed_loop import closed_loop_cost  # noqa: E402
from ntgpy.models import chain_rhc as cr  # noqa: E402
from ntgpy.models import oscillator_chain as oc  # noqa: E402
from ntgpy.models import chain_linear as cl  # noqa: E402
from ntgpy.plot import plot_closed_loop  # noqa: E402

N_UPDATES = 67


def closed_loop_json(res, setup=oc.PAPER_CHAIN):
    """The closed loop of a run as the figure JSON's common keys."""
    xe = oc.equilibrium(setup.n_agents, setup.params)
    z, u = res.states, res.inputs
    theta = z[0::2] + xe[0::2, None]
    cost = closed_loop_cost(res.time, cr.stage_costs(z, u, cl.chain_data(setup)))
    return {"t": res.time, "theta": theta, "theta_dot": z[1::2], "u": u,
            "theta_e": xe[0::2], "closed_loop_cost": cost,
            "max_abs_u_between_timepts": float(max(res.max_abs_input)),
            "max_abs_u_between_timepts_per_input": res.max_abs_input,
            "n_fallbacks": res.n_fallbacks, "run_wall_s": res.wall_s}


def plot_response(res, path, label, title, setup=oc.PAPER_CHAIN):
    """The paper's layout: positions θ_i (degrees, fixed points dashed) left, controls right,
    drawn by :func:`ntgpy.plot.plot_closed_loop`."""
    import matplotlib.pyplot as plt

    xe = oc.equilibrium(setup.n_agents, setup.params)
    n = setup.n_agents
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    plot_closed_loop(res, state_map=lambda z: np.rad2deg(z[0::2] + xe[0::2, None]),
                     state_labels=[fr"$\theta_{{{i + 1},{label}}}$" for i in range(n)],
                     input_labels=[fr"$u_{{{i + 1},{label}}}$" for i in range(n)],
                     axes={"states": ax1, "inputs": ax2})
    for i, line in enumerate(ax1.get_lines()[:n]):
        ax1.axhline(np.rad2deg(xe[2 * i]), color=line.get_color(), ls="--", lw=0.8)
    ax1.set(xlabel="time (s)", ylabel="angle (deg)", title=f"{title}: positions "
            "(dashed: fixed points)")
    ax2.set(xlabel="time (s)", ylabel="torque (rad/s²)", title=f"{title}: controls "
            r"($|u_i| \leq 1$ dotted)")
    save_figure(fig, path, dpi=120)


def main():
    res = cr.run_centralized(n_updates=N_UPDATES)
    data = closed_loop_json(res)
    data.update(
        n_variables=res.updates[0].coefs.size,
        n_updates=len(res.updates),
        solver="ipopt",
        updates=[{k: v for k, v in u.as_dict().items()
                  if k in ("t", "cost", "iterations", "solve_wall_s", "solve_cpu_s", "status",
                           "success", "fallback")} for u in res.updates],
        solve_wall_s_median=float(np.median([u.solve_wall_s for u in res.updates])),
        paper_claim="positions suitably close to their fixed points within a half-period (π s)",
        max_abs_theta_error_at_pi=float(np.max(np.abs(
            (np.asarray(data["theta"]) - np.asarray(data["theta_e"])[:, None])[
                :, np.searchsorted(res.time, np.pi)]))),
    )
    write_json("fig2", data)
    plot_response(res, figure_path("fig2"), "C", "Centralized RHC")
    print(f"fig2: {len(res.updates)} updates, "
          f"median solve {data['solve_wall_s_median']*1e3:.1f} ms,"
          f" run {res.wall_s:.2f} s, max|θ−θe| at π = {data['max_abs_theta_error_at_pi']:.4f} rad,"
          f" max|u| between timepts = {data['max_abs_u_between_timepts']:.4f},"
          f" closed-loop cost = {np.round(data['closed_loop_cost'], 3).tolist()}")


if __name__ == "__main__":
    main()

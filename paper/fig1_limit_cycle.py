"""Fig. 1: open-loop limit cycle of the walking-robot oscillators (Section V).

Open-loop (u = 0) response from theta = (40, 3, -3) deg with zero
velocities, 30 s, under the switching gait parameters (integrated exactly
across the switches at every k*pi), with the harmonic-balance
approximation theta_i^c dashed.  Writes ``figures/fig1.png`` and
``figures/fig1.json``.

Run ``MPLBACKEND=Agg python paper/fig1_limit_cycle.py``.
"""

from __future__ import annotations

import json
import math
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "paper"))
from _common import save_figure  # noqa: E402

from ntgpy.models import walking_robot as wr  # noqa: E402

from ntgpy.models import walking_robot_linear as wl  # noqa: E402

FIGURES = ROOT / "figures"
T_FINAL = 30.0
N_POINTS = 1501          # 0.02 s grid


def compute(t_final=T_FINAL, n_points=N_POINTS):
    """Simulation and harmonic balance, as the dict written to fig1.json."""
    resp = wr.simulate_open_loop(wl.PAPER.theta0_deg, t_final,
                                 n_points=n_points)
    t, theta = resp.t, resp.theta
    theta_c = wr.harmonic_balance(t)
    end = resp.theta1_amplitude(2.0 * math.pi)
    return {
        "t": t.tolist(),
        "theta": theta.tolist(),
        "theta_c": theta_c.tolist(),
        "theta1_amplitude_start": float(abs(theta[0, 0])),
        "theta1_amplitude_end": end,
        "theta1_half_cycle_peaks": np.abs(resp.theta1_extrema).tolist(),
        "theta1_half_cycle_peak_times": resp.t_extrema.tolist(),
        "theta1_limit_amplitude_averaging": 2.0 / math.sqrt(5.25),
        "units": "rad, s",
        "initial_condition_deg": list(wl.PAPER.theta0_deg),
    }


def plot(data, path):
    import matplotlib.pyplot as plt

    t = np.asarray(data["t"])
    theta = np.asarray(data["theta"])
    theta_c = np.asarray(data["theta_c"])
    colors = ("tab:blue", "tab:red", "tab:green")
    fig, ax = plt.subplots(figsize=(9.0, 4.8), constrained_layout=True)
    for k in range(1, int(t[-1] / math.pi) + 1):
        ax.axvline(k * math.pi, color="0.88", lw=0.8, zorder=0)
    for i in range(3):
        ax.plot(t, theta[i], color=colors[i], lw=1.6,
                label=rf"$\theta_{i + 1}$")
        ax.plot(t, theta_c[i], color=colors[i], lw=1.1, ls="--",
                label=rf"$\theta_{i + 1}^c$ (harmonic balance)")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("angle [rad]")
    ax.set_xlim(t[0], t[-1])
    ax.set_title(r"Fig. 1: open-loop limit cycle from $\theta(0)$ = (40, 3, "
                 r"$-3$)$^\circ$, $\dot\theta(0) = 0$; gait switches every "
                 r"$\pi$ s (grey)")
    ax.legend(ncol=3, fontsize=9, loc="lower center",
              bbox_to_anchor=(0.5, -0.32))
    ax.grid(alpha=0.3)
    save_figure(fig, path, dpi=130)


def main():
    FIGURES.mkdir(parents=True, exist_ok=True)
    data = compute()
    (FIGURES / "fig1.json").write_text(json.dumps(data) + "\n")
    plot(data, FIGURES / "fig1.png")
    print(f"theta1 amplitude: {data['theta1_amplitude_start']:.4f} rad at t = 0"
          f" -> {data['theta1_amplitude_end']:.4f} rad over the last 2 pi "
          f"(published 0.70 -> 0.87; averaging limit "
          f"{data['theta1_limit_amplitude_averaging']:.4f})")


if __name__ == "__main__":
    main()

"""figures/fig4.json (Fig. 4) is self-consistent: its ratios follow from its per-update times.

Timing values themselves are benchmarks (make bench), not tested; this checks the figure's
bookkeeping, so a script change that mislabels or misaggregates times is caught.
"""

import json
from pathlib import Path

import numpy as np
import pytest

FIG4 = Path(__file__).resolve().parents[2] / "figures" / "fig4.json"


@pytest.fixture(scope="module")
def fig4():
    return json.loads(FIG4.read_text())


def test_backends_present(fig4):
    assert set(fig4["backends"]) == {"slsqp-fd", "ipopt"}
    assert fig4["backends"]["ipopt"]["centralized"]["n_variables"] == 81
    assert fig4["backends"]["ipopt"]["agents"]["n_variables"] == 27


@pytest.mark.parametrize("backend", ["slsqp-fd", "ipopt"])
def test_ratios_follow_from_times(fig4, backend):
    b = fig4["backends"][backend]
    cen = np.asarray(b["centralized"]["cpu_s"])
    ag = np.asarray(b["agents"]["cpu_s"], dtype=float)      # (updates, agents)
    idx = np.asarray(b["agents"]["update_index"])
    ratio = cen[idx] / ag.max(axis=1)   # centralized vs the slowest agent (in parallel)
    r = b["ratio_cpu"]
    np.testing.assert_allclose(r["per_update"], ratio, rtol=1e-12)
    assert r["min"] == pytest.approx(ratio.min()) and r["max"] == pytest.approx(ratio.max())
    assert r["mean"] == pytest.approx(ratio.mean())
    assert all(b["centralized"]["success"]) and b["agents"]["n_fallbacks"] == 0

"""figures/fig4.json (Fig. 4) is self-consistent: its ratios follow from its per-update times.

Timing values themselves are benchmarks (make bench), not tested; this checks the figure's
bookkeeping, so a script change that mislabels or misaggregates times is caught.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
FIG4 = ROOT / "figures" / "fig4.json"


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


def test_paper_attribution(fig4):
    # issue 11: the paper says fmincon and cputime, nothing about finite differences
    assert fig4["paper"]["clock"] == "MATLAB cputime"
    assert "finite" not in fig4["paper"]["solver"] and "fmincon" in fig4["paper"]["solver"]


def test_png_from_the_json_labels_the_prefix_and_fits(fig4, tmp_path, monkeypatch):
    # the plot of the committed JSON: every title inside the image (the right one was
    # clipped), the SLSQP-FD column marked as a prefix, the ratios of the JSON quoted
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    spec = importlib.util.spec_from_file_location("paper_fig4_timing",
                                                  ROOT / "paper" / "fig4_timing.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    saved = []
    real = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda fig, *a, **k: (saved.append(fig), real(fig, *a, **k)))
    script.plot(fig4, tmp_path / "fig4.png")
    (fig,) = saved
    renderer = FigureCanvasAgg(fig).get_renderer()    # pyplot closed the figure
    box = fig.bbox
    titles = [ax.title for ax in fig.axes] + [fig._suptitle]
    for t in titles:
        ext = t.get_window_extent(renderer)
        assert box.x0 <= ext.x0 and ext.x1 <= box.x1 and ext.y1 <= box.y1, t.get_text()
    top, bottom = fig.axes[0], fig.axes[2]     # slsqp-fd column (axes row-major: 2 x 2)
    b = fig4["backends"]["slsqp-fd"]
    assert b["closed_loop"] == "prefix"
    n = b["n_updates"]
    assert f"first {n} of 67 updates only" in top.get_title()
    assert f"first {n} of 67 updates only" in bottom.get_title()
    r = b["ratio_cpu"]
    assert f"{r['min']:.1f}–{r['max']:.1f}×, mean {r['mean']:.1f}×" in bottom.get_title()
    assert "all 67 updates" in fig.axes[1].get_title()

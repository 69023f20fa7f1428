"""paper/fig1_limit_cycle.py: data written to fig1.json and the figure."""

import importlib.util
import json
import math
import pathlib

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def script():
    path = ROOT / "paper" / "fig1_limit_cycle.py"
    spec = importlib.util.spec_from_file_location("paper_fig1_limit_cycle",
                                                  path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def data(script):
    return script.compute()


def test_fig1_data(data):
    t = np.asarray(data["t"])
    assert t[0] == 0.0 and t[-1] == 30.0
    assert np.shape(data["theta"]) == (3, t.size)
    assert np.shape(data["theta_c"]) == (3, t.size)
    np.testing.assert_allclose(np.asarray(data["theta"])[:, 0],
                               np.radians([40.0, 3.0, -3.0]), atol=1e-15)
    # published "0.70 -> 0.87": the start matches to +-0.005; at 30 s the
    # amplitude is 0.859, still below the limit 2/sqrt(5.25) = 0.873 that the
    # printed 0.87 describes
    assert data["theta1_amplitude_start"] == pytest.approx(0.70, abs=0.005)
    assert 0.85 < data["theta1_amplitude_end"] < 2 / math.sqrt(5.25)
    assert abs(data["theta1_amplitude_end"] - 0.87) > 0.005
    # regression: measured 0.8586938 (refined extremum, not the grid); DOP853 at
    # rtol 1e-7 or RK45 at 1e-8 move it by <= 1.2e-9, so 1e-6 is a ~1000x margin
    assert data["theta1_amplitude_end"] == pytest.approx(0.8586938, abs=1e-6)
    peaks = np.asarray(data["theta1_half_cycle_peaks"])
    assert np.all(np.diff(peaks) > 0)
    assert len(peaks) == len(data["theta1_half_cycle_peak_times"])
    json.dumps(data)


def test_fig1_png(script, data, tmp_path, monkeypatch):
    # the figure shows the data: three simulated angles and their harmonic balance
    # (dashed), gait switches every pi s, the paper's initial condition in the title
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.figure
    import matplotlib.image

    saved = []
    real = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig",
                        lambda fig, *a, **k: (saved.append(fig), real(fig, *a, **k)))
    path = tmp_path / "fig1.png"
    script.plot(data, path)
    (fig,) = saved
    (ax,) = fig.axes
    solid = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-" and
             len(ln.get_xdata()) == len(data["t"])]
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(solid) == len(dashed) == 3
    for i in range(3):
        np.testing.assert_array_equal(solid[i].get_ydata(), data["theta"][i])
        np.testing.assert_array_equal(dashed[i].get_ydata(), data["theta_c"][i])
    switches = [ln.get_xdata()[0] for ln in ax.get_lines() if len(ln.get_xdata()) == 2]
    np.testing.assert_allclose(switches, math.pi * np.arange(1, 10))
    assert "(40, 3, $-3$)" in ax.get_title()
    img = matplotlib.image.imread(path)
    assert img.shape[:2] == (624, 1170)          # 9 x 4.8 in at 130 dpi
    assert img[..., :3].std() > 0.05             # not blank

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
    peaks = np.asarray(data["theta1_half_cycle_peaks"])
    assert np.all(np.diff(peaks) > 0)
    assert len(peaks) == len(data["theta1_half_cycle_peak_times"])
    json.dumps(data)


def test_fig1_png(script, data, tmp_path):
    path = tmp_path / "fig1.png"
    script.plot(data, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

"""`make figures` leaves the tree clean when only timings changed (issue 15, item 6).

The committed figure data hold no clock reading (paper/_common.py moves them to the git-ignored
figures/timing/), and a PNG's bytes depend on the drawing only (no version or date metadata).
"""

import importlib.util
import json
import pathlib

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def common():
    spec = importlib.util.spec_from_file_location("paper_common", ROOT / "paper" / "_common.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _keys(obj):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield k
            yield from _keys(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _keys(v)


@pytest.mark.parametrize("name", ["fig1", "fig2", "fig3", "fig3_theory_ab", "conditions"])
def test_committed_figure_data_hold_no_timing(common, name):
    data = json.loads((ROOT / "figures" / f"{name}.json").read_text())
    found = set(_keys(data)) & common.TIMING_KEYS
    assert not found, f"figures/{name}.json holds timings {sorted(found)}"


def test_split_timing_moves_the_clock_readings_and_keeps_the_rest(common):
    data = {"theta": [1.0, 2.0], "run_wall_s": 3.0,
            "updates": [{"t": 0.0, "solve_wall_s": 0.1, "agents": [{"cost": 1.0,
                                                                   "solve_cpu_s": 0.2}]},
                        {"t": 0.15}]}
    kept, timed = common.split_timing(data)
    assert kept == {"theta": [1.0, 2.0], "updates": [{"t": 0.0, "agents": [{"cost": 1.0}]},
                                                     {"t": 0.15}]}
    assert timed == {"run_wall_s": 3.0, "updates": [{"solve_wall_s": 0.1,
                                                     "agents": [{"solve_cpu_s": 0.2}]}, None]}


def test_write_json_puts_timings_in_the_ignored_folder(common, tmp_path, monkeypatch):
    monkeypatch.setattr(common, "FIGURES", tmp_path)
    common.write_json("x", {"a": np.float64(1.5), "solve_wall_s": 0.25})
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": 1.5}
    assert json.loads((tmp_path / "timing" / "x.json").read_text()) == {"solve_wall_s": 0.25}
    common.write_json("y", {"wall_s": [1.0], "solve_cpu_s": 2.0}, keep_timing=True)
    assert json.loads((tmp_path / "y.json").read_text()) == {"wall_s": [1.0], "solve_cpu_s": 2.0}
    assert not (tmp_path / "timing" / "y.json").exists()
    ignored = (ROOT / ".gitignore").read_text().splitlines()
    assert "figures/timing/" in ignored


def test_png_bytes_depend_on_the_drawing_only(common, tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for k in range(2):
        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 1])
        paths.append(tmp_path / f"{k}.png")
        common.save_figure(fig, paths[-1], dpi=50)
    a, b = (p.read_bytes() for p in paths)
    assert a == b
    assert b"Software" not in a and b"Matplotlib" not in a

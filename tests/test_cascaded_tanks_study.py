"""The structures of benchmarks/bench_cascaded_tanks.py (issue 12's study): every correction is a
valid model file that reduces to Torricelli at its starting values, and the quick study on the
real records (when ../shared/data is here) keeps the README's figures."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_cascaded_tanks as study  # noqa: E402
from bench_domains import data_file  # noqa: E402


def _free_run(fm, u):
    from semidae.core.flayer.simulate import simulate

    return simulate(fm.model, u[:, None][None], fm.setup.y0, h=4.0, stages=fm.setup.stages).columns(0)["y_V"]


@pytest.mark.slow
def test_every_correction_builds_and_only_the_active_ones_change_the_start():
    """Each single correction loads as a model file and fits what it declares; at the start values
    an inactive correction (a neural term at zero, a bias of 0, a level not reached) leaves the
    free run of Torricelli unchanged to round-off, and an active one (overflow at 10 V) changes it."""
    u = np.concatenate([np.full(150, 2.0), np.full(150, 6.0)])
    nominal = _free_run(study.structure("torricelli")[0], u)
    assert nominal.max() > 10.0  # the excursion reaches the levels where overflow and saturation act
    changed = {}
    for corr in study.SINGLE:
        fm, constants, modules, delay = study.structure(corr)
        assert constants[:5] == ["k1", "k2", "k3", "k4", "offset"]
        assert set(modules) <= set(fm.model.modules)
        changed[corr] = np.max(np.abs(_free_run(fm, study.shifted(u, delay)) - nominal))
    for corr in ("u_bias", "power_upper", "power_lower", "nn_upper", "nn_lower", "nn_inflow", "nn_area1", "nn_area2", "nn_x2(x1)",
                 "nn_x2(x2)", "nn_x2(x1, x2)", "nn_x2(x2, u)", "nn_x1(x1, u)"):
        assert changed[corr] < 1e-9, corr
    for corr in ("overflow", "overflow_rate", "saturation", "x2_cap", "lag", "delay1"):
        assert changed[corr] > 1e-3, corr


def test_forward_selection_names_are_canonical():
    assert study.join(["nn_lower", "saturation", "overflow"]) == "overflow+saturation+nn_lower"
    assert study.join([]) == "torricelli"


@pytest.mark.slow
@pytest.mark.skipif(data_file() is None, reason="../shared/data/cascaded_tanks.csv is not here")
def test_quick_study_on_the_real_records():
    """--quick: Torricelli 0.644 V and overflow + saturation + neural outflows 0.242 V on the
    validation record (README), and the holdout criterion prefers the corrected structure."""
    import json

    from semidae.core.interfaces.bench import run_script

    r = run_script(Path(study.__file__), quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    rows = res["structures"]
    assert abs(rows["torricelli"]["validation_rmse_V"] - 0.644) < 0.02
    best = "overflow+saturation+nn_upper+nn_lower"
    assert res["choice"] == best and rows[best]["validation_rmse_V"] < 0.28
    assert json.dumps(res)  # one JSON object

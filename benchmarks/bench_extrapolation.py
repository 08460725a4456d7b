"""Issue 11, item 5: a law + RBF correction on the real Cascaded Tanks data, with and without the fade.

The Torricelli model (``semidae.core.models.test_problems.cascaded_tanks``) with the upper
tank's outflow √x1 a slot of x1, filled by √x1 + an RBF correction (``n`` Gaussian units over
the declared levels [0, 10] V, no smoothness penalty: the issue's unregularised case). Start:
the Torricelli optimum of ``bench_domains.py`` (k1..k4, both initial levels). Trained on the
estimation record only (the benchmark's protocol; no early stopping on the validation record),
the correction weights and both initial levels, 20 LM iterations. Reported: the visited range
of x1, the correction's extreme values over [0, 10] V, the free-run RMSE of y on the 1024
validation samples (V) for the nominal Torricelli fit, the corrected model with the fade
(``CorrectedLaw``'s default, ℓ = 0.1 × 10 V) and the same weights without it, and the
extrapolation flags of the validation run. Without the data: ``{"skipped": reason}``.
"""

from __future__ import annotations

import warnings

import numpy as np

from _common import emit
from bench_domains import arguments_and_data
from semidae.core.learning.train import Objective, Recorded, train, transfer
from semidae.core.models.description import Setup
from semidae.core.models.test_problems import cascaded_tanks
from semidae.core.modules.laws import CorrectedLaw, ExpressionLaw, NeuralModule
from semidae.core.modules.rbf import RBFNetwork

#: the Torricelli optimum found by bench_domains.py (½‖r‖² = 74492.358 at σ = 0.05 V)
TORRICELLI = {"k1": 0.0238, "k2": 0.1224, "k3": 0.0897, "k4": 0.0145}
Y0_V = (2.7251, 5.1309)


def main() -> None:
    args, _, d = arguments_and_data("extrapolation_cascaded_tanks", "8 units, 5 iterations")
    if d is None:
        return
    n_units, iterations = (8, 5) if args.quick else (16, 20)
    module = CorrectedLaw(ExpressionLaw("sqrt_level"), NeuralModule(RBFNetwork(n_units, 0.0, 10.0, output_scale=0.1)))
    model = cascaded_tanks(outflow_slot=True, slot_inputs=("x1",), module=module)
    for k, v in TORRICELLI.items():
        model.set_constant(k, v)
    setup = Setup(0.0, np.array(Y0_V), 4.0, 3, "index1", np.zeros(0), {})
    sel = model.select(modules=["upper_outflow"])
    est = Objective(model, setup, sel, [Recorded("estimation", 0.0, 4.0, d["uEst"], {"x2_V": d["yEst"]})],
                    sigma={"x2_V": 0.05}, initial_states=(0, 1))
    val = Objective(model, setup, sel, [Recorded("validation", 0.0, 4.0, d["uVal"], {"x2_V": d["yVal"]})],
                    sigma={"x2_V": 0.05}, initial_states=(0, 1))
    starts = {"validation": "estimation"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        nominal = val.errors(val.initial_theta())["x2_V"]["rmse"]
        res = train(est, max_iterations=iterations, patience=iterations)
        theta_val = transfer(est, val, res.theta, starts)
        faded = val.errors(theta_val)["x2_V"]
        flags = [{k: v for k, v in f.items() if k != "trajectory"} for _, tr in val.last_trajectories
                 for f in tr.extrapolation]
        module.fade, fade = None, module.fade
        unfaded = val.errors(theta_val)["x2_V"]
        module.fade = fade
    x = np.linspace(0.0, 10.0, 1001)[:, None]
    c = module.correction.value(x)
    emit({"benchmark": "extrapolation_cascaded_tanks", "quick": args.quick, "rbf_units": n_units,
          "iterations": res.restarts[0]["iterations"], "status": res.status,
          "estimation_rmse_V": res.train_errors["x2_V"]["rmse"],
          "validation_rmse_V": {"torricelli": nominal, "corrected_faded": faded["rmse"], "corrected_unfaded": unfaded["rmse"]},
          "visited_x1_V": res.visited_ranges["upper_outflow"]["x1"],
          "correction_min_max_over_0_10_V": [float(c.min()), float(c.max())],
          "fitted_initial_states": res.initial_states, "validation_flags": flags})


if __name__ == "__main__":
    main()

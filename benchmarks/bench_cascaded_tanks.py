"""Issue 12: which physical corrections the real Cascaded Tanks data support, chosen honestly.

Start: Torricelli (``examples/cascaded_tanks/tanks.toml`` with the plain sensor y = x2 + offset:
k1..k4 and the offset fitted, both initial levels estimated, σ = 0.05 V). A *structure* is the
start plus corrections (``+``-joined), each one of the general diagnosis's hypothesis kinds:

- ``overflow``       model-declared alternative: above x1_max the upper tank overflows, a share of
                     the overflow reaches the lower tank (x1_max, overflow_share fitted; the drain
                     rate held at 1/s); ``overflow_rate``: the same with the rate fitted too;
- ``saturation``     sensor saturation: y = min(x2 + offset, y_max), y_max fitted;
- ``x2_cap``         the lower tank overflows at its rim: x2' −= max(x2 − x2_max, 0), x2_max fitted
                     (an additive term of the x2 equation, a ramp of x2);
- ``u_bias``         control bias: the pump acts on max(u + u_bias, 0);
- ``lag``            first-order lag of the control (u_f' = (u − u_f)/τ, ln τ fitted);
- ``delay1``         control delay of one sample (4 s; the record's u shifted);
- ``power_upper``, ``power_lower``  an outflow law k x^a with the exponent fitted (a formula);
- ``nn_upper``, ``nn_lower``  neural correction (RBF, 10 centres) of the upper / lower outflow slot;
- ``nn_inflow``      neural correction of the inflow slot k4 u as a function of u (pump gain k4(u));
- ``nn_area1``, ``nn_area2``  a tank's cross-section varying with its level: the tank's whole
                     derivative times a slot 1/A(x) = 1 + RBF correction;
- ``nn_x1(a, b)``, ``nn_x2(a, b)``  additive unknown term in a state equation, a neural function
                     (MLP 2×6 tanh, starting at zero) of the drivers a, b.

Fitting: the constants (with the corrections' own parameters) by Levenberg–Marquardt (80
iterations at most), then the neural slots on top with a smoothness/ridge penalty of 10 (30
iterations), their inputs scaled to the range the fitted model visits on the fitting record.

Choice, on the estimation record only: a structure is fitted on its first 3/4 (768 samples) and
simulated free-run over the whole record from the fitted initial state; the criterion is the RMSE
of y over the last 1/4 (256 samples, which include a saturated excursion). Forward selection:
from Torricelli, add the single correction that lowers the criterion most, while it lowers it by
at least 2 %; the last structure is the choice. Then Torricelli, each single correction and each
structure on the selection's path are refitted on the whole estimation record, and their
free-run RMSE of y over the 1024 validation samples (from the estimation record's fitted initial
state: both records start from the same state) is printed — the validation record is evaluated
only, never used to fit, stop or choose.

Data: ``../shared/data/cascaded_tanks.csv`` beside the checkout (never copied); without it the
script prints ``{"skipped": reason}``. ``--quick``: four structures, no forward selection;
``--only S ...``: those structures. One JSON line on stdout (per-structure lines on stderr).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

from _common import ROOT, emit
from bench_domains import data_file, read_tanks

TANKS = ROOT / "examples" / "cascaded_tanks" / "tanks.toml"
N_FIT = 768  # samples of the estimation record that fit the structure being chosen
MLP = {"type": "mlp", "hidden": [6], "activation": "tanh", "scale": 0.01}
RANGES = {"x1": [0.0, 12.0], "x2": [0.0, 12.0], "u": [0.0, 10.0]}
PUBLISHED_V = {"best linear approximation": 0.75, "Volterra": 0.54, "NLSS2": 0.34,
               "physics + explicit overflow": 0.35, "physics + GP grey-box (Worden et al. 2018)": 0.19,
               "neural ODE, best of many runs": 0.18}


def torricelli() -> dict:
    """The start: tanks.toml with the plain sensor y = x2 + offset and without its alternative on."""
    doc = tomllib.loads(TANKS.read_text())
    doc["outputs"]["y"]["equation"] = "x2 + offset"
    for slot in doc["slots"].values():
        slot.pop("neural")
    return doc


def apply(doc: dict, correction: str) -> tuple[list[str], list[str]]:
    """Add one correction to the model document in place; (constants it adds, neural slots)."""
    if correction in ("overflow", "overflow_rate"):  # the file's declared alternative, merged into the equations
        alt = doc["alternatives"]["overflow"]
        doc["constants"].update(copy.deepcopy(alt["parameters"]))
        for target, term in alt["add"].items():
            doc["states"][target]["derivative"] += f" + ({term})"
        return ["x1_max", "overflow_share"] + (["overflow_rate"] if correction == "overflow_rate" else []), []
    if correction == "saturation":
        doc["constants"]["y_max"] = {"value": 10.0, "unit": "V", "description": "sensor saturation level"}
        doc["outputs"]["y"]["equation"] = f"min({doc['outputs']['y']['equation']}, y_max)"
        return ["y_max"], []
    if correction in ("nn_upper", "nn_lower"):
        slot = doc["slots"]["upper_outflow" if correction == "nn_upper" else "lower_outflow"]
        slot["neural"] = {"type": "rbf", "centers": 10, "scale": 0.01}
        return [], ["upper_outflow" if correction == "nn_upper" else "lower_outflow"]
    if correction == "nn_inflow":
        doc["slots"]["inflow"] = {"description": "pump inflow k4(u) u", "unit": "V/s",
                                  "inputs": {"u": {"range": RANGES["u"]}}, "law": "k4*u",
                                  "neural": {"type": "rbf", "centers": 10, "scale": 0.01}}
        doc["states"]["x1"]["derivative"] = doc["states"]["x1"]["derivative"].replace("k4*u", "inflow")
        return [], ["inflow"]
    if correction.startswith(("nn_x1(", "nn_x2(")):
        state, drivers = correction[3:5], [d.strip() for d in correction[6:-1].split(",")]
        doc["slots"][f"{state}_term"] = {"description": f"unknown term of the {state} equation, a function of {drivers}",
                                         "unit": "V/s", "inputs": {d: {"range": RANGES[d]} for d in drivers},
                                         "law": "0", "neural": dict(MLP)}
        doc["states"][state]["derivative"] += f" + {state}_term"
        return [], [f"{state}_term"]
    if correction == "x2_cap":  # the lower tank overflows at its rim: a bound on the state x2
        doc["constants"]["x2_max"] = {"value": 10.0, "unit": "V", "description": "lower tank level where it overflows"}
        doc["states"]["x2"]["derivative"] += " - max(x2 - x2_max, 0)"
        return ["x2_max"], []
    if correction in ("power_upper", "power_lower"):  # an outflow law k x^a, the exponent fitted (a formula)
        slot, x, a = (("upper_outflow", "x1", "a1") if correction == "power_upper" else ("lower_outflow", "x2", "a2"))
        doc["constants"][a] = {"value": 0.5, "unit": "1", "description": f"exponent of the {slot} law"}
        doc["slots"][slot]["law"] = doc["slots"][slot]["law"].replace(f"sqrt(max({x}, 0))", f"max({x}, 1e-6)**{a}")
        return [a], []
    if correction == "u_bias":  # control bias: the pump acts on u + u_bias
        doc["constants"]["u_bias"] = {"value": 0.0, "unit": "V", "description": "bias of the pump voltage"}
        doc["states"]["x1"]["derivative"] = doc["states"]["x1"]["derivative"].replace("k4*u", "k4*max(u + u_bias, 0)")
        return ["u_bias"], []
    if correction in ("nn_area1", "nn_area2"):  # a tank's cross-section varies with its level: x' = flows / A(x)
        x = "x" + correction[-1]
        doc["slots"][f"inverse_area_{x}"] = {"description": f"1/cross-section of the tank of {x}, relative", "unit": "1",
                                            "inputs": {x: {"range": RANGES[x]}}, "law": "1",
                                            "neural": {"type": "rbf", "centers": 10, "scale": 0.1}}
        doc["states"][x]["derivative"] = f"({doc['states'][x]['derivative']})*inverse_area_{x}"
        return [], [f"inverse_area_{x}"]
    if correction == "lag":
        doc["states"]["u_f"] = {"unit": "V", "description": "pump voltage after its lag", "range": [-1.0, 11.0],
                                "derivative": "(u - u_f)*exp(-log_tau_u)"}
        doc["constants"]["log_tau_u"] = {"value": 2.0, "unit": "1", "description": "log of the control lag's time constant in s"}
        doc["initial_state"]["u_f"] = {"value": 3.0, "estimate": True, "sigma": 2.0}
        doc["states"]["x1"]["derivative"] = doc["states"]["x1"]["derivative"].replace("k4*u", "k4*u_f")
        return ["log_tau_u"], []
    if correction == "delay1":
        return [], []  # applied to the records (u shifted by one sample)
    raise ValueError(f"unknown correction {correction!r}")


#: the single corrections, each one hypothesis kind; a structure is "+"-joined corrections
SINGLE = ["overflow", "overflow_rate", "saturation", "x2_cap", "u_bias", "lag", "delay1", "power_upper", "power_lower",
          "nn_upper", "nn_lower", "nn_inflow", "nn_area1", "nn_area2", "nn_x2(x1)", "nn_x2(x2)", "nn_x2(x1, x2)",
          "nn_x2(x2, u)", "nn_x1(x1, u)"]
#: corrections that do not go together (both rewrite the same term)
EXCLUSIVE = [{"overflow", "overflow_rate"}, {"u_bias", "lag", "nn_inflow", "delay1"}, {"power_upper", "nn_upper"}, {"power_lower", "nn_lower"}]
MIN_GAIN = 0.02  # forward selection stops when the best addition lowers the criterion by less than 2 %


def join(parts) -> str:
    """The structure's name, its corrections in the canonical order of SINGLE."""
    return "+".join(sorted(parts, key=SINGLE.index)) or "torricelli"


def structure(name: str):
    """(FileModel, constants to fit, neural slots, control delay in samples) of a structure."""
    from semidae.core.models.model_builder import load_model

    doc = torricelli()
    constants, modules, delay = ["k1", "k2", "k3", "k4", "offset"], [], 0
    for corr in ([] if name == "torricelli" else name.split("+")):
        c, m = apply(doc, corr)
        constants += c
        modules += m
        delay += corr == "delay1"
    doc.pop("alternatives")
    return load_model(json.dumps(doc), "json"), constants, modules, delay


def record(fm, u: np.ndarray, y: np.ndarray, delay: int, name: str):
    from semidae.core.data.recordings import from_arrays, model_schema

    return from_arrays(4.0 * np.arange(len(u)), {"u_V": shifted(u, delay), "y_V": y}, name=name, require_alpha=False,
                       schema=model_schema(fm.model, fm.sigma))


def visited_ranges(fm, u: np.ndarray, delay: int, pad: float = 0.05) -> dict[str, list[float]]:
    """[min, max] of every state and control over a free run of ``fm`` on ``u``, widened by ``pad``
    of the span on each side: the input ranges of the neural slots trained next."""
    from semidae.core.flayer.simulate import simulate

    cols = simulate(fm.model, shifted(u, delay)[:, None][None], fm.setup.y0, h=4.0, stages=fm.setup.stages).columns(0)
    out = {}
    for v in (*fm.model.variables[0], *fm.model.variables[2]):
        lo, hi = float(np.min(cols[v.column])), float(np.max(cols[v.column]))
        out[v.name] = [lo - pad * (hi - lo), hi + pad * (hi - lo)]
    return out


def shifted(u: np.ndarray, delay: int) -> np.ndarray:
    """u delayed by ``delay`` samples (the first value held before the record)."""
    return np.concatenate([np.full(delay, u[0]), u[:len(u) - delay]]) if delay else u


def fit(name: str, u: np.ndarray, y: np.ndarray, tests: dict, workdir: Path, *, ridge: float = 10.0,
        joint: bool = False, fitted_ranges: bool = True) -> dict:
    """Fit a structure on (u, y): its constants first, then its neural slots (input ranges from the
    fitted model's free run when ``fitted_ranges``; with ``joint`` the constants again with them);
    the free-run y of each test control record (from the fitted initial state) and the fit's numbers."""
    from semidae.core.flayer.simulate import simulate
    from semidae.core.learning.training_run import train_model_file
    from semidae.core.models.model_builder import load_model

    fm, constants, modules, delay = structure(name)
    t0 = time.perf_counter()
    res = train_model_file(fm, [record(fm, u, y, delay, "fit")], [], out_dir=workdir / "constants",
                           constants=constants, max_iterations=80)
    params = len(constants)
    fm = load_model(workdir / "constants" / "model.json")
    if modules:
        doc = json.loads((workdir / "constants" / "model.json").read_text())
        if fitted_ranges:
            ranges = visited_ranges(fm, u, delay)
            for m in modules:
                for inp in doc["slots"][m]["inputs"]:
                    doc["slots"][m]["inputs"][inp]["range"] = ranges[inp]
        fm = load_model(json.dumps(doc), "json")
        res = train_model_file(fm, [record(fm, u, y, delay, "fit")], [], out_dir=workdir / "neural", modules=modules,
                               constants=constants if joint else (), ridge=ridge, max_iterations=30)
        fm = load_model(workdir / "neural" / "model.json")
        params += res["parameters"] - (len(constants) if joint else 0)
    sims = {key: simulate(fm.model, shifted(uu, delay)[:, None][None], fm.setup.y0, h=4.0,
                          stages=fm.setup.stages).columns(0)["y_V"] for key, uu in tests.items()}
    return {"sims": sims, "train_rmse_V": res["metrics"]["train"]["y_V"]["rmse"], "parameters": params + len(fm.estimated),
            "constants": {k: float(fm.model.constant(k)) for k in constants}, "seconds": time.perf_counter() - t0}


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="the start, two single corrections and the README's structure; "
                    "no forward selection")
    ap.add_argument("--only", nargs="*", help="these structures only, no forward selection")
    ap.add_argument("--ridge", type=float, default=10.0, help="penalty weight of the neural slots")
    ap.add_argument("--joint", action="store_true", help="refit the constants with the neural slots")
    ap.add_argument("--declared-ranges", action="store_true", help="neural inputs scaled by the file's ranges")
    args = ap.parse_args()
    path = data_file()
    if path is None:
        emit({"benchmark": "cascaded_tanks_study", "skipped": "../shared/data/cascaded_tanks.csv not found"})
        return
    from semidae.core.numerics.dae import NewtonError

    d = read_tanks(path)
    opts = {"ridge": args.ridge, "joint": args.joint, "fitted_ranges": not args.declared_ranges}
    tmp = tempfile.TemporaryDirectory()
    crit: dict[str, dict] = {}

    def criterion(name: str) -> float:
        """Fit on the first 3/4 of the estimation record, free-run RMSE of y on its last 1/4."""
        if name not in crit:
            try:
                r = fit(name, d["uEst"][:N_FIT], d["yEst"][:N_FIT], {"est": d["uEst"]}, Path(tmp.name) / f"{len(crit)}c",
                        **opts)
            except NewtonError as exc:  # its free run fails: the structure cannot be chosen
                crit[name] = {"holdout_rmse_V": float("inf"), "error": str(exc)}
                print(json.dumps({"structure": name, **crit[name]}), file=sys.stderr, flush=True)
                return crit[name]["holdout_rmse_V"]
            fit_rmse = rmse(r["sims"]["est"][:N_FIT], d["yEst"][:N_FIT])
            crit[name] = {"holdout_rmse_V": rmse(r["sims"]["est"][N_FIT:], d["yEst"][N_FIT:]), "fit_rmse_V": fit_rmse,
                          "bic": N_FIT * np.log(fit_rmse ** 2) + r["parameters"] * np.log(N_FIT),
                          "parameters": r["parameters"], "seconds": r["seconds"]}
            print(json.dumps({"structure": name, **crit[name]}), file=sys.stderr, flush=True)
        return crit[name]["holdout_rmse_V"]

    path_taken = []
    if args.only or args.quick:
        names = args.only or ["torricelli", "overflow", "saturation", "overflow+saturation+nn_upper+nn_lower"]
        for name in names:
            criterion(name)
        choice = min(names, key=criterion)
    else:  # forward selection: the single correction that lowers the criterion most, while it gains 2 %
        current: list[str] = []
        path_taken.append(join(current))
        while True:
            free = [c for c in SINGLE if c not in current and not any(c in g and g & set(current) for g in EXCLUSIVE)]
            if not free:
                break
            best = min((join([*current, c]) for c in free), key=criterion)
            if criterion(best) > (1 - MIN_GAIN) * criterion(join(current)):
                break
            current = best.split("+")
            path_taken.append(best)
        choice = join(current)
        names = ["torricelli", *SINGLE, *[p for p in path_taken if p not in SINGLE and p != "torricelli"]]
    rows = {}
    for k, name in enumerate(names):  # final: refit on the whole estimation record, evaluate on the validation record
        criterion(name)
        try:
            final = fit(name, d["uEst"], d["yEst"], {"val": d["uVal"]}, Path(tmp.name) / f"{k}f", **opts)
        except NewtonError as exc:
            rows[name] = {**crit[name], "validation_error": str(exc)}
            continue
        rows[name] = {**crit[name], "train_rmse_V": final["train_rmse_V"],
                      "validation_rmse_V": rmse(final["sims"]["val"], d["yVal"]), "constants": final["constants"]}
        print(json.dumps({"structure": name, **rows[name]}), file=sys.stderr, flush=True)
    tmp.cleanup()
    emit({"benchmark": "cascaded_tanks_study", "criterion": "free-run RMSE of y on the last 1/4 of the estimation "
          "record, fitted on its first 3/4", "min_gain": MIN_GAIN, "selection_path": path_taken,
          "evaluated": {k: v["holdout_rmse_V"] for k, v in crit.items()}, "structures": rows, "choice": choice,
          "choice_validation_rmse_V": rows[choice]["validation_rmse_V"], "published_V": PUBLISHED_V})


if __name__ == "__main__":
    main()
